"""How well a set of motions determines the hand-eye transform ``X`` in ``A_k X = X B_k``.

Background (Tsai & Lenz 1989, Chen 1991, Andreff, Horaud & Espiau 2001): write each motion as a
rotation of angle ``theta_k`` about the unit axis ``a_k`` (for ``A_k``) and ``b_k`` (for ``B_k``).
``A_k X = X B_k`` gives

* rotation: ``R_A R_X = R_X R_B``, hence ``theta_A = theta_B`` and ``a_k = R_X b_k``;
* translation: ``(R_A - I) t_X = R_X t_B - t_A``.

So the angles of the two motions of a pair must agree (that mismatch measures the noise), and

* **pure translation** (all ``theta_k ~ 0``): ``R_A - I = 0``, the translation of ``X`` is not
  observable at all, and the rotation-based solvers (Tsai, Park, Horaud, Daniilidis, ...) cannot
  determine the rotation of ``X`` either;
* **parallel axes / planar motion** (all ``a_k`` parallel to one axis ``n``): ``(R_A - I) n = 0``,
  so the translation of ``X`` along ``n`` is not observable, and rotations alone leave the rotation
  of ``X`` about ``n`` free (the solvers that use rotations only return an arbitrary one);
* at least two motions with non-parallel axes and angles clearly above the noise determine ``X``.

Everything here runs on concrete (numpy) arrays at the user-facing boundary: it is the check the
solvers run before solving, not a differentiable function. Batch dimensions ``(..., N, 4, 4)`` are
allowed; every problem of the batch is checked. Poses are ``T_a_b`` 4x4 matrices,
``p_a = T_a_b p_b``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hecal.errors import DegenerateMotionError
from robocal.lie import check_pose_pairs, pose_tolerance
from robocal.quat import quat_conj, quat_from_matrix, quat_mul, quat_rotvec
from robocal.se3 import rotation_vectors

__all__ = ["MotionDiagnostics", "motion_diagnostics", "check_observability", "suspect_poses"]

#: a motion counts as informative when its angle exceeds this many times the RMS angle mismatch
#: between the two sides (the noise estimate); 3 keeps a real rotation a few times the noise.
NOISE_FACTOR = 3.0


class MotionDiagnostics(NamedTuple):
    """Observability of ``X`` from motion pairs; shapes for inputs ``(..., N, 4, 4)``.

    Singular values are divided by ``sqrt(N)`` (RMS per motion) and sorted in decreasing order.

    Attributes:
        angles_A_deg: ``(..., N)`` rotation angle of each motion ``A_k`` (deg).
        angles_B_deg: ``(..., N)`` rotation angle of each ``B_k`` (deg); equal to ``angles_A_deg``
            without noise.
        angle_mismatch_deg: ``(...)`` RMS of ``angles_A - angles_B`` (deg): a noise estimate (it is
            invariant to which direction the poses map, so it also works before that is settled).
        axis_singular_values: ``(..., 3)`` singular values of the stacked unit axes of the
            informative ``A_k`` (angle above the threshold of :func:`check_observability`; the
            axis of a rotation at the noise level is random); their squares sum to 1 (0 if no
            motion is informative). ``[1, 0, 0]`` means all axes parallel.
        axis_spread: ``(...)`` second over first axis singular value, in [0, 1]: 0 for parallel
            axes (planar motion), about 1 for axes spread over at least a plane.
        principal_axis: ``(..., 3)`` dominant rotation axis of the ``A_k`` (in A's frame): the
            common axis ``n`` when the motion is planar.
        rotation_sv: ``(..., 9)`` singular values of Andreff's linear rotation system
            ``(R_A ⊗ I - I ⊗ R_B^T) vec(R_X) = 0`` (row-major vec), stacked over motions. The
            smallest is ~0 (``vec R_X`` is its null vector; its size reflects the noise); the
            second smallest, ``rotation_sv[..., -2]``, says how well ``R_X`` is determined (0 for
            parallel axes).
        translation_sv: ``(..., 3)`` singular values of the stacked ``R_A - I`` (the translation
            system ``(R_A - I) t_X = R_X t_B - t_A``); the smallest is 0 along an unobservable
            direction.
        weakest_translation_direction: ``(..., 3)`` right singular vector of the smallest
            ``translation_sv``: the direction (in the hand frame of ``A``) along which ``t_X`` is
            least determined.
        condition: ``(...)`` ``translation_sv[0] / translation_sv[-1]`` (inf when singular): how
            much noise in the motions is amplified in ``t_X``.
    """

    angles_A_deg: np.ndarray
    angles_B_deg: np.ndarray
    angle_mismatch_deg: np.ndarray
    axis_singular_values: np.ndarray
    axis_spread: np.ndarray
    principal_axis: np.ndarray
    rotation_sv: np.ndarray
    translation_sv: np.ndarray
    weakest_translation_direction: np.ndarray
    condition: np.ndarray

    def summary(self) -> str:
        """A short human-readable report (first problem of a batch)."""
        first = tuple(0 for _ in np.shape(self.axis_spread))
        ang = np.asarray(self.angles_A_deg)[first]
        lines = [
            f"motions: {ang.shape[-1]}, rotation angle (deg) min {ang.min():.3g}, "
            f"median {np.median(ang):.3g}, max {ang.max():.3g}",
            f"angle mismatch A vs B (noise estimate): {float(self.angle_mismatch_deg[first]):.3g}"
            " deg RMS",
            f"axis spread (0 = parallel axes): {float(self.axis_spread[first]):.3g}, "
            f"principal axis {np.round(self.principal_axis[first], 3).tolist()}",
            f"rotation system 2nd-smallest sv: {float(self.rotation_sv[first][-2]):.3g}",
            f"translation system sv: {np.round(self.translation_sv[first], 4).tolist()}, "
            f"condition {float(self.condition[first]):.3g}",
        ]
        return "\n".join(lines)


def _svd_rms(M: np.ndarray, n: int):
    _, s, vt = np.linalg.svd(M, full_matrices=False)
    return s / np.sqrt(n), vt


def motion_diagnostics(A, B) -> MotionDiagnostics:
    """Diagnostics of motion pairs ``A_k X = X B_k``; ``A``, ``B`` of shape ``(..., N, 4, 4)``.

    ``A`` and ``B`` are *relative motions* (e.g. ``A_k = A_i^-1 A_j`` from absolute poses, see
    ``hecal.batch.relative_motions``), validated with :func:`robocal.lie.check_pose_pairs`. See
    :class:`MotionDiagnostics` for the fields and the module docstring for the math.
    """
    A, B = check_pose_pairs(A, B, min_count=1, names=("A (motions)", "B (motions)"))
    n = A.shape[-3]
    RA, RB = A[..., :3, :3], B[..., :3, :3]
    wA, wB = rotation_vectors(RA), rotation_vectors(RB)
    thA, thB = np.linalg.norm(wA, axis=-1), np.linalg.norm(wB, axis=-1)
    mismatch = np.sqrt(np.mean((thA - thB) ** 2, axis=-1))
    # the axis of a rotation at the noise level is random: only informative motions count
    thr = np.maximum(_angle_floor(A.dtype), NOISE_FACTOR * mismatch)
    informative = (np.minimum(thA, thB) > thr[..., None])[..., None]
    axes = np.where(informative, wA / np.maximum(thA, np.finfo(A.dtype).tiny)[..., None], 0.0)
    s_ax, vt_ax = _svd_rms(axes, 1)
    s_ax = s_ax / np.sqrt(np.maximum(informative.sum(axis=(-2, -1)), 1))[..., None]
    spread = s_ax[..., 1] / np.maximum(s_ax[..., 0], np.finfo(A.dtype).tiny)
    eye = np.eye(3, dtype=A.dtype)
    # row-major vec: vec(R_A R_X) = (R_A ⊗ I) vec R_X, vec(R_X R_B) = (I ⊗ R_B^T) vec R_X
    K = np.einsum("...ij,kl->...ikjl", RA, eye) - np.einsum("ij,...lk->...ikjl", eye, RB)
    K = K.reshape(K.shape[:-5] + (n * 9, 9))
    s_rot, _ = _svd_rms(K, n)
    M = (RA - eye).reshape(RA.shape[:-3] + (n * 3, 3))
    s_tr, vt_tr = _svd_rms(M, n)
    with np.errstate(divide="ignore"):
        cond = np.where(s_tr[..., -1] > 0, s_tr[..., 0] / s_tr[..., -1], np.inf)
    return MotionDiagnostics(
        angles_A_deg=np.rad2deg(thA),
        angles_B_deg=np.rad2deg(thB),
        angle_mismatch_deg=np.rad2deg(mismatch),
        axis_singular_values=s_ax,
        axis_spread=spread,
        principal_axis=vt_ax[..., 0, :],
        rotation_sv=s_rot,
        translation_sv=s_tr,
        weakest_translation_direction=vt_tr[..., -1, :],
        condition=cond,
    )


def _angle_floor(dtype) -> float:
    # rotations below sqrt(eps) are indistinguishable from rounding in the composed motions
    # (1.5e-8 rad in float64, 3.5e-4 rad = 0.02 deg in float32)
    return float(np.sqrt(np.finfo(dtype).eps))


def suspect_poses(A, B, noise_factor: float = NOISE_FACTOR):
    """Whether ``robocal.lie.check_pose_pairs`` or ``check_observability`` might refuse a problem
    of absolute poses ``(N, 4, 4)``, as a jax boolean (traceable, vmappable).

    A conservative screen that runs inside a compiled solver, so that checking 10^4 problems
    costs one fused pass instead of numpy passes several times slower than the solve: the same
    quantities as those checks (finiteness, bottom row, ``|R^T R - I|``, ``det``; on the star
    motions ``A_0^-1 A_k``, ``B_0^-1 B_k`` the median-based noise scale, the informative
    rotations, their RMS and count, the rotation perpendicular to the dominant axis), compared
    with thresholds loosened by a factor of 2 (counts by one), so that it flags every problem
    they would refuse. Only the flagged problems go through the numpy checks, which decide and
    name the cause; a flag alone refuses nothing.
    """
    dt = A.dtype
    tol = pose_tolerance(dt)

    def bad_pose(T):
        finite = jnp.isfinite(T).all(axis=(-2, -1))
        bottom = jnp.abs(T[..., 3, :] - jnp.array([0, 0, 0, 1], dt)).max(-1) > 0.5 * tol
        R = T[..., :3, :3]
        # R^T R and the triple product as broadcast sums: as einsums they were batched 3x3 dots,
        # which run one small item at a time under vmap on CPU (a third of this screen's cost)
        RtR = jnp.sum(R[..., :, :, None] * R[..., :, None, :], axis=-3)
        ortho = jnp.abs(RtR - jnp.eye(3, dtype=dt))
        det = jnp.sum(R[..., 0, :] * jnp.cross(R[..., 1, :], R[..., 2, :]), axis=-1)
        return (~finite | bottom | (ortho.max(axis=(-2, -1)) > 5 * tol) | (det < 0.5)).any()

    def star(T):
        q = quat_from_matrix(T[:, :3, :3])
        qk = quat_mul(quat_conj(q[:1]), q[1:])
        return quat_rotvec(qk * jnp.where(qk[:, :1] < 0, -1.0, 1.0).astype(dt))

    wA, wB = star(A), star(B)
    thA, thB = jnp.linalg.norm(wA, axis=-1), jnp.linalg.norm(wB, axis=-1)
    sigma = jnp.median(jnp.abs(thA - thB)) / 0.6745
    thr = jnp.maximum(_angle_floor(dt), noise_factor * sigma)
    th = jnp.minimum(thA, thB)
    informative = th > thr
    count = informative.sum()
    rms = jnp.sqrt(jnp.mean(th**2))

    def second_singular(w):
        # sqrt(sum |w_k x u|^2) with u the dominant axis lies in [s_2, sqrt(2) s_2]; formed from
        # cross products it keeps its accuracy (~eps |w|) for planar motion, where s_2 from the
        # eigenvalues of w^T w would carry an error of sqrt(eps) |w|, the size of the threshold.
        # u by power iteration on w^T w from the longest w_k: for any unit u the sum is at
        # least s_2^2 + s_3^2 (so the screen never loosens), and for (nearly) planar motion,
        # where it matters, w^T w is (nearly) rank one and the iteration converges at once
        w = jnp.where(informative[:, None], w, 0.0)
        G = w.T @ w
        u = w[jnp.argmax(jnp.sum(w * w, -1))]
        for _ in range(4):
            u = G @ u
            u = u / jnp.maximum(jnp.linalg.norm(u), jnp.finfo(w.dtype).tiny)
        return jnp.sqrt(jnp.sum(jnp.cross(w, u) ** 2))

    perp = jnp.minimum(second_singular(wA), second_singular(wB)) / jnp.sqrt(jnp.maximum(count, 1))
    degenerate = (count < 3) | (rms <= 2 * thr) | (perp <= 2 * thr) | ~jnp.isfinite(sigma)
    return bad_pose(A) | bad_pose(B) | degenerate


def _check_shapes(A, B, min_count: int):
    """Shape, length and finiteness of motion stacks (cheap: no orthonormality test, see below)."""
    A, B = np.asarray(A), np.asarray(B)
    for name, M in (("A (motions)", A), ("B (motions)", B)):
        if not np.issubdtype(M.dtype, np.floating):
            raise TypeError(f"{name}: expected a floating-point array, got dtype {M.dtype}.")
        if M.ndim < 3 or M.shape[-2:] != (4, 4):
            raise ValueError(
                f"{name}: expected a stack of 4x4 motions of shape (..., N, 4, 4), got {M.shape}."
            )
        if not np.isfinite(M).all():
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(M).all(axis=(-2, -1)))[0])
            raise ValueError(f"{name}: motion {bad} contains NaN or infinity. Remove that pose.")
    if A.shape != B.shape:
        raise ValueError(
            f"A (motions) has shape {A.shape} but B (motions) has shape {B.shape}: the motions "
            "must be matched one to one (same number, same batch shape)."
        )
    if A.shape[-3] < min_count:
        raise ValueError(
            f"{A.shape[-3]} motion pair(s) given, at least {min_count} are needed "
            "(with rotations about non-parallel axes): record more poses."
        )
    return A, B


def check_observability(A, B, min_angle: float = 0.0, noise_factor: float = NOISE_FACTOR) -> None:
    """Raise ``hecal.DegenerateMotionError`` unless the motions determine X in ``A_k X = X B_k``.

    ``A``, ``B``: relative motions of shape ``(..., N, 4, 4)``; every problem of a batch is
    checked and the first failing one is named. A motion is *informative* when its rotation angle
    exceeds ``max(min_angle, sqrt(eps(dtype)), noise_factor * sigma)``, with ``sigma`` the noise
    scale of the mismatch between the angles of ``A_k`` and ``B_k`` (equal without noise), from
    its median so that gross outliers do not inflate it (the message names them). Raises when

    * fewer than 2 motions are given, shapes differ, or a motion contains NaN / infinity;
    * the RMS rotation angle is below that threshold, or no motion is informative: pure
      translation (or rotations too small for the noise);
    * the informative rotation axes are all parallel to one axis ``n`` (planar motion): the RMS
      rotation perpendicular to the dominant axis, for ``A`` or for ``B``, is below the same
      threshold. The message gives ``n``. Either side suffices: the perpendicular rotation is
      the same for both without noise and noise only adds to it, and real sensors are often
      noisier across the rotation axis than along it (a camera's tilt), which the angle
      mismatch does not see (the ethz simulated data has blocks of poses whose robot motion is
      planar to 0.006 deg while the camera poses scatter by 0.3 deg across the axis).

    For speed (it runs before every solve, on up to 10^5 problems) this checks shapes, lengths
    and finiteness but not orthonormality: the solvers validate the input poses with
    :func:`robocal.lie.check_pose_pairs` first, and motions composed from valid poses are valid.

    ``min_angle`` (radians) lets a user demand more rotation than the automatic floor. The test
    is deliberately permissive on real data: a few degrees of rotation about two axes with
    millimetre-level noise passes; :func:`motion_diagnostics` tells how well-conditioned it is.
    """
    A, B = _check_shapes(A, B, min_count=2)
    batch = A.shape[:-3]
    n = A.shape[-3]
    wA = rotation_vectors(A[..., :3, :3]).reshape((-1, n, 3))
    wB = rotation_vectors(B[..., :3, :3]).reshape((-1, n, 3))
    thA, thB = np.linalg.norm(wA, axis=-1), np.linalg.norm(wB, axis=-1)
    # The noise scale from the median angle mismatch (for Gaussian noise the median of |d| is
    # 0.6745 sigma): a few gross outliers would inflate an RMS and make every motion look too
    # small for the noise, hiding the real cause behind a "pure translation" or "planar" verdict.
    mismatch = np.abs(thA - thB)
    sigma = np.median(mismatch, axis=-1) / 0.6745
    gross = mismatch > 10.0 * np.maximum(sigma, _angle_floor(A.dtype))[:, None]
    floor = max(float(min_angle), _angle_floor(A.dtype))
    thr = np.maximum(floor, noise_factor * sigma)  # (P,)
    th = np.minimum(thA, thB)
    informative = th > thr[:, None]
    rms = np.sqrt(np.mean(th**2, axis=-1))
    count = informative.sum(axis=-1)
    # SVD of the informative rotation vectors only (zeroed rows leave the singular values alone)
    mask = informative[..., None]
    sA = np.linalg.svd(np.where(mask, wA, 0.0), compute_uv=False)
    sB = np.linalg.svd(np.where(mask, wB, 0.0), compute_uv=False)
    perp = np.minimum(sA[:, 1], sB[:, 1]) / np.sqrt(np.maximum(count, 1))
    pure = (count == 0) | (rms <= thr)
    few = ~pure & (count < 2)
    planar = ~pure & ~few & (perp <= thr)
    bad = np.flatnonzero(pure | few | planar)
    if bad.size == 0:
        return
    p = int(bad[0])
    idx = tuple(int(i) for i in np.unravel_index(p, batch))
    where = f" (problem {idx} of the batch)" if batch else ""
    noise_note = ""
    if gross[p].any():
        ks = np.flatnonzero(gross[p])
        k = int(ks[np.argmax(mismatch[p, ks])])
        noise_note = (
            f"; note that {ks.size} of {n} motion pairs are inconsistent: their two sides rotate "
            f"by different angles (pair {k}: the robot turned {np.rad2deg(thA[p, k]):.3g} deg, "
            f"the sensor saw {np.rad2deg(thB[p, k]):.3g} deg), far beyond the others' "
            f"{np.rad2deg(sigma[p]):.2g} deg; remove them or use robust estimation "
            "(hecal.calibrate(problem, robust='ransac'))"
        )
    elif noise_factor * sigma[p] > floor:
        noise_note = (
            f"; the threshold is set by the noise: the angles of the A and B motions disagree "
            f"by {np.rad2deg(sigma[p]):.3g} deg RMS (they are equal without noise; if that "
            "is large, check the pairing of the two streams and their time offset)"
        )
    if pure[p]:
        raise DegenerateMotionError(
            f"pure translation (or rotations too small for the noise){where}: the motions rotate "
            f"by {np.rad2deg(rms[p]):.3g} deg RMS (largest {np.rad2deg(th[p].max()):.3g} deg), "
            f"not more than the threshold {np.rad2deg(thr[p]):.3g} deg{noise_note}. Without "
            "rotation the translation of X is not observable at all and the rotation of X "
            "cannot be determined by the rotation-based solvers. Record poses that rotate the "
            "hand about at least two different axes.",
            kind="pure_translation",
            direction="translation of X (all of it) and, for rotation-based solvers, its rotation",
        )
    if few[p]:
        k = int(np.flatnonzero(informative[p])[0])
        raise DegenerateMotionError(
            f"too few informative motions{where}: only motion {k} rotates by more "
            f"than {np.rad2deg(thr[p]):.3g} deg{noise_note}. At least two motions with "
            "rotations about non-parallel axes are needed to determine X.",
            kind="too_few",
            direction="rotation of X about the one informative axis and translation along it",
        )
    side, w = ("A", wA) if sA[p, 1] <= sB[p, 1] else ("B", wB)
    n_axis = np.linalg.svd(w[p, informative[p]])[2][0]
    axis = n_axis * np.sign(n_axis[np.argmax(np.abs(n_axis))]) + 0.0  # + 0.0: no "-0." shown
    axis_txt = np.array2string(axis, precision=4, suppress_small=True, separator=", ")
    raise DegenerateMotionError(
        f"planar motion{where}: degenerate motion about a single axis, all rotation axes of "
        f"the motions are parallel to the common axis n = {axis_txt} (in the frame of {side}; "
        f"RMS rotation perpendicular to it {np.rad2deg(perp[p]):.3g} deg, threshold "
        f"{np.rad2deg(thr[p]):.3g} deg{noise_note}). The translation of X along n is not "
        "observable, and rotations alone leave the rotation of X about n undetermined. Rotate "
        "about at least two non-parallel axes: add motions about a second axis (tilt the hand "
        "out of the plane).",
        kind="planar",
        direction=f"translation of X along n = {axis_txt} ({side} frame) and rotation of X about n",
    )
