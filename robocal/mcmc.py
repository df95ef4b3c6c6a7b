"""Affine-invariant ensemble MCMC (emcee) with a vectorised JAX log-probability.

The generic driver under every posterior of the library (``hecal.posterior`` on the tangent space
of SE(3), ``dynid.identification.posterior`` on base parameters): emcee's ``EnsembleSampler``
(Goodman & Weare 2010, "Ensemble samplers with affine invariance"; Foreman-Mackey et al. 2013) with
``vectorize=True``, walkers started from a Gaussian (the Laplace approximation of the caller), the
integrated autocorrelation time from ``get_autocorr_time(tol=0)``, and a
:class:`ChainTooShortWarning` when the kept chain is shorter than ``50 tau`` (emcee's rule of
thumb).

Reproducibility. ``seed`` feeds a ``numpy.random.Generator`` that draws the initial walkers and
the seed of emcee's internal ``RandomState`` (emcee 3.1 moves use the legacy ``RandomState``
API), so the same seed gives the same chain bit for bit, whatever else used numpy's global
generator before.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from jaxtyping import Float

__all__ = [
    "TAU_FACTOR",
    "ChainTooShortWarning",
    "EnsembleRun",
    "default_moves",
    "sample_ensemble",
    "interval_stats",
    "summarize_tangent",
]

#: emcee's rule of thumb: trust tau (and the samples) once the chain is this many tau long.
TAU_FACTOR = 50.0


class ChainTooShortWarning(UserWarning):
    """The chain is shorter than ``50`` integrated autocorrelation times."""


class EnsembleRun(NamedTuple):
    """Raw output of :func:`sample_ensemble` (numpy arrays, float64).

    ``chain`` ``(n_steps, n_walkers, ndim)`` after burn-in; ``samples`` the same flattened to
    ``(n_steps * n_walkers, ndim)`` (steps major); ``log_prob`` ``(n_steps, n_walkers)``;
    ``autocorr_time`` ``(ndim,)`` in steps; ``acceptance_fraction`` ``(n_walkers,)``.
    """

    chain: np.ndarray
    samples: np.ndarray
    log_prob: np.ndarray
    autocorr_time: np.ndarray
    acceptance_fraction: np.ndarray
    n_steps: int
    burn: int
    chain_too_short: bool


def _default_walkers(ndim: int) -> int:
    # More walkers cost almost nothing with a vectorised log-prob and cut the variance of the
    # ensemble estimates; emcee needs at least 2 * ndim.
    n = max(32, 4 * ndim)
    return n + (n % 2)


def default_moves():
    """Differential-evolution moves (80 %) mixed with emcee's stretch move (20 %).

    Both are affine invariant; on the 12-dimensional Gaussians of AX = ZB differential evolution
    mixes about twice as fast (integrated autocorrelation time about 35 steps against about 65
    for the stretch move alone, 48 to 128 walkers). emcee's ``DESnookerMove`` (3.1.6) is *not*
    used: it scales its step by ``delta / sqrt(|delta|)`` instead of the unit vector, so it is
    not scale invariant, and on the tangent-space posterior with a noise scale (a funnel in
    ``(delta, eta)``) it returned variances 2x too small where DE and stretch agree.
    """
    import emcee  # half a second to import: only when sampling

    return [(emcee.moves.DEMove(), 0.8), (emcee.moves.StretchMove(), 0.2)]


def sample_ensemble(
    log_prob_batch: Callable[[np.ndarray], np.ndarray],
    init_mean: Float[np.ndarray, " ndim"],
    init_cov: Float[np.ndarray, "ndim ndim"],
    n_samples: int = 100_000,
    n_walkers: int | None = None,
    burn: int = 300,
    seed: int | np.random.Generator | None = 0,
    progress: bool = False,
    moves: Any = None,
) -> EnsembleRun:
    """Run emcee with a vectorised log-probability, walkers started from ``N(mean, cov)``.

    ``log_prob_batch`` maps ``(n_walkers, ndim)`` to ``(n_walkers,)`` (``-inf`` allowed, NaN not).
    ``n_samples`` is the number of samples kept after ``burn`` steps per walker (rounded up to a
    whole number of steps). ``moves`` defaults to :func:`default_moves`.
    Issues :class:`ChainTooShortWarning` when the kept chain is shorter
    than ``50`` times the largest integrated autocorrelation time.
    """
    init_mean = np.asarray(init_mean, dtype=np.float64)
    init_cov = np.asarray(init_cov, dtype=np.float64)
    ndim = init_mean.shape[0]
    if init_cov.shape != (ndim, ndim):
        raise ValueError(f"init_cov must have shape ({ndim}, {ndim}), got {init_cov.shape}.")
    if n_walkers is None:
        n_walkers = _default_walkers(ndim)
    if n_walkers < 2 * ndim or n_walkers % 2:
        raise ValueError(
            f"n_walkers={n_walkers}: emcee needs an even number of walkers >= 2 * ndim = "
            f"{2 * ndim}. Pass n_walkers=None for the default ({_default_walkers(ndim)})."
        )
    if n_samples < 1 or burn < 0:
        raise ValueError(f"need n_samples >= 1 and burn >= 0, got {n_samples} and {burn}.")
    if not np.isfinite(init_cov).all():
        raise ValueError(
            "the initial covariance has infinite or NaN entries: some direction is not "
            "identified by the data, and a flat-prior posterior along it is improper. Add "
            "motions about other axes (see hecal diagnostics) before sampling."
        )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    # Symmetrise and take a factor that tolerates a merely semi-definite covariance.
    cov = 0.5 * (init_cov + init_cov.T)
    w, V = np.linalg.eigh(cov)
    if w.min() < -1e-10 * max(w.max(), 1e-300):
        raise ValueError(
            f"the initial covariance is not positive semi-definite (smallest eigenvalue "
            f"{w.min():.3e}); pass the Laplace covariance of a converged estimate."
        )
    L = V * np.sqrt(np.clip(w, 0.0, None))
    p0 = init_mean + rng.standard_normal((n_walkers, ndim)) @ L.T

    # emcee calls the vectorised function on the whole ensemble once, then on halves: pad to a
    # fixed batch so that a jitted log-prob compiles for one shape only.
    def padded(p):
        k = p.shape[0]
        if k < n_walkers:
            p = np.concatenate([p, np.broadcast_to(p[:1], (n_walkers - k, ndim))], axis=0)
        # Wait with the GIL released before converting (np.asarray on a pending jax array
        # holds it, which can deadlock a computation that calls back into Python).
        lp = np.asarray(jax.block_until_ready(log_prob_batch(p)), dtype=np.float64)[:k]
        # NaN is the signature of a numerical failure; emcee refuses it, a zero-probability
        # point is the honest reading (the walker will not move there).
        return np.where(np.isnan(lp), -np.inf, lp)

    import emcee

    n_steps = int(math.ceil(n_samples / n_walkers))
    if moves is None:
        moves = default_moves()
    sampler = emcee.EnsembleSampler(n_walkers, ndim, padded, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**32))).get_state()
    lp0 = padded(p0)
    if not np.isfinite(lp0).any():
        raise ValueError(
            "the log-probability is -inf or NaN at every initial walker: the estimate is not a "
            "valid starting point (check the noise model and that the estimate converged)."
        )
    state = emcee.State(p0, log_prob=lp0)
    sampler.run_mcmc(
        state,
        burn + n_steps,
        progress=progress,
        progress_kwargs={"desc": "emcee", "unit": "step"},
        # Walkers from a degenerate init would fail emcee's linear-independence check.
        skip_initial_state_check=True,
    )
    chain = sampler.get_chain(discard=burn)
    log_prob = sampler.get_log_prob(discard=burn)
    with np.errstate(invalid="ignore", divide="ignore"):
        # A walker that never moved has a zero autocovariance: tau is NaN, flagged below.
        tau = np.asarray(sampler.get_autocorr_time(discard=burn, tol=0), dtype=np.float64)
    too_short = bool(not np.all(np.isfinite(tau)) or n_steps < TAU_FACTOR * np.max(tau))
    if too_short:
        if np.any(np.isfinite(tau)):
            t_max = float(np.nanmax(tau))
            why = (
                f"the integrated autocorrelation time is up to {t_max:.1f} steps; at least "
                f"{TAU_FACTOR:.0f} tau = {TAU_FACTOR * t_max:.0f} steps are needed before the "
                "intervals can be trusted"
            )
        else:
            why = (
                "no walker moved in any parameter over them (the autocorrelation time is "
                "undefined): the chain is far too short, the start degenerate or every proposal "
                "rejected"
            )
        warnings.warn(
            f"emcee chain too short: {n_steps} steps kept after burn-in, but {why}. Increase "
            "n_samples (or n_walkers).",
            ChainTooShortWarning,
            stacklevel=3,
        )
    return EnsembleRun(
        chain=chain,
        samples=chain.reshape(-1, ndim),
        log_prob=log_prob,
        autocorr_time=tau,
        acceptance_fraction=np.asarray(sampler.acceptance_fraction, dtype=np.float64),
        n_steps=n_steps,
        burn=burn,
        chain_too_short=too_short,
    )


# --------------------------------------------------------------------------------------------
# Summaries in mm and degrees
# --------------------------------------------------------------------------------------------


def interval_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "mean": x.mean(axis=0),
        "std": x.std(axis=0, ddof=1),
        "ci95_low": np.quantile(x, 0.025, axis=0),
        "ci95_high": np.quantile(x, 0.975, axis=0),
    }


def summarize_tangent(samples: np.ndarray, names: tuple[str, ...] = ("X",)) -> dict[str, dict]:
    """Per-transform summaries of tangent samples ``(S, 6 * len(names))``, in mm and degrees.

    For each name: ``translation_mm`` and ``rotation_deg``, each a dict of ``mean``, ``std``,
    ``ci95_low``, ``ci95_high`` (3-vectors, the 2.5 % and 97.5 % quantiles), for the components
    of ``delta`` (jaxlie order: translation ``rho`` in m -> mm, rotation ``omega`` in rad -> deg).
    """
    out = {}
    for i, name in enumerate(names):
        blk = samples[:, 6 * i : 6 * i + 6]
        out[name] = {
            "translation_mm": interval_stats(1e3 * blk[:, :3]),
            "rotation_deg": interval_stats(np.rad2deg(blk[:, 3:])),
        }
    return out
