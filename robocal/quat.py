"""Unit-quaternion and small linear-algebra helpers shared by the closed-form solvers.

Quaternions are ``wxyz`` (scalar first, jaxlie's order), Hamilton product, and the rotation of a
unit quaternion ``q`` is ``R(q) v = q v q^*``. Everything is pure JAX, batched over leading axes,
and keeps the input dtype (float32 or float64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "quat_from_matrix",
    "quat_to_matrix",
    "quat_mul",
    "quat_conj",
    "quat_left",
    "quat_right",
    "quat_rotvec",
    "atan2",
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
    xp = np if isinstance(p, np.ndarray) else jnp  # numpy in, numpy out: no compilation
    w, x, y, z = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return xp.stack(
        [
            xp.stack([w, -x, -y, -z], -1),
            xp.stack([x, w, -z, y], -1),
            xp.stack([y, z, w, -x], -1),
            xp.stack([z, -y, x, w], -1),
        ],
        axis=-2,
    )


def quat_right(p: Float[Array, "... 4"]) -> Float[Array, "... 4 4"]:
    """``R(p)`` with ``R(p) q = q p`` (Horaud & Dornaika's ``W(p)``)."""
    xp = np if isinstance(p, np.ndarray) else jnp  # numpy in, numpy out: no compilation
    w, x, y, z = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return xp.stack(
        [
            xp.stack([w, -x, -y, -z], -1),
            xp.stack([x, w, z, -y], -1),
            xp.stack([y, -z, w, x], -1),
            xp.stack([z, y, -x, w], -1),
        ],
        axis=-2,
    )


def quat_mul(p: Float[Array, "... 4"], q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product ``p q = (p_w q_w - p_v . q_v, p_w q_v + q_w p_v + p_v x q_v)``."""
    # written out elementwise: as L(p) q, a batched 4x4 dot, it runs one small item at a time
    # under vmap on CPU (measured on Park-Martin's pass over the pairs of 2048 problems of 20
    # poses, with the sign keys of axxb._sign_keys: 42 ms before, 26 ms after, logarithms aside)
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - jnp.sum(pv * qv, axis=-1, keepdims=True)
    return jnp.concatenate([w, pw * qv + qw * pv + jnp.cross(pv, qv)], axis=-1)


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
    factor = jnp.where(small, 2.0 / jnp.where(small, w, 1.0), 2.0 * atan2(n, w) / n_safe)
    return v * factor[..., None]


# Cephes' atan (S. L. Moshier, atan.c): atan(u) = u + u z P(z) / Q(z), z = u^2, on
# |u| <= 0.66, after the reduction u = (t - 1) / (t + 1) of t in (0.66, 1]; Q is monic.
_ATAN_P = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_ATAN_Q = (
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)
#: pi / 4 - fl(pi / 4): the low part of the constants added to the reduced angle
_PI4_LOW = 0.5 * 6.123233995736765886130e-17


def atan2(y: Float[Array, "..."], x: Float[Array, "..."]) -> Float[Array, "..."]:
    """``atan2(y, x)`` in ``[-pi, pi]``, from ``atan(t)`` of ``t = min(|x|, |y|) / max(|x|, |y|)``.

    ``atan(t)`` on ``[0, 1]`` is Cephes' rational approximation (``_ATAN_P``, ``_ATAN_Q``; above
    0.66 after ``atan(t) = pi / 4 + atan((t - 1) / (t + 1))``), then the octant:
    ``pi / 2 - a`` where ``|y| > |x|``, ``pi - a`` where ``x < 0``, the sign of ``y``. Within
    1 ulp of ``numpy.arctan2`` in float64 (2 in float32, of the float64 value;
    ``tests/hecal/test_hecal_quat.py``).
    ``atan2(0, 0) = 0``; NaN in, NaN out. Branch-free, so that XLA vectorises it: its own
    ``atan2`` is a scalar library call on CPU, measured 10x slower, 0.02 us each, which was
    most of the cost of the two rotation logarithms per motion pair of Park-Martin.
    """
    a, b = jnp.abs(y), jnp.abs(x)
    hi = jnp.maximum(a, b)
    t = jnp.minimum(a, b) / jnp.where(hi > 0, hi, 1.0)
    big = t > 0.66
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    p = jnp.full_like(z, _ATAN_P[0])
    for c in _ATAN_P[1:]:
        p = p * z + c
    q = z + _ATAN_Q[0]
    for c in _ATAN_Q[1:]:
        q = q * z + c
    r = u + u * (z * p / q)
    r = jnp.where(big, np.pi / 4 + (r + _PI4_LOW), r)
    r = jnp.where(a > b, (np.pi / 2 - r) + 2 * _PI4_LOW, r)
    r = jnp.where(x < 0, (np.pi - r) + 4 * _PI4_LOW, r)
    return jnp.copysign(r, y)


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
    pairs no weight (``hecal.closed_form.axxb._anchor``); it need only be good to well under 90
    degrees.
    """
    qBx = quat_mul(quat_mul(qX, qB), quat_conj(qX))
    s = jnp.where(jnp.sum(qA * qBx, axis=-1) < 0, -1.0, 1.0).astype(qB.dtype)
    return qB * s[..., None]
