"""Checked, batched closed-form solvers and the pair schemes of relative motions.

Conventions (``docs/conventions.md``): ``T_a_b`` maps frame ``b`` coordinates to frame ``a``,
``p_a = T_a_b p_b``. Two equations:

* ``A_i X = Z B_i`` for *absolute* poses (robot-world / hand-eye, ``solve_axzb``);
* ``A_ij X = X B_ij`` for *relative motions* ``A_ij = A_i^-1 A_j``, ``B_ij = B_i^-1 B_j``
  (hand-eye, ``solve_axxb``; ``relative_motions`` builds them).

The ``(A, B)`` stacks come from a ``hecal.Problem`` (``hecal.eye_to_hand`` and the other
builders of ``hecal.problem`` say which inverse each setup takes and what ``X`` and ``Z`` are).
``calibrate_hand_eye`` is the OpenCV-compatible shortcut: the same inputs and outputs as
``cv2.calibrateHandEye``, with the forward kinematics in both setups.

The checked solvers validate concrete input once (``robocal.lie.check_pose_pairs``: shapes, NaN,
orthonormality, counts; ``hecal.checks.diagnostics.check_observability``: pure translation, parallel
axes, rotations too small for the noise) and then run one module-level jitted, vmapped core over
all batch dimensions. Inside your own ``jit`` / ``vmap`` use ``hecal.closed_form.axxb.solve`` and
``hecal.closed_form.axzb.solve`` directly (no checks).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from hecal.checks.diagnostics import check_observability, suspect_poses
from hecal.closed_form import axxb, axzb, screw
from robocal.lie import check_pose_pair_shapes, check_pose_pairs, inverse
from robocal.se3 import compose as _compose
from robocal.se3 import inverse_rt as _inv_rt
from robocal.se3 import numpy_inverse
from robocal.se3 import pose as _pose
from robocal.se3 import split as _split

__all__ = [
    "AXXB_METHODS",
    "AXZB_METHODS",
    "PAIR_SCHEMES",
    "SETUPS",
    "solve_axxb",
    "solve_axzb",
    "relative_motions",
    "calibrate_hand_eye",
]

#: methods of ``solve_axxb`` (see ``hecal.closed_form.axxb`` for each one's math and reference)
AXXB_METHODS: tuple[str, ...] = axxb.METHODS
#: methods of ``solve_axzb`` (see ``hecal.closed_form.axzb``)
AXZB_METHODS: tuple[str, ...] = axzb.METHODS
#: pair schemes of ``relative_motions``
PAIR_SCHEMES: tuple[str, ...] = axxb.PAIR_SCHEMES
#: setups of ``calibrate_hand_eye``
SETUPS: tuple[str, ...] = ("eye_in_hand", "eye_to_hand")


def _check_choice(value, allowed: tuple[str, ...], what: str) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"unknown {what} {value!r}; expected one of {', '.join(allowed)}.")
    return value


# --------------------------------------------------------------------------------------------
# Pair schemes and builders (pure JAX, any batch shape (..., N, 4, 4))
# --------------------------------------------------------------------------------------------


def _is_numpy(*arrays) -> bool:
    return all(isinstance(a, np.ndarray | list | tuple) for a in arrays)


def _inv(T):
    """Rigid inverse; numpy for numpy input, ``robocal.lie.inverse`` otherwise."""
    return numpy_inverse(T) if isinstance(T, np.ndarray) else inverse(T)


def _keep(T):
    """numpy stays numpy (lists become numpy), anything else becomes a jax array."""
    return np.asarray(T) if _is_numpy(T) else jnp.asarray(T)


def relative_motions(
    A: Float[Array, "... N 4 4"], B: Float[Array, "... N 4 4"], pairs: str = "consecutive"
) -> tuple[Float[Array, "... K 4 4"], Float[Array, "... K 4 4"]]:
    """Motion pairs ``A_ij = A_i^-1 A_j``, ``B_ij = B_i^-1 B_j`` from absolute poses.

    If ``A_i X = Z B_i`` for all ``i``, then ``A_ij X = X B_ij``. ``pairs`` picks the ``(i, j)``:

    * ``"consecutive"``: ``(k, k+1)``, ``K = N - 1`` (cost linear in ``N``; the default);
    * ``"star"``: ``(0, k)``, ``K = N - 1``;
    * ``"all"``: every ``i < j``, ``K = N (N - 1) / 2`` (what OpenCV's ``calibrateHandEye`` uses,
      which makes its cost quadratic in ``N``).

    Any leading batch shape. Pure JAX under ``jit`` (``N`` static); numpy in, numpy out
    (no dispatch or compilation for concrete arrays).
    """
    _check_choice(pairs, PAIR_SCHEMES, "pair scheme")
    xp = np if _is_numpy(A, B) else jnp
    A = xp.asarray(A)
    B = xp.asarray(B)
    if pairs == "consecutive":  # slices (views), not index arrays (copies)
        i, j = slice(None, -1), slice(1, None)
    elif pairs == "star":  # pose 0 broadcast against the others
        i, j = slice(0, 1), slice(1, None)
    else:
        i, j = axxb.pair_indices(A.shape[-3], pairs)
    if xp is np:
        return _inv(A[..., i, :, :]) @ A[..., j, :, :], _inv(B[..., i, :, :]) @ B[..., j, :, :]

    # (R, t) products as broadcast sums: batched 4x4 matmuls are slow under vmap on CPU
    def rel(T):
        return _pose(*_compose(*_inv_rt(*_split(T[..., i, :, :])), *_split(T[..., j, :, :])))

    return rel(A), rel(B)


# --------------------------------------------------------------------------------------------
# Checked, batched solvers
# --------------------------------------------------------------------------------------------


#: problems per chunk of a large batch: chunks are vmapped and run one after the other, which
#: keeps the working set in cache (about 4x faster than one vmap over 10^4 problems on CPU)
CHUNK = 512


#: pairs per vmapped chunk of a batch of problems: 10,000 problems of N = 20 (190 pairs each)
#: ran in 0.20-0.27 s at 4096 (16 problems a step), 0.27 s at 2048, 0.39 s at 8192 and
#: 0.49 s at 16384 (2 cores, float64): the chunk's per-pair arrays stay in the L2 cache
BATCH_PAIRS = 4096


def batched_over_problems(core, A, B, index):
    """``core(A[k], B[k], index)`` for every problem ``k`` of the stacks: one ``vmap``, or a
    ``lax.map`` over chunks of :data:`CHUNK` problems when the batch is larger."""
    if A.shape[0] > CHUNK:  # static; _pad makes the batch a multiple of CHUNK
        return jax.lax.map(lambda ab: core(ab[0], ab[1], index), (A, B), batch_size=CHUNK)
    return jax.vmap(core, in_axes=(0, 0, None))(A, B, index)


# One compiled kernel per (batch size, N, dtype) serves every method: the method index is a
# run-time (unbatched) argument of a lax.switch, so switching methods never recompiles.
@jax.jit
def _axxb_batched(A, B, index):
    return batched_over_problems(axxb.solve_indexed, A, B, index)


@partial(jax.jit, static_argnames=("method", "pairs", "invert"))
def _axxb_pairs_batched(A, B, method, pairs, invert):
    """``X`` and the ``suspect_poses`` flag of each problem of absolute poses; ``invert`` says
    which side is inverted first (the setups of ``calibrate_hand_eye``)."""
    k = len(axxb.pair_indices(A.shape[1], pairs)[0])
    # about BATCH_PAIRS pairs per vmapped chunk (a power of two of problems, at most CHUNK)
    size = int(min(CHUNK, 2 ** max(0, int(np.log2(max(1, BATCH_PAIRS // k))))))

    def one(ab):
        A, B = (
            _pose(*_inv_rt(*_split(T))) if inv else T for T, inv in zip(ab, invert, strict=True)
        )
        return axxb.solve_pairs(A, B, method, pairs), suspect_poses(A, B)

    if A.shape[0] > size:
        return jax.lax.map(one, (A, B), batch_size=size)
    return jax.vmap(one)((A, B))


@jax.jit
def _axzb_batched(A, B, index):
    return batched_over_problems(axzb.solve_indexed, A, B, index)


def _as_jax(A: np.ndarray, B: np.ndarray):
    """Flatten the batch to ``P`` problems and pad it (repeating the last problem) to a multiple
    of 8, or of ``CHUNK`` above ``CHUNK``, so that nearby batch sizes share one compiled kernel
    (``P = 1`` stays 1).
    Returns the padded jax arrays and ``P``."""
    n = A.shape[-3]
    A = A.reshape((-1, n, 4, 4))
    B = B.reshape((-1, n, 4, 4))
    p = A.shape[0]
    # a single problem is not padded: with all N (N - 1) / 2 pairs of a large N, eight copies
    # would cost eight times the work
    pad = 0 if p == 1 else -p % (8 if p <= CHUNK else CHUNK)
    if pad:
        A = np.concatenate([A, np.repeat(A[-1:], pad, axis=0)])
        B = np.concatenate([B, np.repeat(B[-1:], pad, axis=0)])
    dtype = jnp.result_type(A.dtype, B.dtype)
    return jnp.asarray(A, dtype=dtype), jnp.asarray(B, dtype=dtype), p


def solve_axxb(
    A: Float[Array, "... N 4 4"],
    B: Float[Array, "... N 4 4"],
    method: str = "park",
    pairs: str | None = None,
) -> Float[Array, "... 4 4"]:
    """Closed-form hand-eye ``X`` of ``A_k X = X B_k`` from motion pairs.

    ``A``, ``B``: with ``pairs=None`` (default), *relative motions* of shape ``(..., N, 4, 4)``,
    ``N >= 2``, e.g. from ``relative_motions``. With ``pairs`` one of ``PAIR_SCHEMES``,
    *absolute poses* ``(..., N, 4, 4)``, ``N >= 3``, whose motions ``A_i^-1 A_j``,
    ``B_i^-1 B_j`` of that scheme are formed inside the compiled kernel
    (``hecal.closed_form.axxb.solve_pairs``): the same estimate as ``relative_motions`` then
    ``solve_axxb``, with the checks on the ``N`` poses, and for ``"park"`` on all
    ``N (N - 1) / 2`` pairs about two orders of magnitude faster than that route.
    Leading dimensions are independent problems.
    ``method``: one of ``AXXB_METHODS`` (``hecal.closed_form.axxb`` gives the math and references).
    ``pairs``: ``None``, or the pair scheme of absolute poses (see above).

    Returns ``X`` of shape ``(..., 4, 4)``, in the dtype of the input (float32 or float64).

    Raises ``ValueError`` for an unknown method or scheme, mismatched shapes, too few poses,
    NaN, non-orthonormal rotations, and ``hecal.DegenerateMotionError`` for motions that do not
    determine ``X`` (pure translation, parallel rotation axes, rotations below the noise),
    naming the unobservable direction. With ``pairs`` the observability check runs on the star
    motions ``A_0^-1 A_k``: every other motion is composed of them, so they span the same axes.
    """
    _check_choice(method, AXXB_METHODS, "AX=XB method")
    if pairs is None:
        A, B = check_pose_pairs(A, B, min_count=2, names=("A (motions)", "B (motions)"))
        check_observability(A, B)
        Aj, Bj, p = _as_jax(A, B)
        X = _axxb_batched(Aj, Bj, jnp.int32(AXXB_METHODS.index(method)))
        return X[:p].reshape(A.shape[:-3] + (4, 4))
    _check_choice(pairs, PAIR_SCHEMES, "pair scheme")
    return _axxb_on_poses(A, B, method, pairs, (False, False), ("A (poses)", "B (poses)"))


def _axxb_on_poses(A, B, method: str, pairs: str, invert: tuple[bool, bool], names) -> np.ndarray:
    """``solve_axxb(A', B', method, pairs)`` on absolute poses, ``A'``, ``B'`` the poses inverted
    where ``invert`` says, checked as ``check_pose_pairs`` then ``check_observability`` on the
    star motions would, at the cost of one fused pass: the compiled solver flags the problems
    those checks might refuse (``hecal.checks.diagnostics.suspect_poses``), and only when it flags
    one do the numpy checks run, to decide and to name the cause."""
    A, B = check_pose_pair_shapes(A, B, 3, names)
    Aj, Bj, p = _as_jax(A, B)
    X, suspect = _axxb_pairs_batched(Aj, Bj, method, pairs, invert)
    if bool(np.asarray(suspect[:p]).any()):
        A, B = check_pose_pairs(A, B, min_count=3, names=names)
        A, B = (_inv(T) if inv else T for T, inv in zip((A, B), invert, strict=True))
        check_observability(*relative_motions(A, B, "star"))
    return np.asarray(X[:p]).reshape(A.shape[:-3] + (4, 4))


def solve_axzb(
    A: Float[Array, "... N 4 4"], B: Float[Array, "... N 4 4"], method: str = "shah"
) -> tuple[Float[Array, "... 4 4"], Float[Array, "... 4 4"]]:
    """Closed-form ``(X, Z)`` of ``A_i X = Z B_i`` from absolute pose pairs.

    ``A``, ``B``: absolute poses of shape ``(..., N, 4, 4)``, ``N >= 3`` (e.g. from a builder:
    ``eye_to_hand`` for the seed's rig, ``robot_world`` for OpenCV's robot-world setup).
    ``method``: one of ``AXZB_METHODS`` (``hecal.closed_form.axzb`` gives the math and references).

    Returns ``(X, Z)``, each ``(..., 4, 4)``. Raises ``ValueError`` like ``solve_axxb``; the
    observability check runs on the motions ``A_0^-1 A_k``, ``B_0^-1 B_k`` of each problem.
    """
    _check_choice(method, AXZB_METHODS, "AX=ZB method")
    A, B = check_pose_pairs(A, B, min_count=3, names=("A", "B"))
    check_observability(*relative_motions(A, B, "star"))
    Aj, Bj, p = _as_jax(A, B)
    X, Z = _axzb_batched(Aj, Bj, jnp.int32(AXZB_METHODS.index(method)))
    batch = A.shape[:-3]
    return X[:p].reshape(batch + (4, 4)), Z[:p].reshape(batch + (4, 4))


def calibrate_hand_eye(
    T_base_gripper: Float[Array, "... N 4 4"],
    T_cam_target: Float[Array, "... N 4 4"],
    setup: str = "eye_in_hand",
    method: str = "park",
    pairs: str = "all",
) -> Float[Array, "... 4 4"]:
    """What ``cv2.calibrateHandEye`` returns for the same setup, as a 4x4 (OpenCV-compatible).

    ``T_base_gripper``: robot forward kinematics, ``(..., N, 4, 4)``, ``N >= 3``. For
    eye-to-hand do *not* invert it yourself (OpenCV wants ``T_gripper_base`` there; we
    take the forward kinematics in both setups and invert internally).
    ``T_cam_target``: calibration target seen by the camera (OpenCV ``target2cam``).
    ``setup``: ``"eye_in_hand"`` (camera on the gripper) returns ``T_gripper_cam`` (OpenCV
    ``cam2gripper``); ``"eye_to_hand"`` (camera fixed, target on the gripper) returns
    ``T_base_cam`` (OpenCV ``cam2base``).
    ``method``: one of ``AXXB_METHODS``; ``"tsai"``, ``"park"``, ``"horaud"``, ``"andreff"``,
    ``"daniilidis"`` are OpenCV's ``CALIB_HAND_EYE_*`` (see ``hecal.closed_form.axxb`` for
    where ours differs by design).
    ``pairs``: ``"all"`` (default) uses every pair ``i < j`` as OpenCV does, in OpenCV's order and
    direction (``A = A_j^-1 A_i``), so the result matches OpenCV on noisy data too;
    ``"consecutive"`` or ``"star"`` make the cost linear in ``N``.

    Raises ``ValueError`` on bad input (see ``solve_axxb``).
    """
    _check_choice(setup, SETUPS, "setup")
    _check_choice(method, AXXB_METHODS, "AX=XB method")
    _check_choice(pairs, PAIR_SCHEMES, "pair scheme")
    Tbg, Tct = check_pose_pair_shapes(
        T_base_gripper, T_cam_target, 3, ("T_base_gripper", "T_cam_target")
    )
    # eye in hand: A = T_base_gripper, B = T_cam_target^-1 (hecal.eye_in_hand); eye to hand:
    # Z = T_base_cam is the X of the inverted poses, A_i^-1 Z = X B_i^-1. OpenCV's pair (i < j)
    # is the motion A_j^-1 A_i: the "i < j" pairs of the reversed sequence.
    Tbg, Tct = Tbg[..., ::-1, :, :], Tct[..., ::-1, :, :]
    invert = (setup == "eye_to_hand", True)
    return _axxb_on_poses(Tbg, Tct, method, pairs, invert, ("T_base_gripper", "T_cam_target"))


def closed_forms(A, B, axxb_methods: tuple[str, ...], axzb_methods: tuple[str, ...], noise):
    """``[(X, Z or None)]`` of every closed form on absolute poses ``A``, ``B`` ``(N, 4, 4)``, in
    the order ``axxb_methods + axzb_methods``; pure JAX, unchecked (for ``jit`` / ``vmap`` over
    trials). The AX = XB methods take the motions of all pairs (formed in the kernel; Park never
    forms them). The screw registration is weighted by ``noise`` (a ``hecal.NoiseModel``), as
    ``hecal.calibrate(problem, method="screw")`` weights it by the problem's; a noise-free model
    has no weights to give, so identity covariances (unit weights) then. The classic methods take
    no weights."""
    out = []
    XZ_screw = None  # both screw methods are the one registration of all pairs of poses
    if screw.METHOD in axxb_methods or screw.METHOD_AXZB in axzb_methods:
        cA, cB = noise.covariances(A.shape[0], A.dtype)
        free = (
            jnp.trace(cA, axis1=-2, axis2=-1).sum() + jnp.trace(cB, axis1=-2, axis2=-1).sum() == 0
        )
        eye = jnp.eye(6, dtype=A.dtype)
        XZ_screw = tuple(screw.solve_axzb(A, B, jnp.where(free, eye, cA), jnp.where(free, eye, cB)))
    for m in axxb_methods:
        if m == screw.METHOD:
            out.append((XZ_screw[0], None))
        else:
            out.append((axxb.solve_pairs(A, B, m, "all"), None))
    for m in axzb_methods:
        out.append(XZ_screw if m == screw.METHOD_AXZB else tuple(axzb.solve(A, B, m)))
    return out
