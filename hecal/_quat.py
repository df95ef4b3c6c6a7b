"""Unit-quaternion and small linear-algebra helpers shared by the closed-form solvers.

Quaternions are ``wxyz`` (scalar first, jaxlie's order), Hamilton product, and the rotation of a
unit quaternion ``q`` is ``R(q) v = q v q^*``. Everything is pure JAX, batched over leading axes,
and keeps the input dtype (float32 or float64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "quat_from_matrix",
    "quat_to_matrix",
    "quat_mul",
    "quat_conj",
    "quat_left",
    "quat_right",
    "quat_rotvec",
    "skew",
    "project_so3",
    "align_signs",
    "spd_solve",
    "det3",
]


def skew(v: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """``[v]_x`` with ``[v]_x w = v x w``."""
    z = jnp.zeros_like(v[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            jnp.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            jnp.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def quat_from_matrix(R: Float[Array, "... 3 3"]) -> Float[Array, "... 4"]:
    """Unit quaternion ``wxyz`` of a rotation matrix, with ``w >= 0``.

    Shepperd's method without branches: the four candidate formulas are evaluated and the one with
    the largest pivot (``1 + tr``, ``1 + 2 R_ii - tr``) is kept, so the division is always by a
    number of at least 1/2 and the result is accurate at every angle, 180 degrees included. The
    candidate is normalised, which also absorbs a slightly non-orthonormal input.
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    t0 = 1.0 + m00 + m11 + m22
    t1 = 1.0 + m00 - m11 - m22
    t2 = 1.0 - m00 + m11 - m22
    t3 = 1.0 - m00 - m11 + m22
    c0 = jnp.stack([t0, m21 - m12, m02 - m20, m10 - m01], axis=-1)
    c1 = jnp.stack([m21 - m12, t1, m01 + m10, m02 + m20], axis=-1)
    c2 = jnp.stack([m02 - m20, m01 + m10, t2, m12 + m21], axis=-1)
    c3 = jnp.stack([m10 - m01, m02 + m20, m12 + m21, t3], axis=-1)
    cands = jnp.stack([c0, c1, c2, c3], axis=-2)  # (..., 4 candidates, 4)
    pivots = jnp.stack([t0, t1, t2, t3], axis=-1)
    k = jnp.argmax(pivots, axis=-1)
    q = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0).astype(q.dtype)


def quat_to_matrix(q: Float[Array, "... 4"]) -> Float[Array, "... 3 3"]:
    """Rotation matrix of a quaternion ``wxyz`` (normalised first)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_left(p: Float[Array, "... 4"]) -> Float[Array, "... 4 4"]:
    """``L(p)`` with ``L(p) q = p q`` (Horaud & Dornaika's ``Q(p)``)."""
    w, x, y, z = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, -z, y], -1),
            jnp.stack([y, z, w, -x], -1),
            jnp.stack([z, -y, x, w], -1),
        ],
        axis=-2,
    )


def quat_right(p: Float[Array, "... 4"]) -> Float[Array, "... 4 4"]:
    """``R(p)`` with ``R(p) q = q p`` (Horaud & Dornaika's ``W(p)``)."""
    w, x, y, z = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, z, -y], -1),
            jnp.stack([y, -z, w, x], -1),
            jnp.stack([z, y, -x, w], -1),
        ],
        axis=-2,
    )


def quat_mul(p: Float[Array, "... 4"], q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product ``p q``."""
    return jnp.einsum("...ij,...j->...i", quat_left(p), q)


def quat_conj(q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    """Conjugate ``q^*`` (the inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_rotvec(q: Float[Array, "... 4"]) -> Float[Array, "... 3"]:
    """Rotation vector ``theta * axis`` of a unit quaternion, for either sign of ``q``.

    ``theta = 2 atan2(|v|, w)`` lies in ``[0, 2 pi]``: a quaternion with ``w < 0`` gives the other
    branch of the logarithm (angle ``2 pi - theta`` about the opposite axis). The solvers use that
    to keep the logarithms of the two sides of a pair on the same branch near 180 degrees. The
    formula is accurate at every angle (no ``arccos`` of a number close to 1).
    """
    v = q[..., 1:]
    w = q[..., 0]
    n = jnp.linalg.norm(v, axis=-1)
    small = n < jnp.sqrt(jnp.finfo(q.dtype).eps)
    n_safe = jnp.where(small, 1.0, n)
    # theta / n -> 2 / w as n -> 0 (error of order n^2).
    factor = jnp.where(small, 2.0 / jnp.where(small, w, 1.0), 2.0 * jnp.arctan2(n, w) / n_safe)
    return v * factor[..., None]


def det3(M: Float[Array, "... 3 3"]) -> Float[Array, "..."]:
    """Determinant of 3x3 matrices by the triple product (cheaper to compile than an LU)."""
    return jnp.einsum("...i,...i->...", M[..., 0, :], jnp.cross(M[..., 1, :], M[..., 2, :]))


def spd_solve(M: Float[Array, "n n"], b: Float[Array, " n"]) -> Float[Array, " n"]:
    """Solve ``M x = b`` for a symmetric positive definite normal matrix ``M``.

    3x3: the adjugate (closed form); larger: Cholesky. Both compile much faster under ``vmap``
    than ``jnp.linalg.solve`` (LU with pivoting), and ``M`` is SPD whenever the problem is
    observable (which the user-facing functions check).
    """
    if M.shape[-1] == 3:
        c0 = jnp.cross(M[1], M[2])
        c1 = jnp.cross(M[2], M[0])
        c2 = jnp.cross(M[0], M[1])
        adj = jnp.stack([c0, c1, c2], axis=-1)  # M adj = det I (M symmetric)
        return adj @ b / (M[0] @ c0)
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(M), b)


def max_trace_quat(K: Float[Array, "3 3"]) -> Float[Array, "4"]:
    """Unit quaternion of the rotation ``R`` maximising ``tr(R^T K)`` (Davenport's q-method).

    ``tr(R(q)^T K) = q^T H q`` with ``H`` the symmetric 4x4 matrix of Horn (1987) built from
    ``K``; the maximiser is its top eigenvector. A 4x4 ``eigh`` is much cheaper than a 3x3 SVD
    under ``vmap`` on CPU, and the result is a proper rotation by construction.
    """
    kxx, kxy, kxz = K[0, 0], K[0, 1], K[0, 2]
    kyx, kyy, kyz = K[1, 0], K[1, 1], K[1, 2]
    kzx, kzy, kzz = K[2, 0], K[2, 1], K[2, 2]
    H = jnp.stack(
        [
            jnp.stack([kxx + kyy + kzz, kzy - kyz, kxz - kzx, kyx - kxy]),
            jnp.stack([kzy - kyz, kxx - kyy - kzz, kxy + kyx, kxz + kzx]),
            jnp.stack([kxz - kzx, kxy + kyx, kyy - kxx - kzz, kyz + kzy]),
            jnp.stack([kyx - kxy, kxz + kzx, kyz + kzy, kzz - kxx - kyy]),
        ]
    )
    _, V = jnp.linalg.eigh(H)
    return V[:, -1]


def project_so3(M: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    """Closest rotation to ``M`` in the Frobenius norm, i.e. ``argmax_R tr(R^T M)``.

    Equal to ``U diag(1, 1, det(U V^T)) V^T`` from the SVD ``M = U S V^T``, computed by the
    q-method (``max_trace_quat``).
    """
    return quat_to_matrix(max_trace_quat(M))


def align_signs(
    qA: Float[Array, "N 4"], qB: Float[Array, "N 4"], qX: Float[Array, "4"]
) -> Float[Array, "N 4"]:
    """Flip the signs of ``qB`` so that ``qA_k`` and ``qX qB_k qX^*`` point the same way.

    The quaternion forms of ``A_k X = X B_k`` (``qA qX = +- qX qB``) hold with a ``+`` only when
    the two sides of each pair use the same sign; ``w >= 0`` on both sides is ambiguous when a
    motion turns by nearly 180 degrees (``w ~ 0``). ``qX`` is a first estimate that gives those
    pairs no weight (``hecal.axxb._anchor``); it need only be good to well under 90 degrees.
    """
    qBx = quat_mul(quat_mul(qX, qB), quat_conj(qX))
    s = jnp.where(jnp.sum(qA * qBx, axis=-1) < 0, -1.0, 1.0).astype(qB.dtype)
    return qB * s[..., None]
