"""Posterior of the physically consistent parameters by ensemble MCMC (emcee).

The sampler runs over the log-Cholesky coordinates ``theta`` of
:mod:`dynid.identification.physical_fit` (every
sample is a physically consistent robot: PD pseudo-inertias, positive rotor inertia, viscous and
Coulomb friction). The log-posterior has the ``"physical"`` estimate's data term,

    log p(theta | data) = -1/2 |R p(theta) - z|^2 - 1/2 |theta - theta_0|^2 / s_0^2 + const,

with ``R^T R = Phi^T S^-1 Phi``, ``R^T z = Phi^T S^-1 tau`` the whitened normal equations of
the identification samples (noise standard deviations ``S^1/2`` fixed at the estimate's
per-joint values), which the identification keeps (``Identification.normal_equations``), and a
Gaussian prior in the chart centred at the estimate, ``theta_0 = theta(p_hat)``, of width
``prior_std`` (the chart's coordinates have no boundary to sample against; the estimate's own
prior, :func:`dynid.identification.physical_fit.prior_widths`, is on ``p``). It is one
``jax.jit(jax.vmap(...))`` call per ensemble update. Walkers start from the Laplace approximation at
the estimate. The sampling machinery (padding to a fixed batch, seeding, integrated autocorrelation
time, acceptance, the chain-too-short warning when the kept chain is shorter than 50 autocorrelation
times) is :func:`robocal.mcmc.sample_ensemble`'s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dynid.identification.physical_fit import full_from_theta, theta_from_full
from dynid.identification.result import Identification
from dynid.identification.setup import full_to_base, identification_regressor
from robocal.lsq import factor_normal_equations, normal_equations
from robocal.mcmc import sample_ensemble

__all__ = ["IdentificationPosterior", "identification_posterior"]


class IdentificationPosterior(NamedTuple):
    """Samples (numpy) of the physical parameters and their base combinations.

    ``theta`` ``(S, d)`` log-Cholesky coordinates; ``parameters`` ``(S, d)`` full physical vectors
    (``names``); ``base`` ``(S, b)`` base parameters (``base_names``) with ``base_mean``,
    ``base_std``; ``autocorr_time`` (steps, per coordinate), ``acceptance_fraction`` (mean),
    ``chain_too_short``, ``n_walkers``, ``n_steps``, ``burn``.
    """

    theta: np.ndarray
    parameters: np.ndarray
    names: tuple[str, ...]
    base: np.ndarray
    base_names: tuple[str, ...]
    base_mean: np.ndarray
    base_std: np.ndarray
    autocorr_time: np.ndarray
    acceptance_fraction: float
    chain_too_short: bool
    n_walkers: int
    n_steps: int
    burn: int


def identification_posterior(
    identification: Identification,
    samples=None,
    n_samples: int = 20_000,
    seed: int = 0,
    burn: int = 300,
    n_walkers: int | None = None,
    prior_std: float = 1.0,
    progress: bool = False,
) -> IdentificationPosterior:
    """emcee posterior around a ``method="physical"`` identification, on its samples.

    The identification keeps the normal equations of its samples (``normal_equations``), so
    ``samples`` is only needed for one that does not (read from a JSON file written without
    them); given with normal equations kept, it must have the identification's sample count
    (the kept ones are used).
    """
    if identification.method != "physical":
        raise ValueError(
            "the posterior is over physically consistent parameters: identify with "
            f"method='physical' first (got {identification.method!r})"
        )
    setup = identification.setup
    ne = identification.normal_equations
    if samples is not None:
        q, qd, qdd, tau = (
            jnp.asarray(x) for x in (samples.q, samples.qd, samples.qdd, samples.tau)
        )
        if q.shape[-1] != setup.robot.n_joints:
            raise ValueError(
                f"samples have {q.shape[-1]} joints, the identification {setup.robot.n_joints}"
            )
        if ne is None:
            Phi = identification_regressor(setup, q, qd, qdd, full=True)
            ne = normal_equations(Phi, tau, identification.joint_weights)
        elif tau.shape[0] != identification.n_samples:
            raise ValueError(
                f"samples have {tau.shape[0]} rows, the identification was made on "
                f"{identification.n_samples}: the posterior is on the identification samples"
            )
    if ne is None:
        raise ValueError(
            "this identification does not carry its normal equations: pass the samples it "
            "was identified on"
        )
    R, z = factor_normal_equations(ne)
    theta_hat = theta_from_full(setup, np.asarray(identification.parameters))
    R, z = jnp.asarray(R), jnp.asarray(z)
    th0 = jnp.asarray(theta_hat)

    def log_prob(th):
        r = R @ full_from_theta(setup, th) - z
        d = (th - th0) / prior_std
        return -0.5 * (r @ r) - 0.5 * (d @ d)

    batch = jax.jit(jax.vmap(log_prob))
    J = jax.jacfwd(
        lambda th: jnp.concatenate([R @ full_from_theta(setup, th) - z, (th - th0) / prior_std])
    )(th0)
    J = np.asarray(J, dtype=np.float64)
    cov = np.linalg.pinv(J.T @ J)
    run = sample_ensemble(
        lambda P: np.asarray(batch(jnp.asarray(P))),
        theta_hat,
        cov,
        n_samples=n_samples,
        n_walkers=n_walkers,
        burn=burn,
        seed=seed,
        progress=progress,
    )
    full = np.asarray(jax.vmap(lambda th: full_from_theta(setup, th))(jnp.asarray(run.samples)))
    base = full @ full_to_base(setup).T
    return IdentificationPosterior(
        theta=run.samples,
        parameters=full,
        names=setup.full_names,
        base=base,
        base_names=setup.names,
        base_mean=base.mean(0),
        base_std=base.std(0, ddof=1),
        autocorr_time=run.autocorr_time,
        acceptance_fraction=float(np.mean(run.acceptance_fraction)),
        chain_too_short=run.chain_too_short,
        n_walkers=run.chain.shape[1],
        n_steps=run.n_steps,
        burn=run.burn,
    )
