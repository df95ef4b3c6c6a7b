r"""The SE(3) / SO(3) kernels every hecal module computes with (pure JAX, any batch shape).

Poses are 4x4 ``T_a_b`` (``p_a = T_a_b p_b``) or ``(R, t)`` pairs; tangents are jaxlie's
``(translation rho, rotation omega)``; ``exp`` / ``log`` are SE(3)'s (``T = exp(xi)`` with
``R = exp(omega^)``, ``t = V(omega) rho``). They compute the same maps as jaxlie (checked in the
tests against jaxlie and scipy's ``expm`` / ``logm``) but skip its quaternion round trip, which
makes them several times cheaper where they run most: vmapped over 10^5 trials in the sweeps.
Measured reasons for writing them by hand (on the 2-core CPU machines): batched 3x3 / 4x4 matmuls
and a gather's transpose (a scatter) run one tiny item at a time under ``vmap`` on CPU, together
2-3x the cost of the residual gradient; products here are broadcast sums and ``log`` picks its
axis near pi with masks. At the numpy boundary scipy's ``Rotation`` is used instead
(``hecal.data.io``); ``robocal.lie`` is the jaxlie-based user API (``make_pose``, ``inverse``, ...).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

__all__ = [
    "numpy_adjoint",
    "numpy_log",
    "rotation_vectors",
    "numpy_exp",
    "mm",
    "mv",
    "hat",
    "coeffs",
    "split",
    "pose",
    "exp_rt",
    "exp",
    "compose",
    "inverse_rt",
    "so3_log",
    "log_rt",
    "log",
    "inverse",
    "adjoint_inv",
    "adjoint",
]


# Lean matrix forms of exp / log / adjoint. They compute the same maps as jaxlie (checked in the
# tests) but skip the quaternion round trip, which makes the residuals several times cheaper to
# compile under the solvers' nested jacfwd / linearize. Poses travel as (R, t): products of 3x3
# blocks are written as broadcast-and-sum (``mm``, ``mv``) and the log picks its axis without
# a gather, so that under vmap XLA fuses the whole residual into a few loops over the batch
# (batched dots of 3x3 / 4x4 blocks, and a gather's transpose, a scatter, run one tiny item at a
# time on CPU: together 2-3x the cost of the residual gradient).


def mm(a, b):
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def mv(a, x):
    return jnp.sum(a * x[..., None, :], axis=-1)


def hat(w):
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -w[..., 2], w[..., 1]], -1),
            jnp.stack([w[..., 2], z, -w[..., 0]], -1),
            jnp.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def coeffs(theta2):
    """``sin t / t``, ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` with series near 0."""
    small = theta2 < 1e-3
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    a = jnp.where(small, 1 - theta2 / 6 + theta2**2 / 120, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - jnp.cos(t)) / t2)
    c = jnp.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (t - jnp.sin(t)) / (t2 * t))
    return a, b, c


def split(T):
    return T[..., :3, :3], T[..., :3, 3]


def pose(R, t):
    top = jnp.concatenate([R, t[..., None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], R.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], -2)


def exp_rt(xi):
    """``exp(xi)`` as ``(R, t)``, xi = (rho, omega) (jaxlie order)."""
    rho, w = xi[..., :3], xi[..., 3:]
    W = hat(w)
    a, b, c = coeffs(jnp.sum(w**2, -1))
    eye = jnp.eye(3, dtype=xi.dtype)
    W2 = mm(W, W)
    R = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    return R, mv(V, rho)


def exp(xi):
    """``exp(xi)`` as a 4x4 matrix, xi = (rho, omega) (jaxlie order)."""
    return pose(*exp_rt(xi))


def compose(R1, t1, R2, t2):
    """``(R1, t1) (R2, t2)``."""
    return mm(R1, R2), mv(R1, t2) + t1


def inverse_rt(R, t):
    Rt = jnp.swapaxes(R, -1, -2)
    return Rt, -mv(Rt, t)


def so3_log(R):
    """Rotation vector of R (|w| <= pi), accurate near 0 and near pi."""
    v = 0.5 * jnp.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    cos = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    sin = jnp.sqrt(jnp.sum(v**2, -1))
    theta = jnp.arctan2(sin, cos)
    # Generic and small angles: w = theta / sin * v (series 1 + t^2 / 6 near 0).
    small = sin < 1e-6
    factor = jnp.where(small, 1.0 + theta**2 / 6, theta / jnp.where(small, 1.0, sin))
    w_generic = factor[..., None] * v
    # Near pi, v loses the axis: read it from the symmetric part, a a^T = (S - cos I) / (1 - cos),
    # the column of its largest diagonal entry (picked by masks, not a gather).
    S = 0.5 * (R + jnp.swapaxes(R, -1, -2))
    aaT = (S - cos[..., None, None] * jnp.eye(3, dtype=R.dtype)) / jnp.maximum(1.0 - cos, 1.0)[
        ..., None, None
    ]
    d0, d1, d2 = aaT[..., 0, 0], aaT[..., 1, 1], aaT[..., 2, 2]
    j0 = (d0 >= d1) & (d0 >= d2)
    j1 = ~j0 & (d1 >= d2)
    col = jnp.where(
        j0[..., None], aaT[..., :, 0], jnp.where(j1[..., None], aaT[..., :, 1], aaT[..., :, 2])
    )
    dj = jnp.where(j0, d0, jnp.where(j1, d1, d2))
    axis = col / jnp.sqrt(jnp.maximum(dj, 1e-30))[..., None]
    sgn = jnp.where(jnp.sum(axis * v, -1) < 0, -1.0, 1.0)
    w_pi = (sgn * theta)[..., None] * axis
    return jnp.where((cos < -0.9)[..., None], w_pi, w_generic)


def log_rt(R, t):
    """``log((R, t))`` = (rho, omega) in jaxlie order."""
    w = so3_log(R)
    W = hat(w)
    theta2 = jnp.sum(w**2, -1)
    a, b, _ = coeffs(theta2)
    small = theta2 < 1e-3
    # V^-1 = I - W / 2 + d W^2, d = (1 - a / (2 b)) / theta^2 (series 1/12 + theta^2 / 720).
    d = jnp.where(small, 1 / 12 + theta2 / 720, (1 - a / (2 * b)) / jnp.where(small, 1.0, theta2))
    Vinv = jnp.eye(3, dtype=R.dtype) - 0.5 * W + d[..., None, None] * mm(W, W)
    return jnp.concatenate([mv(Vinv, t), w], -1)


def log(T):
    """``log(T)`` = (rho, omega) in jaxlie order."""
    return log_rt(*split(T))


def inverse(T):
    return pose(*inverse_rt(*split(T)))


def adjoint_inv(X):
    """``Ad_{X^-1}`` in jaxlie order: ``[[R^T, -R^T [t]x], [0, R^T]]``."""
    Rt = X[:3, :3].T
    top = jnp.concatenate([Rt, -mm(Rt, hat(X[:3, 3]))], -1)
    bottom = jnp.concatenate([jnp.zeros_like(Rt), Rt], -1)
    return jnp.concatenate([top, bottom], -2)


def adjoint(T):
    """``Ad_T`` in jaxlie order, batched: ``[[R, [t]x R], [0, R]]``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    top = jnp.concatenate([R, mm(hat(t), R)], -1)
    bottom = jnp.concatenate([jnp.zeros_like(R), R], -1)
    return jnp.concatenate([top, bottom], -2)


# numpy forms for the data boundary (pairing, interpolation of recorded streams, checks)


def numpy_adjoint(T: Float[np.ndarray, "... 4 4"]) -> Float[np.ndarray, "... 6 6"]:
    """:func:`adjoint` in numpy, batched: ``[[R, [t]x R], [0, R]]`` (jaxlie order)."""
    T = np.asarray(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    tx = np.zeros(T.shape[:-2] + (3, 3), dtype=T.dtype)
    tx[..., 0, 1], tx[..., 0, 2], tx[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    tx = tx - np.swapaxes(tx, -1, -2)
    Ad = np.zeros(T.shape[:-2] + (6, 6), dtype=T.dtype)
    Ad[..., :3, :3] = Ad[..., 3:, 3:] = R
    Ad[..., :3, 3:] = tx @ R
    return Ad


def rotation_vectors(R: Float[np.ndarray, "... 3 3"]) -> Float[np.ndarray, "... 3"]:
    """Rotation vectors ``theta * a`` of rotation matrices (numpy, batched), ``theta in [0, pi]``.

    The angle is ``atan2(|v| / 2, (tr R - 1) / 2)`` with ``v`` the skew part, accurate near 0 and
    pi. The axis comes from ``v`` below 90 degrees and from the symmetric part
    ``(R + R^T) / 2 - cos(theta) I = (1 - cos theta) a a^T`` above (where ``v`` vanishes at pi),
    with its sign taken from ``v``.
    """
    R = np.ascontiguousarray(R)
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    vn = np.linalg.norm(v, axis=-1)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    theta = np.arctan2(0.5 * vn, c)
    tiny = np.finfo(R.dtype).tiny
    axis = v / np.maximum(vn, tiny)[..., None]
    big = c < 0  # usually few: only those take the symmetric-part branch
    if big.any():
        Rb, cb, vb = R[big], c[big], v[big]
        S = 0.5 * (Rb + np.swapaxes(Rb, -1, -2)) - cb[:, None, None] * np.eye(3, dtype=R.dtype)
        col = np.argmax(np.diagonal(S, axis1=-2, axis2=-1), axis=-1)
        a = S[np.arange(S.shape[0]), :, col]
        a = a / np.maximum(np.linalg.norm(a, axis=-1), tiny)[:, None]
        sign = np.where(np.einsum("ni,ni->n", a, vb) < 0, -1.0, 1.0).astype(R.dtype)
        axis[big] = a * sign[:, None]
    return axis * theta[..., None]


def _skew_np(w: np.ndarray) -> np.ndarray:
    z = np.zeros_like(w[..., 0])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        axis=-2,
    )


def _coefficients_np(th: np.ndarray):
    """``sin/th``, ``(1 - cos)/th^2``, ``(th - sin)/th^3``, ``(1 - th sin / (2 (1 - cos)))/th^2``.

    Written without cancellation where possible (``1 - cos = 2 sin^2(th/2)``, the last one as
    ``(1 - (th/2) cot(th/2)) / th^2``); the two that still cancel use their Taylor series below
    0.1 rad (truncation error below 1e-15).
    """
    small = th < 0.1
    t = np.where(th > 0, th, 1.0)
    t2 = th * th
    a = np.where(th > 0, np.sin(t) / t, 1.0)
    half = np.where(th > 0, np.sin(0.5 * t) / (0.5 * t), 1.0)
    b = 0.5 * half * half
    c_series = 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880
    d_series = 1 / 12 + t2 / 720 + t2**2 / 30240 + t2**3 / 1209600
    ts = np.where(small, 1.0, t)
    c = np.where(small, c_series, (ts - np.sin(ts)) / ts**3)
    d = np.where(small, d_series, (1 - 0.5 * ts / np.tan(0.5 * ts)) / ts**2)
    return a, b, c, d


def numpy_inverse(T: np.ndarray) -> np.ndarray:
    """Rigid inverse ``[[R^T, -R^T t], [0, 1]]`` of numpy poses ``(..., 4, 4)`` (no dispatch or
    compilation at the data boundary; matmul, much faster than einsum here)."""
    T = np.asarray(T)
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -(R @ T[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def numpy_log(T: np.ndarray) -> np.ndarray:
    """The numpy form of :func:`log` (at the data boundary: no compilation for concrete arrays
    of any length): jaxlie's SE(3) log ``(rho, omega)``, ``rho = V(omega)^-1 t``."""
    w = rotation_vectors(T[..., :3, :3])
    _, _, _, d = _coefficients_np(np.linalg.norm(w, axis=-1))
    W = _skew_np(w)
    Vinv = np.eye(3) - 0.5 * W + d[..., None, None] * (W @ W)
    return np.concatenate([np.einsum("...ij,...j->...i", Vinv, T[..., :3, 3]), w], axis=-1)


def numpy_exp(xi: np.ndarray) -> np.ndarray:
    """The numpy form of :func:`exp`: jaxlie's SE(3) exp of ``(rho, omega)``,
    ``R = exp([w])``, ``t = V(w) rho``."""
    rho, w = xi[..., :3], xi[..., 3:]
    th = np.linalg.norm(w, axis=-1)
    a, b, c, _ = _coefficients_np(th)
    W = _skew_np(w)
    W2 = W @ W
    R = np.eye(3) + a[..., None, None] * W + b[..., None, None] * W2
    V = np.eye(3) + b[..., None, None] * W + c[..., None, None] * W2
    T = np.zeros(xi.shape[:-1] + (4, 4), dtype=xi.dtype)
    T[..., :3, :3] = R
    T[..., :3, 3] = np.einsum("...ij,...j->...i", V, rho)
    T[..., 3, 3] = 1.0
    return T
