"""Covariance of a least-squares estimate whose residuals are correlated in time: the kernel
(HAC) estimate of the residuals' long-run covariance, corrected for what the fit removed.

Why. :func:`dynid.preprocess` resamples an asynchronous log by cubic splines, low-passes
positions and torques with a zero-phase Butterworth filter and decimates to about ten samples
per period of the cutoff: the torque errors of neighbouring samples are then strongly
correlated (for white errors before the filter, the autocorrelation of the samples is the
inverse transform of ``|H(f)|^4``, about seven samples wide at the defaults). The white-noise
covariance ``(A^T A)^-1`` of :mod:`robocal.lsq` counts each sample as independent and is optimistic
by the ratio of the long-run to the one-sample variance (about 7 on the default TX90 sweep).

The estimate. ``A (T, n, P)`` the (weighted) regressor, ``beta_hat = B^-1 A^T y`` with
``B = sum_t A_t^T A_t``, errors ``e_t (n,)`` stationary with autocovariance
``gamma(l) = E[e_{t+l} e_t^T]``. Then (Grenander 1954) ``cov beta_hat = B^-1 M B^-1`` with
``M = sum_{t,s} A_t^T gamma(t - s) A_s``. Where the regressor varies slowly over the errors'
correlation time, ``A_s ~ A_t`` for ``|t - s|`` inside it, and
``M = sum_{k,l} Omega_kl N_kl`` with ``N_kl = sum_t a_tk a_tl^T`` (``a_tk``: row ``k`` of
``A_t``) and ``Omega = sum_l gamma(l)`` the long-run covariance of the errors (``(n, n)``,
cross-joint correlation kept): the white formula with each sample's covariance replaced by the
long-run one, i.e. an effective sample count per joint pair. That holds here by design: the
excitation's harmonics lie far below the low-pass cutoff, where ``|H|^4`` of a Butterworth filter
is maximally flat (the error spectrum is flat over the regressor's band).

``Omega`` is the kernel estimate of Newey and West (1987) and Andrews (1991) from the residuals
``r``: ``Omega_hat = sum_l k(l / b) gamma_hat(l)``, ``gamma_hat(l) = (1/T) sum_u r_{u+l} r_u^T``,
Parzen kernel ``k`` (positive semi-definite estimates; Andrews 1991, Table I). Residuals are not
errors: the fit removes ``P`` dimensions of the error, all inside the band the kernel averages,
so ``Omega_hat`` is biased low by about ``(b int k) P / (n T)`` (the downward bias of HAC
estimates from fitted residuals, Kiefer and Vogelsang 2005; 5-20 % on the default sweep). With
``r = e - A d``, ``d = B^-1 A^T e``, and the regressor constant over the errors' correlation
time, ``E[Omega_hat] = Omega - kappa (G Omega + Omega G - D(Omega))`` with
``G_ij = tr(B^-1 N_ji)``, ``D(Omega)_ij = sum_kl tr(B^-1 N_kl B^-1 N_ji) Omega_kl`` and
``kappa = sum_l k(l/b) c(l) / (T c(0))``, ``c(l) = sum_u tr(A_{u+l} B^-1 A_u^T)`` the fit's
leverage still correlated at lag ``l`` (``sum_l k(l/b) / T`` for a regressor constant over the
kernel's width, ``1 / T`` for one that changes from sample to sample; the lag structure of the
``D`` term is taken to be that of ``G``). :func:`hac_covariance` solves this linear system
(``n^2`` unknowns) for ``Omega``. For white errors and a one-lag kernel it is exact: the
classical ``|r|^2 / (M - P)`` correction for one joint.

Why not the others. The heteroscedasticity-robust sandwich over time samples
(``M = sum_{t,s} k((t-s)/b) A_t^T r_t r_s^T A_s``, Newey-West on the scores) estimates a
``P x P`` matrix from about ``T / b`` independent blocks: with ``P = 58`` base parameters and
``T / b ~ 100`` on the TX90 its chi-square statistic is far from ``chi2(P)`` (the 95 % region
covered the truth in 2-20 % of the default sweep's trials, while each marginal variance was
right to 20 %); a block bootstrap has the same effective count of blocks. Estimating the
``n x n`` long-run covariance instead uses every sample for each entry, and its chi-square
coverage is close to nominal (``validation/dynid_covariance_evidence.py``). The price: the
errors are taken as stationary up to one heteroscedastic term (below) and the regressor as
slowly varying.

Bandwidth. For a zero-phase Butterworth filter of order ``>= 2``, ``b = 6 rho`` with
``rho = tr Omega / tr gamma(0)`` the long-run variance ratio (about ``3 rate / cutoff``) leaves a
truncation bias below 0.7 % (the spectrum is maximally flat at 0, so the Parzen kernel's
``O(S''(0) / b^2)`` bias vanishes); :func:`hac_bandwidth` finds ``rho`` from the residuals by a
three-step fixed point from ``b = T^(1/3)``. Errors with an exponential autocorrelation tail
(an AR(1)) have ``S''(0) != 0``: there pass a wider ``bandwidth``.

Errors that grow with the torque's rate. A torque read at an instant jittered by ``delta_t``
(the second query of :mod:`dynid.data.log`, one offset per row, shared by the joints) has the error
``tau_dot_t delta_t``: heteroscedastic, and correlated between joints with the sign of
``tau_dot_i tau_dot_j``. After the (linear) resampling and low-pass it is ``tau_dot_t`` times a
filtered white series, with the same autocorrelation shape as the filtered noise, since the
torque's rate varies slowly against the filter. So the local long-run covariance is
``L_t = Omega_0 + omega f_t f_t^T``, ``f_t`` the modelled torque's change per sample (weighted
as the rows), and ``M = sum_t A_t^T L_t A_t = sum_kl Omega_0,kl N_kl + omega sum_t z_t z_t^T``,
``z_t = A_t^T f_t``. Given the estimate ``beta``, :func:`hac_covariance` fits the lag-0
products, ``E[r_t r_t^T] = G_0 + s F_t`` with ``F_t = f_t f_t^T``, by weighted least squares over
time (an intercept per entry, one slope; weights ``1 / tr(G_0 + s F_t)^2``, since a product's
variance grows as the square of its local covariance, refined three times) and takes
``Omega_0 = rho G_0``, ``omega = rho s`` with the long-run ratio ``rho = tr Omega / tr gamma(0)``:
both parts are white before the same filter, so they share its autocorrelation shape. (The
difference ``Omega - omega mean_t F_t`` would be the obvious ``Omega_0``; where the rate term
dominates it is a small difference of large, noisy numbers and its clipping to positive
semi-definite overstated the covariance by 5-15 %.) Without such errors ``s ~ 0`` gives the
stationary estimate back. On the default TX90 sweep with 0.1 N m of torque noise and 1 ms of
read jitter, where this term dominates, the stationary estimate covered the truth in 77 % of
100 trials and this one in 91 % (``validation/dynid_covariance_evidence.py --trials 100``).
Logs of different sample rates share one ``omega`` per sample^2 (an approximation: pass logs of
one rate).

References: U. Grenander, "On the estimation of regression coefficients in the case of an
autocorrelated disturbance", Ann. Math. Statist. 25 (1954) 252-272; W. K. Newey and K. D. West,
"A simple, positive semi-definite, heteroskedasticity and autocorrelation consistent covariance
matrix", Econometrica 55 (1987) 703-708; D. W. K. Andrews, "Heteroskedasticity and
autocorrelation consistent covariance matrix estimation", Econometrica 59 (1991) 817-858;
N. M. Kiefer and T. J. Vogelsang, "A new asymptotic theory for heteroskedasticity-
autocorrelation robust tests", Econometric Theory 21 (2005) 1130-1164.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "COVARIANCES",
    "HacCovariance",
    "parzen",
    "autocovariance",
    "long_run_covariance",
    "hac_bandwidth",
    "hac_covariance",
    "sample_differences",
]

COVARIANCES = ("hac", "white")
"""Covariances of a least-squares estimate: ``"hac"`` (:func:`hac_covariance`, correlated
residuals) and ``"white"`` (independent residuals, :func:`robocal.lsq.least_squares`)."""

_BANDWIDTH_PER_RATIO = 6.0  # b = 6 rho (module docstring)


class HacCovariance(NamedTuple):
    """:func:`hac_covariance`'s result: ``covariance (P, P)`` of the estimate, ``long_run
    (n, n)`` the fit-corrected long-run covariance ``Omega`` of the (weighted) residuals,
    ``bandwidth`` the Parzen kernel's ``b`` (samples) and ``ratio = tr Omega / tr gamma(0)``, the
    factor by which correlation inflates the white-noise variance (an effective sample count
    ``T / ratio``); ``rate_variance`` the ``omega`` of errors that grow with the torque's rate
    (module docstring; samples^2, 0 when not estimated). ``long_run`` is always the stationary
    estimate; with the rate term the covariance uses ``L_t`` instead."""

    covariance: Float[Array, "P P"]
    long_run: Float[Array, "n n"]
    bandwidth: Float[Array, ""]
    ratio: Float[Array, ""]
    rate_variance: Float[Array, ""] | float = 0.0


def parzen(x: Array) -> Array:
    """The Parzen kernel: ``1 - 6x^2 + 6|x|^3`` for ``|x| <= 1/2``, ``2 (1 - |x|)^3`` to 1, 0
    beyond (its Fourier transform is non-negative: PSD long-run estimates)."""
    x = jnp.abs(x)
    return jnp.where(
        x <= 0.5, 1.0 - 6.0 * x * x + 6.0 * x**3, jnp.where(x <= 1.0, 2.0 * (1.0 - x) ** 3, 0.0)
    )


def autocovariance(r: Float[Array, "T n"], n_samples=None, groups=None, n_groups: int = 1):
    """``gamma_hat(l) = (1/T) sum_u r_{u+l} r_u^T`` for lags ``l = 0 .. T-1``, ``(T, n, n)``
    (``gamma_hat(-l) = gamma_hat(l)^T``), by FFT of the zero-padded series. ``n_samples``: the
    real ``T`` when ``r`` is padded with zero rows (default ``r.shape[0]``; may be traced).
    ``groups (T,)`` (``0 .. n_groups - 1``, each a contiguous log): products across logs left
    out."""
    T_pad = r.shape[0]
    T = T_pad if n_samples is None else n_samples
    L = 2 * T_pad
    series = (
        [r]
        if groups is None
        else [r * (jnp.asarray(groups) == g)[:, None] for g in range(n_groups)]
    )
    gam = 0.0
    for x in series:
        f = jnp.fft.rfft(x, n=L, axis=0)
        gam = gam + jnp.fft.irfft(f[:, :, None] * jnp.conj(f[:, None, :]), n=L, axis=0)
    return gam[:T_pad] / T


def long_run_covariance(gamma: Float[Array, "T n n"], bandwidth) -> Float[Array, "n n"]:
    """``sum_{|l| < T} k(l / b) gamma(l)`` (Parzen ``k``) from :func:`autocovariance`."""
    lags = jnp.arange(gamma.shape[0], dtype=gamma.dtype)
    k = parzen(lags / bandwidth).at[0].set(0.0)
    one_side = jnp.einsum("l,lij->ij", k, gamma)
    return gamma[0] + one_side + one_side.T


def hac_bandwidth(gamma: Float[Array, "T n n"], n_samples=None, steps: int = 3) -> Float[Array, ""]:
    """The Parzen bandwidth ``b = 6 rho`` (samples; module docstring) from the residuals'
    :func:`autocovariance`: ``rho = tr Omega_b / tr gamma(0)`` by ``steps`` fixed-point steps
    from ``b = T^(1/3)``; at least 1, at most ``T / 4``. ``n_samples``: the real ``T`` of
    padded residuals (default ``gamma.shape[0]``; may be traced)."""
    T = jnp.asarray(gamma.shape[0] if n_samples is None else n_samples, gamma.dtype)
    b = T ** (1.0 / 3.0)
    g0 = jnp.trace(gamma[0])
    tiny = jnp.finfo(gamma.dtype).tiny
    for _ in range(steps):
        rho = jnp.trace(long_run_covariance(gamma, b)) / jnp.maximum(g0, tiny)
        b = jnp.clip(_BANDWIDTH_PER_RATIO * rho, 1.0, T / 4)
    return b


def sample_differences(x: Float[Array, "T n"], n_samples=None, groups=None) -> Float[Array, "T n"]:
    """The change of ``x`` per sample: central differences ``(x_{t+1} - x_{t-1}) / 2``,
    one-sided at the ends of each contiguous log (``groups (T,)``) and of the real samples
    (``n_samples``, may be traced); 0 on padded rows."""
    T_pad = x.shape[0]
    T = T_pad if n_samples is None else n_samples
    idx = jnp.arange(T_pad)
    g = jnp.zeros(T_pad, jnp.int32) if groups is None else jnp.asarray(groups)
    nxt = ((idx + 1 < T) & (jnp.roll(g, -1) == g))[:, None]
    prv = ((idx >= 1) & (idx < T) & (jnp.roll(g, 1) == g))[:, None]
    fwd = jnp.roll(x, -1, axis=0) - x
    bwd = x - jnp.roll(x, 1, axis=0)
    one_sided = jnp.where(nxt, fwd, jnp.where(prv, bwd, 0.0))
    return jnp.where(nxt & prv, 0.5 * (fwd + bwd), one_sided)


def _rate_variance(r, f, ratio, T, steps: int = 3):
    """``(omega, Omega_0)`` of ``L_t = Omega_0 + omega f_t f_t^T`` (module docstring).

    The lag-0 products have ``E[r_t r_t^T] = G_0 + s F_t``, ``F_t = f_t f_t^T``: ``G_0`` and ``s``
    by weighted least squares over the real samples (an intercept per entry, one slope), the
    weights ``1 / tr(G_0 + s F_t)^2`` (a product's variance grows as the square of its local
    covariance) refined ``steps`` times from equal ones. Both parts share the filter's
    autocorrelation shape, so their long-run values are ``ratio`` times the lag-0 ones;
    ``s >= 0`` and ``G_0`` its positive semi-definite part."""
    real = (jnp.arange(f.shape[0]) < T).astype(f.dtype)
    F = f[:, :, None] * f[:, None, :]
    ell = r[:, :, None] * r[:, None, :]
    tiny = jnp.finfo(f.dtype).tiny
    v = real
    for _ in range(steps + 1):
        sv = jnp.sum(v)
        F_mean = jnp.einsum("t,tij->ij", v, F) / sv
        ell_mean = jnp.einsum("t,tij->ij", v, ell) / sv
        dF = F - F_mean
        den = jnp.maximum(jnp.einsum("t,tij,tij->", v, dF, dF), tiny)
        slope = jnp.maximum(jnp.einsum("t,tij,tij->", v, ell, dF) / den, 0.0)
        lam, U = jnp.linalg.eigh(ell_mean - slope * F_mean)
        G0 = (U * jnp.maximum(lam, 0.0)) @ U.T
        local = jnp.trace(G0) + slope * jnp.einsum("tii->t", F)
        v = real / jnp.maximum(local, tiny * jnp.trace(ell_mean) + tiny) ** 2
    return ratio * slope, ratio * G0


def hac_covariance(
    Phi: Float[Array, "T n P"],
    residuals: Float[Array, "T n"],
    weights: Float[Array, " n"] | None = None,
    bandwidth=None,
    n_samples=None,
    groups=None,
    n_groups: int = 1,
    beta: Float[Array, " P"] | None = None,
) -> HacCovariance:
    """Covariance of the least-squares estimate of ``tau = Phi beta`` (rows of joint ``j``
    scaled by ``weights[j]``, ``1 / sigma_j``, or ``(T, n)`` per row; none: unscaled) from its
    ``residuals (T, n)`` (unweighted), for errors correlated in time (module docstring):
    ``B^-1 (sum_kl Omega_kl N_kl) B^-1`` with the fit-corrected long-run covariance ``Omega``.

    ``bandwidth`` (samples): the Parzen kernel's ``b``; default :func:`hac_bandwidth` of the
    residuals. ``n_samples``: the real sample count when the arrays are padded with zero
    samples (may be traced). ``groups``/``n_groups``: samples from several contiguous logs
    (no products across them). ``beta``: the estimate; with it, errors whose variance grows with
    the modelled torque's rate (a torque read at jittered instants) are accounted for (module
    docstring; the samples on a uniform time grid, as :func:`dynid.preprocess` leaves them).
    Pure JAX, jittable (the bandwidth may be traced).
    """
    T_pad, n, P = Phi.shape
    T = T_pad if n_samples is None else n_samples
    w = jnp.ones(n, Phi.dtype) if weights is None else jnp.asarray(weights, Phi.dtype)
    w = w[None, :] if w.ndim == 1 else w
    A = Phi * w[..., None]
    r = residuals * w
    A2 = A.reshape(T_pad, n * P)
    N = (A2.T @ A2).reshape(n, P, n, P).transpose(0, 2, 1, 3)  # N[k, l] = sum_t a_tk a_tl^T
    B = jnp.einsum("kkpq->pq", N)
    Bc = jax.scipy.linalg.cho_factor(B)
    V = jax.scipy.linalg.cho_solve(Bc, N.transpose(2, 0, 1, 3).reshape(P, n * n * P))
    V = V.reshape(P, n, n, P).transpose(1, 2, 0, 3)  # V[k, l] = B^-1 N_kl
    G = jnp.einsum("jipp->ij", V)
    D = jnp.einsum("klpq,jiqp->ijkl", V, V).reshape(n * n, n * n)
    gamma = autocovariance(r, n_samples=T, groups=groups, n_groups=n_groups)
    b = hac_bandwidth(gamma, T) if bandwidth is None else jnp.asarray(bandwidth, Phi.dtype)
    omega_r = long_run_covariance(gamma, b)
    # kappa = sum_l k(l/b) c(l) / (T c(0)), c(l) = sum_u tr(A_{u+l} B^-1 A_u^T) (c(0) = P)
    Y = jax.scipy.linalg.solve_triangular(Bc[0], A.reshape(-1, P).T, trans="T", lower=False)
    f = jnp.fft.rfft(Y.T.reshape(T_pad, n * P), n=2 * T_pad, axis=0)
    c = jnp.fft.irfft(jnp.sum(jnp.abs(f) ** 2, axis=1), n=2 * T_pad)[:T_pad]
    k = parzen(jnp.arange(T_pad, dtype=Phi.dtype) / b)
    kappa = (2.0 * jnp.sum(k * c) - c[0]) / (T * c[0])
    eye = jnp.eye(n, dtype=Phi.dtype)
    op = jnp.eye(n * n, dtype=Phi.dtype) - kappa * (jnp.kron(G, eye) + jnp.kron(eye, G.T) - D)
    omega = jnp.linalg.solve(op, omega_r.reshape(-1)).reshape(n, n)
    omega = 0.5 * (omega + omega.T)
    ratio = jnp.trace(omega) / jnp.maximum(jnp.trace(gamma[0]), jnp.finfo(Phi.dtype).tiny)
    M = jnp.einsum("kl,klpq->pq", omega, N)
    rate_var = jnp.zeros((), Phi.dtype)
    if beta is not None:
        f_rate = sample_differences(jnp.einsum("tnp,p->tn", Phi, beta), T, groups) * w
        rate_var, omega_0 = _rate_variance(r, f_rate, ratio, T)
        z = jnp.einsum("tkp,tk->tp", A, f_rate)
        M = jnp.einsum("kl,klpq->pq", omega_0, N) + rate_var * (z.T @ z)
    Binv_M = jax.scipy.linalg.cho_solve(Bc, M)
    cov = jax.scipy.linalg.cho_solve(Bc, Binv_M.T)
    return HacCovariance(0.5 * (cov + cov.T), omega, b, ratio, rate_var)
