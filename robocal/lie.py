"""SE(3) / SO(3) helpers on 4x4 homogeneous matrices, and the boundary checks on poses.

Conventions (fixed once for the whole package, see ``docs/conventions.md``):

* ``T_a_b`` is a 4x4 homogeneous transform mapping coordinates in frame ``b`` to frame ``a``:
  ``p_a = T_a_b @ p_b``. Arrays of poses have shape ``(..., 4, 4)``.
* Tangent vectors follow jaxlie: ``xi = (rho, omega)``, translation part first, rotation second,
  and perturbations are applied on the right, ``T_perturbed = T @ exp(xi)``.
* Quaternions inside jaxlie are ``wxyz``; file readers name their order explicitly
  (see ``hecal.data.io``).

Everything below the ``check_*`` functions is pure JAX (jit / vmap / grad friendly). The ``check_*``
functions are the user-facing boundary: they run on concrete arrays and raise ``ValueError`` with
a message that names the problem and the fix.

The library computes with :mod:`robocal.se3` (its own SE(3) kernels); :func:`inverse` is that
module's. :func:`exp`, :func:`log`, :func:`so3_exp` and :func:`so3_log` here are jaxlie's maps on
4x4 matrices, kept as an independent implementation: the tests check ``robocal.se3`` against
them, and a user may compute with either.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float

from robocal import se3

__all__ = [
    "check_poses",
    "check_pose_pairs",
    "inverse",
    "exp",
    "log",
    "so3_exp",
    "so3_log",
    "rotation_angle",
    "rotation_error",
    "translation_error",
    "make_pose",
]


def make_pose(R: Float[Array, "... 3 3"], t: Float[Array, "... 3"]) -> Float[Array, "... 4 4"]:
    """Assemble ``[[R, t], [0, 1]]``."""
    R = jnp.asarray(R)
    t = jnp.asarray(t)
    top = jnp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(
        jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4)
    )
    return jnp.concatenate([top, bottom], axis=-2)


def inverse(T: Float[Array, "... 4 4"]) -> Float[Array, "... 4 4"]:
    """Closed-form inverse of a rigid transform, ``T_b_a = T_a_b^-1`` (:func:`robocal.se3.inverse`,
    the one implementation)."""
    return se3.inverse(jnp.asarray(T))


def so3_exp(omega: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """Rodrigues' formula, ``exp([omega]_x)``, batched."""
    omega = jnp.asarray(omega)
    flat = omega.reshape(-1, 3)
    R = jax.vmap(lambda w: jaxlie.SO3.exp(w).as_matrix())(flat)
    return R.reshape(omega.shape[:-1] + (3, 3))


def so3_log(R: Float[Array, "... 3 3"]) -> Float[Array, "... 3"]:
    """Rotation vector ``omega`` with ``R = exp([omega]_x)``, ``|omega| <= pi``, batched."""
    R = jnp.asarray(R)
    flat = R.reshape(-1, 3, 3)
    w = jax.vmap(lambda m: jaxlie.SO3.from_matrix(m).log())(flat)
    return w.reshape(R.shape[:-2] + (3,))


def exp(xi: Float[Array, "... 6"]) -> Float[Array, "... 4 4"]:
    """SE(3) exponential of a jaxlie tangent ``(rho, omega)``, as 4x4 matrices."""
    xi = jnp.asarray(xi)
    flat = xi.reshape(-1, 6)
    T = jax.vmap(lambda v: jaxlie.SE3.exp(v).as_matrix())(flat)
    return T.reshape(xi.shape[:-1] + (4, 4))


def log(T: Float[Array, "... 4 4"]) -> Float[Array, "... 6"]:
    """SE(3) logarithm, jaxlie tangent order ``(rho, omega)``."""
    T = jnp.asarray(T)
    flat = T.reshape(-1, 4, 4)
    xi = jax.vmap(lambda m: jaxlie.SE3.from_matrix(m).log())(flat)
    return xi.reshape(T.shape[:-2] + (6,))


def rotation_angle(R: Float[Array, "... 3 3"]) -> Float[Array, "..."]:
    """Angle of a rotation in [0, pi], robust near 0 and pi (atan2 of sin and cos)."""
    tr = jnp.trace(R, axis1=-2, axis2=-1)
    skew = jnp.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    return jnp.arctan2(0.5 * jnp.linalg.norm(skew, axis=-1), 0.5 * (tr - 1.0))


def rotation_error(T1: Float[Array, "... 4 4"], T2: Float[Array, "... 4 4"]) -> Float[Array, "..."]:
    """Geodesic rotation distance (rad) between the rotation parts of two poses."""
    R = jnp.einsum("...ji,...jk->...ik", T1[..., :3, :3], T2[..., :3, :3])
    return rotation_angle(R)


def translation_error(
    T1: Float[Array, "... 4 4"], T2: Float[Array, "... 4 4"]
) -> Float[Array, "..."]:
    """Euclidean distance (m) between the translation parts of two poses."""
    return jnp.linalg.norm(T1[..., :3, 3] - T2[..., :3, 3], axis=-1)


# --------------------------------------------------------------------------------------------
# Boundary checks (concrete arrays only; raise, never return NaN)
# --------------------------------------------------------------------------------------------


def pose_tolerance(dtype) -> float:
    """The tolerance of the pose checks: the largest deviation of the bottom row from
    ``[0, 0, 0, 1]`` (and a tenth of that of ``R^T R`` from the identity) that a pose of this
    dtype may have: 1e-6 in float64, 1e-4 in float32 (poses read from files of a few digits)."""
    return 1e-6 if np.dtype(dtype) == np.float64 else 1e-4


def check_poses(T, name: str = "poses", min_count: int | None = None) -> np.ndarray:
    """Validate an array of homogeneous transforms at the user-facing boundary.

    Checks shape ``(..., 4, 4)``, finiteness, orthonormal rotation with ``det = +1`` and bottom
    row ``[0, 0, 0, 1]``. Returns the poses as a numpy array (dtype kept if floating).
    Raises ``ValueError`` naming the first offending pose and how to fix it.
    """
    arr = np.asarray(T)
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float64)
    if arr.ndim < 2 or arr.shape[-2:] != (4, 4):
        raise ValueError(
            f"{name}: expected homogeneous transforms of shape (..., 4, 4), got shape {arr.shape}. "
            "Stack the poses as an array of 4x4 matrices "
            "(use hecal.data.io readers for other formats)."
        )
    if min_count is not None:
        n = arr.shape[-3] if arr.ndim >= 3 else 1
        if n < min_count:
            raise ValueError(
                f"{name}: {n} poses given, at least {min_count} are needed. Record more poses."
            )
    bad = ~np.isfinite(arr).all(axis=(-2, -1))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}: pose {idx} contains NaN or infinity. Remove or re-measure that pose."
        )
    tol = pose_tolerance(arr.dtype)
    bottom = arr[..., 3, :]
    bad = np.abs(bottom - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1) > tol
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}: pose {idx} has bottom row {bottom[idx]}, expected [0, 0, 0, 1]. "
            "Pass homogeneous 4x4 transforms T_a_b = [[R, t], [0, 1]]."
        )
    # R^T R - I from the six dot products of R's columns and the determinant as a triple
    # product: elementwise passes, ~10x faster than batched 3x3 matmuls / np.linalg.det on the
    # 10^5 small matrices of a batched study.
    c = [arr[..., :3, k] for k in range(3)]
    err = np.abs(np.einsum("...i,...i->...", c[0], c[0]) - 1.0)
    for a, b, one in ((1, 1, 1.0), (2, 2, 1.0), (0, 1, 0.0), (0, 2, 0.0), (1, 2, 0.0)):
        err = np.maximum(err, np.abs(np.einsum("...i,...i->...", c[a], c[b]) - one))
    R = arr[..., :3, :3]
    det = np.einsum("...i,...i->...", R[..., 0, :], np.cross(R[..., 1, :], R[..., 2, :]))
    bad = (err > 10 * tol) | (det < 0)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}: the rotation of pose {idx} is not orthonormal with det +1 "
            f"(max |R^T R - I| = {err[idx]:.2e}, det = {det[idx]:.6f}). "
            "Re-orthonormalise it (e.g. by SVD) or check the units / quaternion order of the input."
        )
    return arr


def check_pose_pairs(A, B, min_count: int = 2, names=("A", "B")) -> tuple[np.ndarray, np.ndarray]:
    """Validate two matched pose stacks of shape ``(..., N, 4, 4)`` with equal shapes: the
    shapes (:func:`check_pose_pair_shapes`) and every pose's values (:func:`check_poses`)."""
    A, B = check_pose_pair_shapes(A, B, min_count, names)
    return check_poses(A, names[0]), check_poses(B, names[1])


def check_pose_pair_shapes(
    A, B, min_count: int = 2, names=("A", "B")
) -> tuple[np.ndarray, np.ndarray]:
    """The shape part of :func:`check_pose_pairs`: two stacks ``(..., N, 4, 4)`` of equal
    shape with ``N >= min_count``, returned as floating numpy arrays. The values are not looked
    at: the fused solvers screen them in their kernel
    (``hecal.checks.diagnostics.suspect_poses``)."""
    A, B = np.asarray(A), np.asarray(B)
    A, B = (T if np.issubdtype(T.dtype, np.floating) else T.astype(np.float64) for T in (A, B))
    for name, T in zip(names, (A, B), strict=True):
        if T.ndim < 3 or T.shape[-2:] != (4, 4):
            raise ValueError(
                f"{name}: expected a stack of homogeneous transforms of shape (..., N, 4, 4), "
                f"got shape {T.shape}. Stack the poses as an array of 4x4 matrices."
            )
    if A.shape != B.shape:
        raise ValueError(
            f"{names[0]} has shape {A.shape} but {names[1]} has shape {B.shape}: the two pose "
            "lists must be matched one to one (same number of poses, same batch shape)."
        )
    if A.shape[-3] < min_count:
        raise ValueError(
            f"{A.shape[-3]} pose pairs given, at least {min_count} are needed "
            f"(3 or more with rotations about non-parallel axes)."
        )
    return A, B
