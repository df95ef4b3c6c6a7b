"""Least squares of ``tau = Phi beta``: the normal equations, (weighted) least squares by QR and
Gautier's two-step weighted least squares.

``Phi (T, n, P)`` is a stacked regressor (``T`` samples, ``n`` joints, ``P`` parameters) and
``tau (T, n)`` the torques; the system has ``M = T n`` rows, sample-major. These are the one
implementation of each estimator: :func:`dynid.identify` and :func:`dynid.identification_posterior`
use them, and so does the dynid task of :mod:`experiments`.

- :func:`least_squares`: ``beta = argmin |S^-1/2 (Phi beta - tau)|^2`` by QR, rows of joint ``j``
  scaled by ``weights[j] = 1 / sigma_j`` (or unscaled). Covariance (Gautier 1991; Swevers et al.
  1997): ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (M - P)`` without weights (white,
  equal noise on every row: a lower bound for filtered, resampled data), ``(Phi^T S^-1 Phi)^-1``
  with them (known variances).
- :func:`weighted_least_squares`: Gautier's two steps (Gautier, "Numerical calculation of the base
  inertial parameters of robots", 1991; Gautier and Poignet 2001): OLS, then each joint's rows
  weighted by ``1 / sigma_j``, ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals.
- :func:`normal_equations`: ``Phi^T S^-1 Phi``, ``Phi^T S^-1 tau`` (float64, on the host) for the
  physically consistent estimate and its posterior, which work on the factor of
  :func:`factor_normal_equations` (``P`` residuals instead of ``M``).
  :func:`dynid.regressor_normal_equations` builds the same :class:`NormalEquations` for the
  robot's own regressor straight from the states, without stacking it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "NormalEquations",
    "normal_equations",
    "factor_normal_equations",
    "LeastSquares",
    "least_squares",
    "WeightedLeastSquares",
    "weighted_least_squares",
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
    ``joint_weights[j]`` (``1 / sigma_j``; none: unscaled), in float64 numpy arrays."""
    T, n = np.shape(tau)
    w = np.ones(n) if joint_weights is None else joint_weights
    A = np.asarray((Phi * w[None, :, None]).reshape(T * n, -1), dtype=np.float64)
    y = np.asarray((tau * w[None, :]).reshape(-1), dtype=np.float64)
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


class LeastSquares(NamedTuple):
    """``beta``, its covariance, per-joint residual std and the residuals ``(T, n)``."""

    beta: Array
    covariance: Array
    residual_std: Array
    residuals: Array


def least_squares(
    Phi: Float[Array, "T n P"], tau: Float[Array, "T n"], weights: Float[Array, " n"] | None = None
) -> LeastSquares:
    """(Weighted) least squares of ``tau = Phi beta`` by QR; pure JAX, vmappable over ``tau``.

    ``weights`` (``1 / sigma_j`` per joint) given: rows of joint ``j`` are scaled by it and the
    covariance is ``(Phi^T S^-1 Phi)^-1`` (known variances, Gautier's WLS); otherwise
    ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (T n - P)``. ``residual_std[j]`` is
    ``sqrt(|r_j|^2 / (T - P / n))`` (unweighted residuals).
    """
    T, n, P = Phi.shape
    w = jnp.ones(n, Phi.dtype) if weights is None else weights
    A = (Phi * w[None, :, None]).reshape(T * n, P)
    y = (tau * w[None, :]).reshape(T * n)
    Q, R = jnp.linalg.qr(A)
    beta = jax.scipy.linalg.solve_triangular(R, Q.T @ y, lower=False)
    Rinv = jax.scipy.linalg.solve_triangular(R, jnp.eye(P, dtype=R.dtype), lower=False)
    unscaled = Rinv @ Rinv.T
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
    residuals and the weighted fit ``wls`` (its ``beta`` and ``covariance`` are the estimate)."""

    ols: LeastSquares
    weights: Array
    wls: LeastSquares


def weighted_least_squares(
    Phi: Float[Array, "T n P"], tau: Float[Array, "T n"], ols: LeastSquares | None = None
) -> WeightedLeastSquares:
    """Gautier's two-step weighted least squares of ``tau = Phi beta`` (module docstring).

    ``ols``: the first step when already computed (``least_squares(Phi, tau)``). Pure JAX,
    vmappable over ``tau``.
    """
    if ols is None:
        ols = least_squares(Phi, tau)
    w = 1.0 / jnp.maximum(ols.residual_std, jnp.finfo(Phi.dtype).tiny)
    return WeightedLeastSquares(ols, w, least_squares(Phi, tau, weights=w))
