r"""Differentiable SE(3) losses for ``A_k X = X B_k`` and ``A_k X = Z B_k`` (pure JAX).

Residuals (jaxlie tangent order, translation first):

* relative motions, ``A_k X = X B_k``:  ``e_k = log((A_k X)^-1 X B_k)``
* absolute poses,  ``A_k X = Z B_k``:  ``e_k = log((Z B_k)^-1 A_k X)``

Maximum likelihood with noise on both A and B
---------------------------------------------
Measured poses are right perturbations of the truth (``hecal.ml.noise``): ``A_k = A_k* exp(a_k)``,
``B_k = B_k* exp(b_k)``. For the absolute model ``A_k* X = Z B_k*``, so ``(Z B_k*)^-1 A_k* = X^-1``
and, using ``T exp(v) T^-1 = exp(Ad_T v)``,

    (Z B_k)^-1 A_k X = exp(-b_k) X^-1 exp(a_k) X = exp(-b_k) exp(Ad_{X^-1} a_k)
    =>  e_k = Ad_{X^-1} a_k - b_k + O(|a|^2 + |b|^2).

The relative model gives ``e_k = b_k - Ad_{X^-1} a_k + O(2)`` in the same way. Both have the
first-order covariance

    S_k(X) = Ad_{X^-1} Sigma_A_k Ad_{X^-1}^T + Sigma_B_k,

and the whitened residual is ``r_k = L_k^-1 e_k`` with ``S_k = L_k L_k^T`` (Cholesky). This is the
Gauss-Helmert (errors-in-variables) form of the full ML problem: for fixed (X, Z), minimising
``|a_k|^2_{Sigma_A} + |b_k|^2_{Sigma_B}`` over the unknown true poses subject to the (linearised)
constraint leaves exactly ``|r_k|^2``. So ``0.5 sum |r_k|^2`` is the negative profile
log-likelihood, ``log p = -0.5 |r|^2 + const``; profiling the nuisance poses out of a Gaussian
likelihood adds no log-determinant term. ``S_k`` is evaluated at the current X, so the weighting
is re-linearised at every step. ``full_ml_residuals`` states the un-eliminated problem (X, Z and the
true A poses as unknowns) for checking this derivation; it is not needed for solving.

Relative motions built from absolute poses (``A_i^-1 A_{i+1}``) share a pose between neighbours
and are correlated. The residuals here treat each given motion pair as an independent
measurement whose noise is the noise model's. For motions derived from absolute poses the exact
ML is the absolute formulation (``A_i X = Z B_i``, eye-in-hand with ``B_i`` the inverse of the
camera pose), which has no correlation; ``hecal.calibrate`` of an absolute-pose problem solves
it and X is read off with Z as a nuisance unknown. This is the recommended route and the one our
evidence uses.

Strobl-Hirzinger metric
-----------------------
``se3_distance`` is the weighted metric of Strobl and Hirzinger (IROS 2006, "Optimal hand-eye
calibration"): ``d^2 = (angle / sigma_r)^2 + (|t_1 - t_2| / sigma_t)^2``, rotation against
translation balanced by the noise scales; ``weighted_residuals`` is its residual-vector form on
the SE(3) log. With an isotropic noise model and X = I it coincides with ``whitened_residuals``.

An all-zero ``NoiseModel`` means unknown noise: ``S_k = I`` (1 rad weighs as 1 m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float

from hecal.ml.noise import NoiseModel
from robocal.se3 import adjoint as _adjoint
from robocal.se3 import adjoint_inv as _adjoint_inv
from robocal.se3 import coeffs as _coeffs
from robocal.se3 import compose as _compose
from robocal.se3 import exp_rt as _exp_rt
from robocal.se3 import inverse as _inv
from robocal.se3 import inverse_rt as _inv_rt
from robocal.se3 import log_rt as _log_rt
from robocal.se3 import mm as _mm
from robocal.se3 import mv as _mv
from robocal.se3 import numpy_inverse, numpy_log
from robocal.se3 import pose as _pose
from robocal.se3 import so3_log as _so3_log
from robocal.se3 import split as _split

__all__ = [
    "motion_residuals",
    "absolute_residuals",
    "numpy_residuals",
    "residual_covariances",
    "whitened_residuals",
    "weighted_residuals",
    "se3_distance",
    "strobl_weights",
    "negative_log_likelihood",
    "full_ml_residuals",
    "retract",
    "is_shared",
    "first_order_jacobian",
    "absolute_cost_and_gradient",
    "first_order_information",
]


def _se3(T):
    return jaxlie.SE3.from_matrix(T)


def first_order_jacobian(B: Float[Array, "N 4 4"], absolute: bool) -> Float[Array, "N 6 p"]:
    r"""Jacobian of the raw residuals ``e_k`` w.r.t. ``delta`` to first order in ``e_k``.

    Absolute poses: ``(Z e^{dz} B_k)^-1 A_k X e^{dx} = e^{-Ad_{B_k^-1} dz} E_k e^{dx}``, so
    ``de_k = dx - Ad_{B_k^-1} dz + O(|e_k| |delta|)``: ``J_k = [I, -Ad_{B_k^-1}]`` (6 x 12).
    Motion pairs: ``(A_k X e^d)^-1 X e^d B_k = e^{-d} E_k e^{Ad_{B_k^-1} d}``, so
    ``J_k = Ad_{B_k^-1} - I`` (6 x 6). Exact when the residuals vanish; it depends on the data
    only, which makes it the fixed Hessian model of ``hecal.ml.refine.refine_fast``.
    """
    Ad = _adjoint(_inv(B))
    eye = jnp.broadcast_to(jnp.eye(6, dtype=B.dtype), Ad.shape)
    return jnp.concatenate([eye, -Ad], -1) if absolute else Ad - eye


def first_order_information(
    X: Float[Array, "4 4"], B: Float[Array, "N 4 4"], noise: NoiseModel, absolute: bool
) -> Float[Array, "p p"]:
    """``H = sum_k J_k^T S_k(X)^-1 J_k`` of :func:`first_order_jacobian` (``p`` = 12 or 6).

    The information matrix of the whitened residuals to first order (``hecal.crlb``'s, at the
    measured poses), the fixed Hessian of ``hecal.ml.refine.refine_fast``, written to stay cheap
    under ``jax.vmap`` (unrolled 6x6 inverse, elementwise products).
    """
    n = B.shape[0]
    S = residual_covariances(X, noise, n, B.dtype, compact=True)
    eye = jnp.broadcast_to(jnp.eye(6, dtype=B.dtype), S.shape)
    W = _solve_spd(eye, S[..., None, :, :])[1]  # S^-1 (symmetric): rows S^-1 e_j
    # J_k = [I, -Ad_k] (absolute) or Ad_k - I (motions), Ad_k = Ad_{B_k^-1}: H is made of
    # sum W, sum W Ad_k and sum Ad_k^T W Ad_k. W Ad_k is materialised once (a fused product
    # would recompute it for every entry of Ad_k^T W Ad_k; batched small GEMMs are slower still).
    Ad = _adjoint(_inv(B))
    WAd = jax.lax.optimization_barrier(_mm(W, Ad))
    s_W = jnp.sum(jnp.broadcast_to(W, (n, 6, 6)), 0)
    s_WAd = jnp.sum(WAd, 0)
    s_AdWAd = jnp.sum(_mm(jnp.swapaxes(Ad, -1, -2), WAd), 0)
    if not absolute:
        return s_AdWAd - s_WAd - s_WAd.T + s_W
    top = jnp.concatenate([s_W, -s_WAd], 1)
    return jnp.concatenate([top, jnp.concatenate([-s_WAd.T, s_AdWAd], 1)], 0)


def retract(T: Float[Array, "4 4"], delta: Float[Array, "6"]) -> Float[Array, "4 4"]:
    """``T @ exp(delta)`` (right retraction, jaxlie tangent order)."""
    return _pose(*_compose(*_split(T), *_exp_rt(delta)))


def motion_residuals(
    X: Float[Array, "4 4"], A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"]
) -> Float[Array, "N 6"]:
    """``e_k = log((A_k X)^-1 X B_k)`` for motion pairs; zero when ``A_k X = X B_k``."""
    RX, tX = _split(X)
    left = _inv_rt(*_compose(*_split(A), RX, tX))
    return _log_rt(*_compose(*left, *_compose(RX, tX, *_split(B))))


def absolute_residuals(
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"],
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
) -> Float[Array, "N 6"]:
    """``e_k = log((Z B_k)^-1 A_k X)`` for absolute poses; zero when ``A_k X = Z B_k``."""
    left = _inv_rt(*_compose(*_split(Z), *_split(B)))
    return _log_rt(*_compose(*left, *_compose(*_split(A), *_split(X))))


def numpy_residuals(X, Z, A, B) -> np.ndarray:
    """:func:`absolute_residuals` (``Z`` given) or :func:`motion_residuals` (``Z is None``) in
    numpy float64, for summaries and warnings at the boundary, which are not worth a compiled
    program each: ``(N, 6)``, translation first."""
    X, A, B = (np.asarray(T, np.float64) for T in (X, A, B))
    if Z is None:
        return numpy_log(numpy_inverse(A @ X) @ X @ B)
    return numpy_log(numpy_inverse(np.asarray(Z, np.float64) @ B) @ A @ X)


def residual_covariances(
    X: Float[Array, "4 4"], noise: NoiseModel, n: int, dtype=None, compact: bool = False
) -> Float[Array, "n 6 6"]:
    """First-order residual covariances ``S_k = Ad_{X^-1} Sigma_A_k Ad_{X^-1}^T + Sigma_B_k``.

    Identity for an all-zero (unknown) noise model. ``compact=True`` returns shape ``(1, 6, 6)``
    when every measurement has the same covariance (:func:`is_shared`), which broadcasts against
    the ``n`` measurements: whatever uses it then factorises one matrix, not ``n``.
    """
    dtype = dtype or X.dtype
    if compact and is_shared(noise):
        n = 1
    SA, SB = noise.covariances(n, dtype)
    Ad = _adjoint_inv(X)
    S = _mm(_mm(Ad, SA), Ad.T) + SB
    eye = jnp.broadcast_to(jnp.eye(6, dtype=dtype), S.shape)
    return jnp.where(noise.is_unspecified, eye, S)


def _cholesky(S):
    """Unrolled Cholesky factor of ``S (..., n, n)``: ``L[i][j]`` arrays of shape ``(...)``.

    6x6 is tiny: written elementwise over the leading (batch) axes so that it fuses under vmap;
    a LAPACK call per matrix and per evaluation otherwise dominates the batched solvers' cost.
    """
    n = S.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = S[..., j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (S[..., i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    return L


def _forward(L, e):
    """``L^-1 e`` (forward substitution), ``e (..., n)``."""
    y = []
    for i in range(len(L)):
        y.append((e[..., i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    return y


def _whiten(e: Float[Array, "N 6"], S: Float[Array, "*N 6 6"]) -> Float[Array, "N 6"]:
    """``L_k^-1 e_k`` with ``S_k = L_k L_k^T``; ``S`` of shape ``(N, 6, 6)``, or ``(1, 6, 6)``
    / ``(6, 6)`` for one covariance shared by all k (unrolled, see :func:`_cholesky`)."""
    return jnp.stack(_forward(_cholesky(S), e), -1)


def _solve_spd(e, S):
    """``(L^-1 e, S^-1 e)`` with ``S = L L^T``, both ``(..., n)``."""
    L = _cholesky(S)
    y = _forward(L, e)
    n = len(L)
    u = [None] * n
    for i in reversed(range(n)):
        u[i] = (y[i] - sum(L[k][i] * u[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(y, -1), jnp.stack(u, -1)


def _dot(a, b):
    return jnp.sum(a * b, -1)


def _jinv(w, theta2, d, alpha, v):
    """``(I + alpha [w]x + d [w]x^2) v`` with ``[w]x^2 v = w (w.v) - theta^2 v``."""
    return (
        v
        + alpha * jnp.cross(w, v)
        + d[..., None] * (w * _dot(w, v)[..., None] - theta2[..., None] * v)
    )


def _log_coeffs(theta2):
    """``d(s)`` of ``J_l^-1(w) = I - [w]x / 2 + d [w]x^2`` (``s = theta^2``) and ``d'(s)``.

    ``d = 1 / s - cot(theta / 2) / (2 theta)``,
    ``d' = -1 / s^2 + (1 + sin(theta) / theta) / (4 s (1 - cos theta))``; Taylor series
    ``1/12 + s/720 + s^2/30240`` and ``1/720 + s/15120 + s^2/403200 + s^3/11975040`` near 0.
    """
    a, b, _ = _coeffs(theta2)
    small = theta2 < 1e-3
    s1 = jnp.where(small, 1.0, theta2)
    d = jnp.where(small, 1 / 12 + theta2 / 720 + theta2**2 / 30240, (1 - a / (2 * b)) / s1)
    small_p = theta2 < 0.1
    s2 = jnp.where(small_p, 1.0, theta2)
    t = jnp.sqrt(s2)
    dp = jnp.where(
        small_p,
        1 / 720 + theta2 / 15120 + theta2**2 / 403200 + theta2**3 / 11975040,
        -1 / s2**2 + (1 + jnp.sin(t) / t) / (4 * s2 * (1 - jnp.cos(t))),
    )
    return d, dp


def absolute_cost_and_gradient(
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"],
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    noise: NoiseModel,
) -> tuple[Float[Array, ""], Float[Array, "12"]]:
    r"""``f = 0.5 |r|^2`` of :func:`whitened_residuals` (absolute poses) and its exact gradient
    w.r.t. ``delta = (delta_X, delta_Z)`` at 0, in closed form.

    With ``E_k = (R, t) = B_k^-1 Z^-1 A_k X``, ``e_k = log E_k = (rho, w)``,
    ``rho = J_l^-1(w) t``, ``u_k = S_k^-1 e_k`` and ``f = 0.5 sum_k e_k^T u_k``:

    * ``E_k -> exp(-v) E_k exp(delta_X)``, ``v = Ad_{B_k^-1} delta_Z``, moves ``t`` by
      ``R rho_X - w_v x t - rho_v`` and ``w`` by ``J_r^-1(w) w_X - J_l^-1(w) w_v`` (SO(3)
      Jacobians: ``J_l^-1 = I - [w]x / 2 + d [w]x^2``, ``J_r^-1(w) = J_l^-1(-w)``). With the
      cotangents ``tbar = J_l^-1(w)^T u_rho`` and ``wbar = u_w + d(J_l^-1(w) t)/dw^T u_rho``,
      ``g_X += (R^T tbar, J_r^-1(w)^T wbar)``,
      ``g_Z += Ad_{B_k^-1}^T (-tbar, -J_l^-1(w)^T wbar - t x tbar)``;
    * the whitening: ``S_k(delta_X) = (I - ad_delta) P (I - ad_delta)^T + Sigma_B_k``,
      ``P = Ad_{X^-1} Sigma_A_k Ad_{X^-1}^T``, so ``df = u_k^T ad_delta (P u_k)`` and, with
      ``q = P u_k``, ``g_X += (q_w x u_rho, q_rho x u_rho + q_w x u_w)``.

    The same numbers as ``jax.grad`` of :func:`negative_log_likelihood` (checked in the tests)
    at a fraction of its cost under ``jax.vmap`` (no reverse pass: reverse mode through the
    log and the compositions dominates a batched solver's step). It is the gradient of
    ``hecal.ml.refine.refine_fast``'s iteration.
    """
    n = A.shape[0]
    RBi, tBi = _inv_rt(*_split(B))
    RZi, tZi = _inv_rt(*_split(Z))
    RX, tX = _split(X)
    R, t = _compose(RBi, tBi, *_compose(*_compose(RZi, tZi, *_split(A)), RX, tX))
    w = _so3_log(R)
    theta2 = _dot(w, w)
    d, dp = _log_coeffs(theta2)
    e = jnp.concatenate([_jinv(w, theta2, d, -0.5, t), w], -1)
    S = residual_covariances(X, noise, n, e.dtype, compact=True)
    y, u = _solve_spd(e, S)
    u_rho, u_w = u[..., :3], u[..., 3:]
    tbar = _jinv(w, theta2, d, 0.5, u_rho)
    # d/dw of u . (d(s) (w (w.t) - s t)) - u . (w x t) / 2, s = |w|^2
    uw, wt, ut = _dot(u_rho, w), _dot(w, t), _dot(u_rho, t)
    wbar = (
        u_w
        - 0.5 * jnp.cross(t, u_rho)
        + (2 * dp * (uw * wt - theta2 * ut))[..., None] * w
        + d[..., None] * (u_rho * wt[..., None] + t * uw[..., None] - 2 * w * ut[..., None])
    )
    Rt = jnp.swapaxes(R, -1, -2)
    g_x = jnp.concatenate([_mv(Rt, tbar), _jinv(w, theta2, d, -0.5, wbar)], -1)
    g_rho_v = -tbar
    g_w_v = -_jinv(w, theta2, d, 0.5, wbar) - jnp.cross(t, tbar)
    # Ad_{B^-1}^T (g_rho, g_w) = (R_Bi^T g_rho, R_Bi^T (g_w - t_Bi x g_rho))
    RBit = jnp.swapaxes(RBi, -1, -2)
    g_z = jnp.concatenate([_mv(RBit, g_rho_v), _mv(RBit, g_w_v - jnp.cross(tBi, g_rho_v))], -1)
    # dependence of the whitening on X (none for an unknown noise model: S = I)
    SA, _ = noise.covariances(S.shape[0], e.dtype)
    Ad = _adjoint_inv(X)
    P = jnp.where(noise.is_unspecified, 0.0, _mm(_mm(Ad, SA), Ad.T))
    q = _mv(P, u)
    q_rho, q_w = q[..., :3], q[..., 3:]
    g_s = jnp.concatenate(
        [jnp.cross(q_w, u_rho), jnp.cross(q_rho, u_rho) + jnp.cross(q_w, u_w)], -1
    )
    g = jnp.concatenate([jnp.sum(g_x + g_s, 0), jnp.sum(g_z, 0)])
    return 0.5 * jnp.sum(y**2), g


def is_shared(noise: NoiseModel) -> bool:
    """Statically: does every measurement have the same covariance (scalar levels, one 6x6)?"""
    scalars = all(
        jnp.ndim(getattr(noise, k)) == 0 for k in ("rot_A", "trans_A", "rot_B", "trans_B")
    )
    covs = all(c is None or jnp.ndim(c) == 2 for c in (noise.cov_A, noise.cov_B))
    return scalars and covs


def whitened_residuals(
    delta: Float[Array, " p"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"] | None,
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    noise: NoiseModel,
) -> Float[Array, "6N"]:
    """Whitened ML residuals at ``X @ exp(delta[:6])`` (and ``Z @ exp(delta[6:12])``).

    ``delta`` has shape ``(6,)`` when ``Z is None`` (``A_k X = X B_k`` on motion pairs) or
    ``(12,)`` for ``(X, Z)`` (``A_k X = Z B_k`` on absolute poses), X first, each block in
    jaxlie order (translation, rotation). Returns ``r`` of shape ``(6N,)`` with
    ``log-likelihood = -0.5 |r|^2 + const`` (see the module docstring for the derivation).
    """
    Xd = retract(X, delta[:6])
    n = A.shape[0]
    if Z is None:
        e = motion_residuals(Xd, A, B)
    else:
        Zd = retract(Z, delta[6:12])
        e = absolute_residuals(Xd, Zd, A, B)
    return _whiten(e, residual_covariances(Xd, noise, n, e.dtype, compact=True)).reshape(-1)


def negative_log_likelihood(delta, X, Z, A, B, noise) -> Float[Array, ""]:
    """``0.5 |r|^2``: the negative log-likelihood up to a constant."""
    r = whitened_residuals(delta, X, Z, A, B, noise)
    return 0.5 * jnp.sum(r**2)


def strobl_weights(noise: NoiseModel, n: int) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Strobl-Hirzinger weights ``(1 / sigma_r, 1 / sigma_t)`` from a noise model.

    ``sigma^2`` is the mean over measurements of the summed A and B variances of each block (the
    lever-arm coupling is neglected, as in the paper's metric); an unknown (all-zero) model gives
    unit weights.
    """
    sA, sB = noise.std_diagonals(n)
    var = sA**2 + sB**2
    var_t = jnp.mean(var[:, :3])
    var_r = jnp.mean(var[:, 3:])
    unknown = noise.is_unspecified
    w_r = jnp.where(unknown, 1.0, 1.0 / jnp.sqrt(jnp.where(var_r > 0, var_r, 1.0)))
    w_t = jnp.where(unknown, 1.0, 1.0 / jnp.sqrt(jnp.where(var_t > 0, var_t, 1.0)))
    return w_r, w_t


def se3_distance(T1, T2, rot_weight=1.0, trans_weight=1.0) -> Float[Array, "..."]:
    """Strobl-Hirzinger metric ``sqrt((w_r angle)^2 + (w_t |t1 - t2|)^2)`` between poses."""
    from robocal.lie import rotation_error, translation_error

    return jnp.sqrt(
        (rot_weight * rotation_error(T1, T2)) ** 2 + (trans_weight * translation_error(T1, T2)) ** 2
    )


def weighted_residuals(delta, X, Z, A, B, rot_weight=1.0, trans_weight=1.0) -> Float[Array, "6N"]:
    """Residual vector of the Strobl-Hirzinger metric: the SE(3) log, blocks scaled by weights."""
    Xd = retract(X, delta[:6])
    if Z is None:
        e = motion_residuals(Xd, A, B)
    else:
        e = absolute_residuals(Xd, retract(Z, delta[6:12]), A, B)
    w = jnp.concatenate(
        [jnp.broadcast_to(trans_weight, (3,)), jnp.broadcast_to(rot_weight, (3,))]
    ).astype(e.dtype)
    return (e * w).reshape(-1)


def full_ml_residuals(
    params: tuple[Float[Array, "6"], Float[Array, "6"], Float[Array, "N 6"]],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"],
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    noise: NoiseModel,
) -> Float[Array, "12N"]:
    """The un-eliminated ML problem of ``A_k X = Z B_k``, for checking the Gauss-Helmert form.

    Unknowns ``params = (dX, dZ, u)``: ``X' = X exp(dX)``, ``Z' = Z exp(dZ)`` and the true robot
    poses ``A_k* = A_k exp(u_k)``; the true tracker poses follow as ``B_k* = Z'^-1 A_k* X'``.
    Residuals: ``Sigma_A^-1/2 u_k`` (``a_k = -u_k``) and ``Sigma_B^-1/2 log(B_k*^-1 B_k)``.
    Needs a positive-definite ``Sigma_A`` and ``Sigma_B``.
    """
    dX, dZ, u = params
    Xs = _se3(retract(X, dX))
    Zs = _se3(retract(Z, dZ))
    n = A.shape[0]
    SA, SB = noise.covariances(n, A.dtype)

    def one(a, b, uk):
        a_true = _se3(a) @ jaxlie.SE3.exp(uk)
        b_true = Zs.inverse() @ a_true @ Xs
        return (b_true.inverse() @ _se3(b)).log()

    eb = jax.vmap(one)(A, B, u)
    return jnp.concatenate([_whiten(u, SA).reshape(-1), _whiten(eb, SB).reshape(-1)])
