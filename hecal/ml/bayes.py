"""Posterior of the hand-eye transforms by affine-invariant ensemble MCMC (emcee) on SE(3).

Parametrisation. The sampler runs over the tangent perturbation ``delta`` at an estimate,

    X = X_est @ exp(delta_X),   Z = Z_est @ exp(delta_Z),   delta = (delta_X, delta_Z),

each 6-block in jaxlie order (translation, rotation), the same layout as ``Estimate.covariance``
(6 for ``A_k X = X B_k``, 12 for ``A_k X = Z B_k``, X first). With a flat prior on ``delta`` the
log-posterior is the log-likelihood of the noise model,

    log p(delta | A, B) = -1/2 ||r(delta)||^2 + const,   r = hecal.ml.losses.whitened_residuals.

Optionally (``sample_noise_scale=True``) one common factor ``s`` on every noise standard deviation
is sampled too, as ``eta = log s`` with the scale-invariant (Jeffreys) prior ``p(s) ~ 1/s``:
whitened residuals scale as ``r / s`` and the Gaussian normaliser adds ``-M log s``,

    log p(delta, eta | A, B) = -1/2 ||r(delta)||^2 exp(-2 eta) - M eta + const.

Sampler. emcee's ``EnsembleSampler`` (Goodman & Weare 2010, "Ensemble samplers with affine
invariance"; Foreman-Mackey et al. 2013) with ``vectorize=True``: the log-probability is one
``jax.jit(jax.vmap(...))`` call per (half-)ensemble update, compiled once per problem size and
reused across calls. Walkers start from the Laplace approximation ``N(0, estimate.covariance)``,
so with a well-identified problem the chain starts near stationarity and a short burn-in suffices.
The integrated autocorrelation time comes from ``get_autocorr_time(tol=0)``; when the post-burn
chain is shorter than ``50 tau`` (emcee's own rule of thumb) a ``ChainTooShortWarning`` is issued
and ``Posterior.chain_too_short`` is set.

Reproducibility. ``seed`` feeds a ``numpy.random.Generator`` that draws the initial walkers and
the seed of emcee's internal ``RandomState`` (emcee 3.1 moves use the legacy ``RandomState``
API), so the same seed gives the same chain bit for bit.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from robocal.mcmc import interval_stats, sample_ensemble, summarize_tangent
from robocal.se3 import exp, inverse, log

__all__ = ["Posterior", "posterior"]

# --------------------------------------------------------------------------------------------
# The hand-eye posterior
# --------------------------------------------------------------------------------------------


class Posterior(NamedTuple):
    """Samples and summaries of the hand-eye posterior (numpy arrays).

    * ``X_samples`` ``(S, 4, 4)``: ``X_est @ exp(delta_X)``; ``Z_samples`` likewise or ``None``.
    * ``tangent`` ``(S, d)``: the samples of ``delta`` (``d`` = 6 or 12, X first, jaxlie order).
    * ``noise_scale`` ``(S,)`` or ``None``: the sampled common factor on the noise stds.
    * ``mean`` ``(d,)``, ``covariance`` ``(d, d)``: sample moments of ``delta``, same layout and
      units (m, rad) as ``Estimate.covariance``.
    * ``summary``: :func:`summarize_tangent` of ``tangent`` (mm, degrees), plus ``position_mm``:
      the same statistics of the translation of each sampled transform (its absolute position).
    * ``autocorr_time`` ``(d or d+1,)`` steps, ``acceptance_fraction`` (mean over walkers),
      ``chain_too_short`` (see module docstring), ``n_walkers``, ``n_steps``, ``burn``.
    * ``X``, ``Z``: the transforms the tangent is taken at (the estimate).
    """

    X_samples: np.ndarray
    Z_samples: np.ndarray | None
    tangent: np.ndarray
    noise_scale: np.ndarray | None
    mean: np.ndarray
    covariance: np.ndarray
    summary: dict
    autocorr_time: np.ndarray
    acceptance_fraction: float
    chain_too_short: bool
    n_walkers: int
    n_steps: int
    burn: int
    X: np.ndarray
    Z: np.ndarray | None

    def tangent_of(self, X_true, Z_true=None) -> np.ndarray:
        """``delta`` of given transforms at the estimate: ``log(X_est^-1 X_true)`` (and Z)."""
        d = [np.asarray(log(inverse(jnp.asarray(self.X)) @ jnp.asarray(X_true)))]
        if self.Z is not None:
            if Z_true is None:
                raise ValueError("this posterior is over (X, Z): pass Z_true as well.")
            d.append(np.asarray(log(inverse(jnp.asarray(self.Z)) @ jnp.asarray(Z_true))))
        return np.concatenate(d)

    def contains(self, X_true, Z_true=None, level: float = 0.95) -> bool:
        """Whether given transforms lie in the ``level`` posterior region.

        The region is ``{delta : (delta - m)^T P (delta - m) <= q}``, built from the samples
        alone, by sample splitting: the centre ``m`` and metric ``P`` (inverse covariance) come
        from the first half of the chain, the quantile ``q`` of the distances from the second
        half. With the same samples for both, the samples' own distances are biased low against
        an independent point (by about ``d (d + 3) / (2 n_eff)`` in the mean, a few % of
        coverage for short chains in 12 dimensions); with the split the truth and the second-half
        samples are scored alike, so the region keeps its level for any chain length.
        """
        dt = self.tangent_of(X_true, Z_true)
        half = self.tangent.shape[0] // 2
        first, second = self.tangent[:half], self.tangent[half:]
        m = first.mean(axis=0)
        P = np.linalg.inv(np.cov(first, rowvar=False))

        def m2(v):
            c = v - m
            return np.einsum("...i,ij,...j->...", c, P, c)

        return bool(m2(dt) <= np.quantile(m2(second), level))


def _subset_noise(noise, keep: np.ndarray):
    """The noise model of the kept measurements (per-measurement fields indexed, others kept)."""
    from hecal.ml.noise import NoiseModel

    def sub(v, per_ndim):
        if v is None:
            return None
        v = np.asarray(v)
        return v[keep] if v.ndim == per_ndim else v

    return NoiseModel(
        rot_A=sub(noise.rot_A, 1),
        trans_A=sub(noise.trans_A, 1),
        rot_B=sub(noise.rot_B, 1),
        trans_B=sub(noise.trans_B, 1),
        cov_A=sub(noise.cov_A, 3),
        cov_B=sub(noise.cov_B, 3),
    )


def _residuals_fn():
    # imported when first needed: hecal.ml.losses owns the likelihood
    from hecal.ml.losses import whitened_residuals

    return whitened_residuals


def _log_prob_single(theta, X, Z, A, B, noise, ndelta: int, scale: bool):
    r = _residuals_fn()(theta[:ndelta], X, Z, A, B, noise)
    sq = jnp.sum(r**2)
    if scale:
        eta = theta[ndelta]
        lp = -0.5 * sq * jnp.exp(-2.0 * eta) - r.shape[0] * eta
    else:
        lp = -0.5 * sq
    return jnp.where(jnp.isfinite(lp), lp, -jnp.inf)


@jax.jit
def _sq_residual(delta, X, Z, A, B, noise):
    r = _residuals_fn()(delta, X, Z, A, B, noise)
    return jnp.sum(r**2), r.shape[0]


# Module-level jit: compiled once per (problem size, dtype, options), reused across calls.
@functools.partial(jax.jit, static_argnums=(6, 7))
def _log_prob_batch(thetas, X, Z, A, B, noise, ndelta: int, scale: bool):
    return jax.vmap(lambda th: _log_prob_single(th, X, Z, A, B, noise, ndelta, scale))(thetas)


def posterior(
    estimate,
    A,
    B: Float[Array, "N 4 4"] | None = None,
    noise=None,
    n_samples: int = 100_000,
    seed: int | np.random.Generator | None = 0,
    n_walkers: int | None = None,
    sample_noise_scale: bool = False,
    burn: int = 300,
    progress: bool = False,
    moves: Any = None,
) -> Posterior:
    """Sample the posterior of X (and Z) around ``estimate`` (the output of ``hecal.calibrate``).

    ``posterior(estimate, A, B, noise)`` with the arrays (without ``estimate.Z`` the model is
    ``A_k X = X B_k`` on motion pairs, with it ``A_k X = Z B_k`` on absolute poses);
    ``hecal.posterior(estimate, problem)`` takes the ``hecal.Problem`` it was calibrated on
    (:mod:`hecal.uncertainty`). See the module docstring for the model, the prior and the
    sampler.
    """
    from robocal.lie import check_pose_pairs

    A, B = check_pose_pairs(A, B, min_count=2)
    if A.ndim != 3:
        raise ValueError(
            f"posterior samples one problem at a time: A and B must be (N, 4, 4), got {A.shape}."
        )
    if noise is None:
        noise = getattr(estimate, "noise", None)
    if noise is None:
        raise ValueError("pass the noise model the estimate was refined with (noise=NoiseModel).")
    if hasattr(noise, "check"):
        noise = noise.check(A.shape[0])
    inliers = getattr(estimate, "inliers", None)
    if inliers is not None and np.shape(inliers) == (A.shape[0],) and not np.all(inliers):
        # A robust estimate: the likelihood is that of the measurements it kept.
        keep = np.asarray(inliers, dtype=bool)
        A, B, noise = A[keep], B[keep], _subset_noise(noise, keep)
    if bool(getattr(noise, "is_unspecified", False)):
        raise ValueError(
            "the noise model is all zero (unknown noise): the likelihood then weighs 1 rad like "
            "1 m, so its posterior means nothing. Pass the sensor noise, "
            "hecal.NoiseModel(rot_A=..., trans_A=..., rot_B=..., trans_B=...) in rad and m "
            "(with sample_noise_scale=True only their ratios need to be right)."
        )
    X = np.asarray(estimate.X)
    Z = None if getattr(estimate, "Z", None) is None else np.asarray(estimate.Z)
    cov = getattr(estimate, "covariance", None)
    ndelta = 6 if Z is None else 12
    if cov is None or np.shape(cov) != (ndelta, ndelta):
        raise ValueError(
            f"estimate.covariance must be the {ndelta}x{ndelta} Laplace covariance "
            f"(got {None if cov is None else np.shape(cov)}); refine the estimate first."
        )
    cov = np.asarray(cov, dtype=np.float64)
    if not getattr(estimate, "converged", True):
        warnings.warn(
            "estimate.converged is False: the posterior is centred at a point that is not the "
            "optimum; the walkers will drift and burn-in may be too short.",
            RuntimeWarning,
            stacklevel=2,
        )

    dtype = X.dtype
    Xj, Aj, Bj = jnp.asarray(X), jnp.asarray(A, dtype=dtype), jnp.asarray(B, dtype=dtype)
    Zj = None if Z is None else jnp.asarray(Z, dtype=dtype)

    init_mean = np.zeros(ndelta)
    init_cov = cov
    if sample_noise_scale:
        sq, m = _sq_residual(jnp.zeros(ndelta, dtype=dtype), Xj, Zj, Aj, Bj, noise)
        m = int(m)
        # Start eta at its maximum-likelihood value with the posterior's asymptotic spread.
        s2 = float(sq) / m
        eta0 = 0.5 * math.log(max(s2, 1e-300))
        init_mean = np.concatenate([init_mean, [eta0]])
        init_cov = np.zeros((ndelta + 1, ndelta + 1))
        init_cov[:ndelta, :ndelta] = cov * s2
        init_cov[ndelta, ndelta] = 1.0 / (2.0 * m)

    def lp(p):
        return _log_prob_batch(
            jnp.asarray(p, dtype=dtype), Xj, Zj, Aj, Bj, noise, ndelta, sample_noise_scale
        )

    run = sample_ensemble(
        lp,
        init_mean,
        init_cov,
        n_samples=n_samples,
        n_walkers=n_walkers,
        burn=burn,
        seed=seed,
        progress=progress,
        moves=moves,
    )
    tangent = run.samples[:, :ndelta]
    Xs = np.asarray(Xj @ exp(jnp.asarray(tangent[:, :6], dtype=dtype)))
    Zs = None if Zj is None else np.asarray(Zj @ exp(jnp.asarray(tangent[:, 6:], dtype=dtype)))
    names = ("X",) if Z is None else ("X", "Z")
    summary = summarize_tangent(tangent, names)
    summary["X"]["position_mm"] = interval_stats(1e3 * Xs[:, :3, 3])
    if Zs is not None:
        summary["Z"]["position_mm"] = interval_stats(1e3 * Zs[:, :3, 3])
    noise_scale = np.exp(run.samples[:, ndelta]) if sample_noise_scale else None
    if noise_scale is not None:
        summary["noise_scale"] = interval_stats(noise_scale)
    return Posterior(
        X_samples=Xs,
        Z_samples=Zs,
        tangent=tangent,
        noise_scale=noise_scale,
        mean=tangent.mean(axis=0),
        covariance=np.cov(tangent, rowvar=False),
        summary=summary,
        autocorr_time=run.autocorr_time,
        acceptance_fraction=float(run.acceptance_fraction.mean()),
        chain_too_short=run.chain_too_short,
        n_walkers=run.chain.shape[1],
        n_steps=run.n_steps,
        burn=run.burn,
        X=X,
        Z=Z,
    )
