"""X-free consistency of hand-eye data: the screw invariants of ``A_ij`` against ``B_ij``.

``A_ij X = X B_ij`` makes the two motions conjugate, so they share their screw invariants: the
rotation angle ``theta`` and the displacement ``d`` along the screw axis, whatever ``X`` is
(Chen 1991). :func:`screw_consistency` compares them for every motion pair of a
``hecal.Problem`` against the first-order spread that its noise model predicts
(:func:`hecal.closed_form.screw.decompose` gives the invariants and their covariance): a pair's
``chi2`` of the two differences has 2 degrees of freedom, and a pose's score is the median over
its pairs, so that an outlier pose stands out while a good pose paired with it does not. When
most poses disagree, shifts of the sensor stream are tried: a mis-paired or time-offset stream
agrees again at its shift. With unknown noise the spread is the data's own robust one (median),
so that only outliers stand out.

This runs before any solver, and names what it finds ("pose 14: the robot turned 4.1 deg, the
tracker saw 1.2 deg").

Reference: H. H. Chen, "A screw motion approach to uniqueness analysis of head-eye geometry",
CVPR 1991.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hecal.closed_form.screw import decompose, motions, pair_motions
from hecal.problem import Problem

__all__ = ["ScrewConsistency", "screw_consistency"]

#: median of the chi-square distribution with 1 degree of freedom (robust scale, unknown noise)
_CHI2_1_MEDIAN = 0.454936423119572


@jax.jit
def _invariants(A, B, cA, cB):
    """Angle and displacement of both sides of each motion pair and their covariances."""
    sA, sB = decompose(A, cA), decompose(B, cB)
    # Near 180 deg both logarithms may take opposite orientations of the same axis, which flips
    # the sign of d (theta' = 2 pi - theta ~ theta there): compare d up to that sign.
    near_pi = 0.5 * (sA.angle + sB.angle) > 0.75 * jnp.pi
    same = jnp.abs(sA.displacement - sB.displacement) <= jnp.abs(sA.displacement + sB.displacement)
    sign = jnp.where(near_pi & ~same, -1.0, 1.0).astype(A.dtype)
    C = sA.invariant_covariance + sB.invariant_covariance * jnp.stack(
        [jnp.stack([jnp.ones_like(sign), sign], -1), jnp.stack([sign, jnp.ones_like(sign)], -1)],
        -2,
    )
    return sA.angle, sB.angle, sA.displacement, sign * sB.displacement, C


@dataclasses.dataclass(frozen=True)
class ScrewConsistency:
    """X-free consistency of ``A_ij`` and ``B_ij``: angle and displacement along the axis.

    Per motion pair (arrays of shape ``(K,)``; rad, m): ``i``, ``j`` its poses (``i = j = k``
    for a motions problem), ``angle_A``, ``angle_B``, ``displacement_A``, ``displacement_B``,
    ``std_angle``, ``std_displacement`` (the predicted standard deviations of the differences),
    ``z_angle``, ``z_displacement`` (the differences over them) and ``chi2`` (both together,
    2 degrees of freedom, their correlation included). Per pose (or motion), ``score``: the
    median ``chi2`` of its pairs (an outlier pose spoils all its pairs, a good pose only its pair
    with the outlier). ``flagged``: the poses (motions) whose score exceeds ``threshold``
    (the chi-square(2) quantile ``1 - alpha``). ``best_shift``: when most poses are flagged, the
    shift ``s`` of the sensor stream (pose ``i`` paired with sensor sample ``i + s``) under which
    the consecutive motions agree, if one does (``None`` otherwise). ``messages``: what was
    found, in words.
    """

    i: np.ndarray
    j: np.ndarray
    angle_A: np.ndarray
    angle_B: np.ndarray
    displacement_A: np.ndarray
    displacement_B: np.ndarray
    std_angle: np.ndarray
    std_displacement: np.ndarray
    z_angle: np.ndarray
    z_displacement: np.ndarray
    chi2: np.ndarray
    score: np.ndarray
    flagged: np.ndarray
    threshold: float
    noise_known: bool
    best_shift: int | None
    messages: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """No pose (motion) flagged."""
        return self.flagged.size == 0

    def table(self, rows: int | None = 20) -> str:
        """The motion pairs, worst first (``rows=None``: all): angles in deg, displacements
        in mm, z-scores and chi-square."""
        order = np.argsort(-self.chi2)
        if rows is not None:
            order = order[:rows]
        head = (
            f"{'i':>4} {'j':>4} {'angle A':>9} {'angle B':>9} {'z':>7} "
            f"{'d A (mm)':>9} {'d B (mm)':>9} {'z':>7} {'chi2':>9}"
        )
        lines = [head]
        for k in order:
            lines.append(
                f"{self.i[k]:4d} {self.j[k]:4d} {np.rad2deg(self.angle_A[k]):9.3f} "
                f"{np.rad2deg(self.angle_B[k]):9.3f} {self.z_angle[k]:7.2f} "
                f"{1e3 * self.displacement_A[k]:9.3f} {1e3 * self.displacement_B[k]:9.3f} "
                f"{self.z_displacement[k]:7.2f} {self.chi2[k]:9.2f}"
            )
        return "\n".join(lines)

    def __str__(self) -> str:
        return "\n".join(self.messages)


def _stats(A, B, cA, cB, noise_known):
    """``(angles, displacements, stds, z, chi2)`` of motion pairs as numpy arrays."""
    tA, tB, dA, dB, C = (np.array(v, np.float64) for v in _invariants(A, B, cA, cB))
    r = np.stack([tA - tB, dA - dB], -1)
    if not noise_known:
        # identity covariances put rad and m on one scale; rescale each invariant to the data's
        # robust spread (median of z^2 over the median of chi-square(1)), so that only the
        # outliers stand out
        for k in range(2):
            s = np.median(r[:, k] ** 2 / C[:, k, k]) / _CHI2_1_MEDIAN
            s = s if s > 0 else 1.0
            C[:, k, :] *= np.sqrt(s)
            C[:, :, k] *= np.sqrt(s)
    std = np.sqrt(np.diagonal(C, axis1=-2, axis2=-1))
    z = r / std
    chi2 = np.einsum("ki,ki->k", r, np.linalg.solve(C, r[..., None])[..., 0])
    return tA, tB, dA, dB, std, z, chi2


def _side_names(setup: str) -> tuple[str, str]:
    return ("the tracker", "the robot") if setup == "robot_world" else ("the robot", "the tracker")


def screw_consistency(
    problem: Problem, alpha: float = 1e-3, pairs: str | None = None, max_shift: int = 3
) -> ScrewConsistency:
    """Check ``A_ij`` against ``B_ij`` without ``X``: the same angle and displacement along the
    screw axis (module docstring), against their first-order spread under the noise model.

    ``problem``: a ``hecal.Problem``. Unknown noise (``NoiseModel()``): the spread is the
    data's robust one (median), so that only outliers stand out.
    ``alpha``: false-alarm probability per pose of the flag (chi-square, 2 degrees of freedom,
    of the median pair: conservative).
    ``pairs``: the motion pairs of absolute poses (``None``: all pairs up to
    ``hecal.closed_form.screw.MAX_ALL_PAIRS`` poses, else consecutive; or a scheme of
    ``hecal.data.pairs.pair_indices``).
    ``max_shift``: when most poses are flagged, sensor-stream shifts up to this many samples
    are tried (mis-paired streams, timing offsets).

    Returns a :class:`ScrewConsistency` (``.table()``, ``.messages``, ``.flagged``).
    """
    from scipy.stats import chi2 as chi2_dist

    if not isinstance(problem, Problem):
        raise TypeError(f"screw_consistency takes a hecal.Problem, got {type(problem).__name__}.")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha = {alpha!r}: a probability in (0, 1).")
    noise_known = not bool(problem.noise.is_unspecified)
    Am, Bm, SA, SB, i, j = motions(
        problem.A, problem.B, *problem.pose_covariances(), absolute=problem.absolute, pairs=pairs
    )
    tA, tB, dA, dB, std, z, c2 = _stats(Am, Bm, SA, SB, noise_known)
    n = problem.n
    threshold = float(chi2_dist.ppf(1 - alpha, 2))
    if problem.absolute:
        score = np.array([np.median(c2[(i == p) | (j == p)]) for p in range(n)])
    else:
        score = c2
    flagged = np.flatnonzero(score > threshold)
    robot, sensor = _side_names(problem.setup)
    what = "pose" if problem.absolute else "motion"
    msgs = []
    best_shift = None
    if flagged.size == 0:
        msgs.append(
            f"all {n} {what}s consistent: angle and displacement along the screw axis agree "
            f"within the {'stated' if noise_known else 'robust'} noise (chi-square(2) of each "
            f"{what}'s median pair <= {threshold:.1f})."
        )
    elif problem.absolute and flagged.size > n // 2:
        msgs.append(
            f"{flagged.size} of {n} poses are inconsistent: robot and sensor poses disagree "
            "about most motions whatever X is. The streams look mis-paired or offset in time, "
            "or the noise model is understated."
        )
        best_shift = _best_shift(problem, max_shift, threshold, noise_known)
        if best_shift is not None:
            msgs.append(
                f"pairing robot pose i with sensor pose i {'+' if best_shift > 0 else '-'} "
                f"{abs(best_shift)} makes the consecutive motions consistent: the sensor "
                f"stream is offset by {best_shift:+d} sample(s) from the robot's."
            )
    if flagged.size and (best_shift is None or not problem.absolute):
        good = np.setdiff1d(np.arange(n), flagged)
        for p in flagged:
            if problem.absolute and good.size:
                q = good[np.argmin(np.abs(good - p))]
                k = np.flatnonzero(((i == p) & (j == q)) | ((i == q) & (j == p)))[0]
                lead = f"pose {p} (from pose {q})"
            else:
                k = int(p)
                lead = f"{what} {p}"
            msgs.append(
                f"{lead}: {robot} turned {np.rad2deg(tA[k]):.2f} deg, {sensor} saw "
                f"{np.rad2deg(tB[k]):.2f} deg (z = {z[k, 0]:.1f}); along the screw axis "
                f"{robot} moved {1e3 * dA[k]:.2f} mm, {sensor} {1e3 * dB[k]:.2f} mm "
                f"(z = {z[k, 1]:.1f})."
            )
    return ScrewConsistency(
        i=np.asarray(i),
        j=np.asarray(j),
        angle_A=tA,
        angle_B=tB,
        displacement_A=dA,
        displacement_B=dB,
        std_angle=std[:, 0],
        std_displacement=std[:, 1],
        z_angle=z[:, 0],
        z_displacement=z[:, 1],
        chi2=c2,
        score=score,
        flagged=flagged,
        threshold=threshold,
        noise_known=noise_known,
        best_shift=best_shift,
        messages=tuple(msgs),
    )


def _best_shift(problem: Problem, max_shift: int, threshold: float, noise_known: bool):
    """The sensor-stream shift whose consecutive motions agree (median chi-square below
    ``threshold``), the smallest such median; ``None`` if none does."""
    n = problem.n
    # the poses' own covariances (identity for unknown noise), before any pairing
    _, _, cA, cB, _, _ = motions(problem.A, problem.B, *problem.pose_covariances(), absolute=False)
    best, best_med = None, threshold
    for s in range(-max_shift, max_shift + 1):
        ia = np.arange(max(0, -s), min(n, n - s))
        if s == 0 or ia.size < 4:
            continue
        ib = ia + s
        i, j = jnp.arange(ia.size - 1), jnp.arange(1, ia.size)
        Am, SA = pair_motions(problem.A[ia], cA[ia], i, j)
        Bm, SB = pair_motions(problem.B[ib], cB[ib], i, j)
        med = float(np.median(_stats(Am, Bm, SA, SB, noise_known)[-1]))
        if med < best_med:
            best, best_med = s, med
    return best
