"""Least squares of ``tau = Phi beta``: the normal equations, (weighted) least squares (QR or
CholeskyQR2) and Gautier's two-step weighted least squares.

``Phi (T, n, P)`` is a stacked regressor (``T`` samples, ``n`` joints, ``P`` parameters) and
``tau (T, n)`` the torques; the system has ``M = T n`` rows, sample-major. These are the one
implementation of each estimator: :func:`dynid.identify` and :func:`dynid.identification_posterior`
use them, and so does the dynid task of :mod:`experiments`.

- :func:`least_squares`: ``beta = argmin |S^-1/2 (Phi beta - tau)|^2`` by Householder QR (or
  CholeskyQR2 of the column-scaled regressor, ``solver="cholesky_qr2"``), rows of joint ``j``
  scaled by ``weights[j] = 1 / sigma_j`` (or unscaled). Covariance (Gautier 1991; Swevers et al.
  1997): ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (M - P)`` without weights (white,
  equal noise on every row: a lower bound for filtered, resampled data), ``(Phi^T S^-1 Phi)^-1``
  with them (known variances).
- :func:`weighted_least_squares`: Gautier's two steps (Gautier, "Numerical calculation of the base
  inertial parameters of robots", 1991; Gautier and Poignet 2001): OLS, then each joint's rows
  weighted by ``1 / sigma_j``, ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals;
  :func:`fit_weighted_least_squares` runs it compiled, for many fits of varying sample counts
  (a sweep's trials).
- :func:`normal_equations`: ``Phi^T S^-1 Phi``, ``Phi^T S^-1 tau`` (float64, on the host) for the
  physically consistent estimate and its posterior, which work on the factor of
  :func:`factor_normal_equations` (``P`` residuals instead of ``M``).
  :func:`dynid.batch.regressor_normal_equations` builds the same :class:`NormalEquations` for the
  robot's own regressor straight from the states, without stacking it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from robocal.hac import COVARIANCES, HacCovariance, hac_covariance

__all__ = [
    "NormalEquations",
    "normal_equations",
    "factor_normal_equations",
    "LeastSquares",
    "SOLVERS",
    "least_squares",
    "WeightedLeastSquares",
    "weighted_least_squares",
    "padded_samples",
    "row_weights",
    "group_noise_std",
    "fit_weighted_least_squares",
]


class NormalEquations(NamedTuple):
    """Accumulated least-squares normal equations of ``tau = W p``.

    ``WtW = sum W^T W``, ``Wty = sum W^T tau``, ``yty = sum |tau|^2``, ``n_rows`` the number of
    scalar equations (samples x joints). The least-squares estimate solves ``WtW p = Wty`` and
    the residual sum of squares is ``yty - 2 p.Wty + p.WtW p``.
    """

    WtW: Float[Array, "p p"]
    Wty: Float[Array, " p"]
    yty: Float[Array, ""]
    n_rows: Float[Array, ""]


def normal_equations(
    Phi: Float[Array, "T n P"], tau: Float[Array, "T n"], joint_weights=None
) -> NormalEquations:
    """The normal equations of ``tau = Phi beta`` with the rows of joint ``j`` scaled by
    ``joint_weights[j]`` (``1 / sigma_j``; none: unscaled; ``(T, n)``: one weight per row, e.g.
    per log and joint), in float64 numpy arrays."""
    T, n = np.shape(tau)
    w = row_weights(np.ones(n) if joint_weights is None else joint_weights)
    A = np.asarray((Phi * w[..., None]).reshape(T * n, -1), dtype=np.float64)
    y = np.asarray((tau * w).reshape(-1), dtype=np.float64)
    return NormalEquations(A.T @ A, A.T @ y, y @ y, np.float64(T * n))


def factor_normal_equations(ne: NormalEquations) -> tuple[np.ndarray, np.ndarray]:
    """``R, z`` with ``|R p - z|^2 = p^T G p - 2 b^T p + const`` on the range of ``G = WtW``
    (``b = Wty``), from the eigendecomposition of ``G`` (directions below ``1e-13`` of its largest
    eigenvalue dropped)."""
    G, b = np.asarray(ne.WtW), np.asarray(ne.Wty)
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    keep = w > 1e-13 * w.max()
    Vk, wk = V[:, keep], w[keep]
    R = np.sqrt(wk)[:, None] * Vk.T
    z = (Vk.T @ b) / np.sqrt(wk)
    return R, z


def row_weights(w):
    """Weights ``(n,)`` per joint as ``(1, n)``, or ``(T, n)`` per row unchanged: broadcastable
    against ``tau (T, n)``."""
    return w[None, :] if w.ndim == 1 else w


def group_noise_std(
    residuals: Float[Array, "T n"], groups, n_groups: int, n_parameters: int, leverage=None
):
    """Per group (log) ``l`` and joint ``j`` the noise ``sigma_lj`` (``(L, n)``) of residuals
    of a fit with ``n_parameters`` parameters: ``sigma_lj^2 = |r_lj|^2 / (T_l - h_lj)`` with
    ``h_lj`` the parameters' degrees of freedom spent on those rows: the sum of their
    ``leverage (T, n)`` (diagonal of the hat matrix; unbiased for the fit that weighted them),
    or without it ``P T_l / (T n)`` (Gautier's single-log ``|r_j|^2 / (T - P / n)``, shared by
    samples). ``groups (T,)``: the log of each sample."""
    T, n = residuals.shape
    onehot = jax.nn.one_hot(jnp.asarray(groups), n_groups, dtype=residuals.dtype)  # (T, L)
    ss = onehot.T @ (residuals * residuals)
    if leverage is None:
        dof = jnp.sum(onehot, axis=0)[:, None] * (1.0 - n_parameters / (T * n))
    else:
        dof = jnp.sum(onehot, axis=0)[:, None] - onehot.T @ leverage
    return jnp.sqrt(ss / dof)


class LeastSquares(NamedTuple):
    """``beta``, its covariance, per-joint residual std and the residuals ``(T, n)``."""

    beta: Array
    covariance: Array
    residual_std: Array
    residuals: Array


SOLVERS = ("qr", "cholesky_qr2")
"""Factorisations of the (weighted) regressor that :func:`least_squares` offers."""


def _solve(A, y, solver: str):
    """``beta`` of ``min |A beta - y|`` and ``(A^T A)^-1``."""
    P = A.shape[1]
    if solver == "qr":
        Q, R = jnp.linalg.qr(A)
        beta = jax.scipy.linalg.solve_triangular(R, Q.T @ y, lower=False)
        Rinv = jax.scipy.linalg.solve_triangular(R, jnp.eye(P, dtype=R.dtype), lower=False)
        return beta, Rinv @ Rinv.T
    if solver == "cholesky_qr2":
        # CholeskyQR2 (Fukaya, Nakatsukasa et al. 2014; Yamamoto et al. 2015) of the column-scaled
        # regressor: A_s = Q1 R1 with R1 the Cholesky factor of A_s^T A_s, then once more on Q1
        # (R = R2 R1). As accurate as Householder QR while cond(A_s) < 1 / sqrt(eps), the limit of
        # dynid's excitation check, and all matrix products: no LAPACK QR, whose threads crawl
        # on a loaded CPU next to XLA's.
        norms = jnp.sqrt(jnp.sum(A * A, axis=0))
        scale = jnp.where(norms > 0, norms, 1.0)
        As = A / scale
        eye = jnp.eye(P, dtype=A.dtype)
        R1i = jax.scipy.linalg.solve_triangular(jnp.linalg.cholesky(As.T @ As).T, eye, lower=False)
        Q1 = As @ R1i
        R2i = jax.scipy.linalg.solve_triangular(jnp.linalg.cholesky(Q1.T @ Q1).T, eye, lower=False)
        Rinv = R1i @ R2i
        beta = Rinv @ (R2i.T @ (Q1.T @ y))
        return beta / scale, (Rinv @ Rinv.T) / jnp.outer(scale, scale)
    raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")


def least_squares(
    Phi: Float[Array, "T n P"],
    tau: Float[Array, "T n"],
    weights: Float[Array, " n"] | None = None,
    n_samples=None,
    solver: str = "qr",
) -> LeastSquares:
    """(Weighted) least squares of ``tau = Phi beta``; pure JAX, vmappable over ``tau``.

    ``weights`` (``1 / sigma_j`` per joint, or ``(T, n)`` per row) given: rows of joint ``j``
    are scaled by it and the covariance is ``(Phi^T S^-1 Phi)^-1`` (known variances, Gautier's
    WLS); otherwise ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (T n - P)``.
    ``residual_std[j]`` is ``sqrt(|r_j|^2 / (T - P / n))`` (unweighted residuals).
    ``n_samples``: the number ``T`` of real samples when the arrays are padded with zero
    samples after them (which change neither the fit nor the residual sums; default
    ``Phi.shape[0]``; may be traced). ``solver``: ``"qr"`` (Householder QR, the default) or
    ``"cholesky_qr2"`` (CholeskyQR2 of the column-scaled regressor: the same estimate to
    rounding, ~1e-13 relative for a well excited regressor, in matrix products; many times
    faster on a loaded CPU).
    """
    T, n, P = Phi.shape
    T = T if n_samples is None else n_samples
    w = row_weights(jnp.ones(n, Phi.dtype) if weights is None else weights)
    A = (Phi * w[..., None]).reshape(-1, P)
    y = (tau * w).reshape(-1)
    beta, unscaled = _solve(A, y, solver)
    r = tau - jnp.einsum("tnp,p->tn", Phi, beta)
    dof = T * n - P
    if weights is None:
        cov = unscaled * (jnp.sum(r * r) / dof)
    else:
        cov = unscaled
    residual_std = jnp.sqrt(jnp.sum(r * r, axis=0) / (dof / n))
    return LeastSquares(beta, cov, residual_std, r)


class WeightedLeastSquares(NamedTuple):
    """Gautier's two steps: the ``ols`` fit, the joint ``weights = 1 / sigma_j`` from its
    residuals and the weighted fit ``wls`` (its ``beta`` and ``covariance``, white residuals,
    are the estimate); ``hac``: the covariance of ``wls.beta`` for residuals correlated in time
    (:func:`robocal.hac.hac_covariance`), when asked for (:func:`fit_weighted_least_squares`)."""

    ols: LeastSquares
    weights: Array
    wls: LeastSquares
    hac: HacCovariance | None = None


def weighted_least_squares(
    Phi: Float[Array, "T n P"],
    tau: Float[Array, "T n"],
    ols: LeastSquares | None = None,
    n_samples=None,
    solver: str = "qr",
    groups=None,
    n_groups: int = 1,
    iterations: int = 3,
) -> WeightedLeastSquares:
    """Gautier's two-step weighted least squares of ``tau = Phi beta`` (module docstring).

    ``ols``: the first step when already computed (``least_squares(Phi, tau)``); ``n_samples``
    and ``solver`` as for :func:`least_squares`. Pure JAX, vmappable over ``tau``.
    ``groups (T,)`` (``0 .. n_groups - 1``): samples from several logs, each with its own noise
    per joint (:func:`group_noise_std`); then ``weights`` is ``(n_groups, n)`` and the second
    step weights each row by its log's and joint's ``1 / sigma_lj``, re-estimated from the
    weighted residuals ``iterations`` times (feasible generalised least squares).
    """
    if ols is None:
        ols = least_squares(Phi, tau, n_samples=n_samples, solver=solver)
    tiny = jnp.finfo(Phi.dtype).tiny
    if groups is None:
        w = 1.0 / jnp.maximum(ols.residual_std, tiny)
        wls = least_squares(Phi, tau, weights=w, n_samples=n_samples, solver=solver)
        return WeightedLeastSquares(ols, w, wls)
    g = jnp.asarray(groups)
    sigma = group_noise_std(ols.residuals, g, n_groups, Phi.shape[-1])
    # A noisy log's error leaks into the quiet ones' OLS residuals through the shared estimate:
    # re-estimate from the weighted fit, each log's degrees of freedom from its rows' leverages
    # (the diagonal of the weighted hat matrix), until the noise levels settle (feasible GLS)
    for _ in range(iterations + 1):
        w = 1.0 / jnp.maximum(sigma, tiny)  # (L, n)
        wls = least_squares(Phi, tau, weights=w[g], solver=solver)
        Aw = Phi * w[g][..., None]
        leverage = jnp.einsum("tjp,pq,tjq->tj", Aw, wls.covariance, Aw)
        sigma = group_noise_std(wls.residuals, g, n_groups, Phi.shape[-1], leverage)
    return WeightedLeastSquares(ols, w, wls)


def padded_samples(T: int, chunk: int = 2048) -> int:
    """A sample count ``>= T`` from few distinct values: powers of two (at least 64) up to
    ``chunk``, then multiples of ``chunk`` (so that a jitted fit compiles a few times, not once
    for every ``T``)."""
    if T > chunk:
        return -(-T // chunk) * chunk
    return max(64, 1 << (T - 1).bit_length())


def _weighted_least_squares_hac(Phi, tau, n_samples, solver: str, covariance: str):
    fit = weighted_least_squares(Phi, tau, n_samples=n_samples, solver=solver)
    if covariance == "white":
        return fit
    hac = hac_covariance(
        Phi, fit.wls.residuals, fit.weights, n_samples=n_samples, beta=fit.wls.beta
    )
    return fit._replace(hac=hac)


_weighted_least_squares_jit = jax.jit(
    _weighted_least_squares_hac, static_argnames=("solver", "covariance")
)


def fit_weighted_least_squares(
    Phi, tau, solver: str = "qr", covariance: str = "white"
) -> WeightedLeastSquares:
    """:func:`weighted_least_squares` of host arrays ``Phi (T, n, P)``, ``tau (T, n)``, compiled
    for zero-padded sample counts (:func:`padded_samples`): one compilation serves many ``T``.
    ``covariance="hac"`` adds ``.hac``, the covariance for residuals correlated in time
    (:func:`robocal.hac.hac_covariance`, default bandwidth). Returns numpy arrays, the residuals
    cut back to the ``T`` samples."""
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
    Phi, tau = np.asarray(Phi), np.asarray(tau)
    T = Phi.shape[0]
    pad = padded_samples(T) - T
    if pad:  # on the host: no compilation for each new T
        Phi = np.concatenate([Phi, np.zeros((pad,) + Phi.shape[1:], Phi.dtype)])
        tau = np.concatenate([tau, np.zeros((pad,) + tau.shape[1:], tau.dtype)])
    fit = jax.device_get(
        _weighted_least_squares_jit(Phi, tau, T, solver=solver, covariance=covariance)
    )
    cut = lambda ls: ls._replace(residuals=ls.residuals[:T])  # noqa: E731
    return WeightedLeastSquares(cut(fit.ols), fit.weights, cut(fit.wls), fit.hac)
