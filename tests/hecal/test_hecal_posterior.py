"""emcee posterior: the ensemble machinery on a Gaussian of known covariance, then the hand-eye
posterior against the Laplace covariance of ``hecal.refine`` on low-noise synthetic problems."""

import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from robocal.mcmc import ChainTooShortWarning, sample_ensemble


def _gaussian(d, seed=1, scale=1e-6):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((d, d))
    C = scale * (M @ M.T / d + 0.1 * np.eye(d))
    P = np.linalg.inv(C)
    return C, lambda p: -0.5 * np.einsum("ni,ij,nj->n", p, P, p)


def test_ensemble_recovers_known_gaussian_from_a_wrong_start():
    # Started from a covariance 4x too narrow, the chain must still find the target's: this
    # shows the samples come from the log-prob, not from the initial distribution.
    C, lp = _gaussian(6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        run = sample_ensemble(lp, np.zeros(6), 0.25 * C, n_samples=40_000, burn=300, seed=3)
    Cs = np.cov(run.samples, rowvar=False)
    sd = np.sqrt(np.diag(C))
    ratio = np.diag(Cs) / np.diag(C)
    # ~40000 / tau(~25) = 1600 effective samples: sd of a variance ratio ~ sqrt(2/1600) = 3.5 %.
    assert np.all(np.abs(ratio - 1) < 0.15), ratio
    corr_err = np.abs(Cs / np.outer(sd, sd) - C / np.outer(sd, sd)).max()
    # A sample correlation's sd is (1 - rho^2) / sqrt(n_eff) <= 1 / sqrt(n_eff), n_eff the
    # chain's effective sample count by its own autocorrelation time: 5 sd for the largest of
    # the 15 errors (a false failure below 1e-5 for independent entries).
    n_eff = run.samples.shape[0] / np.max(run.autocorr_time)
    assert corr_err < 5 / np.sqrt(n_eff), (corr_err, n_eff)
    assert np.all(np.abs(run.samples.mean(0)) < 0.15 * sd)
    assert run.chain.shape == (run.n_steps, 32, 6)
    assert 0.2 < run.acceptance_fraction.mean() < 0.8
    assert np.all(np.isfinite(run.autocorr_time)) and np.all(run.autocorr_time > 1)


def test_chain_too_short_warns_and_flags():
    C, lp = _gaussian(6)
    with pytest.warns(ChainTooShortWarning, match="autocorrelation time"):
        run = sample_ensemble(lp, np.zeros(6), C, n_samples=320, burn=10, seed=0)
    assert run.chain_too_short
    assert run.n_steps == 10


def test_long_chain_does_not_warn():
    C, lp = _gaussian(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ChainTooShortWarning)
        run = sample_ensemble(lp, np.zeros(2), C, n_samples=32 * 1500, burn=100, seed=0)
    assert not run.chain_too_short
    assert run.n_steps > 50 * run.autocorr_time.max()


def test_same_seed_same_chain_other_seed_other_chain():
    C, lp = _gaussian(3)
    kw = dict(n_samples=32 * 50, burn=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        a = sample_ensemble(lp, np.zeros(3), C, seed=7, **kw)
        b = sample_ensemble(lp, np.zeros(3), C, seed=7, **kw)
        c = sample_ensemble(lp, np.zeros(3), C, seed=8, **kw)
        d = sample_ensemble(lp, np.zeros(3), C, seed=np.random.default_rng(7), **kw)
    np.testing.assert_array_equal(a.samples, b.samples)
    np.testing.assert_array_equal(a.samples, d.samples)
    assert not np.allclose(a.samples, c.samples)


def test_ensemble_refuses_bad_setup():
    C, lp = _gaussian(3)
    bad = C.copy()
    bad[0, 0] = np.inf
    with pytest.raises(ValueError, match="not identified"):
        sample_ensemble(lp, np.zeros(3), bad)
    with pytest.raises(ValueError, match="even number of walkers"):
        sample_ensemble(lp, np.zeros(3), C, n_walkers=5)
    with pytest.raises(ValueError, match="every initial walker"):
        sample_ensemble(lambda p: np.full(p.shape[0], -np.inf), np.zeros(3), C)


# --------------------------------------------------------------------------------------------
# The hand-eye posterior, against the Laplace covariance of hecal.refine
# --------------------------------------------------------------------------------------------

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
from _hecal import refine  # noqa: E402

from hecal.data import synthetic  # noqa: E402
from hecal.ml.bayes import posterior  # noqa: E402
from hecal.ml.noise import NoiseModel  # noqa: E402
from robocal.lie import exp  # noqa: E402

NOISE = dict(rot_A=2e-4, trans_A=2e-4, rot_B=4e-4, trans_B=1e-4)


@pytest.fixture(scope="module")
def axzb_problem():
    prob = synthetic.sample_problem(jax.random.PRNGKey(3), 12, **NOISE)
    noise = NoiseModel(**NOISE)
    est = refine(prob.A, prob.B, prob.X, prob.Z, noise=noise)
    assert bool(est.converged)
    return prob, noise, est


@pytest.fixture(scope="module")
def axzb_posterior(axzb_problem):
    prob, noise, est = axzb_problem
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        return posterior(est, prob.A, prob.B, noise=noise, n_samples=48 * 700, burn=100, seed=0)


def test_posterior_covariance_matches_laplace_at_low_noise(axzb_problem, axzb_posterior):
    _, _, est = axzb_problem
    post = axzb_posterior
    cov = np.asarray(est.covariance)
    sd = np.sqrt(np.diag(cov))
    ratio = np.diag(post.covariance) / np.diag(cov)
    # At this noise the likelihood is Gaussian in delta to well below 1 %, so the residual
    # spread is Monte Carlo error: 33600 samples / tau (~30) ~ 1100 effective samples, a sd of
    # sqrt(2/1100) = 4 % per variance ratio; 15 % is ~3.5 sigma for the worst of 12.
    assert np.all(np.abs(ratio - 1) < 0.15), ratio
    corr_post = post.covariance / np.outer(sd, sd)
    assert np.abs(corr_post - cov / np.outer(sd, sd)).max() < 0.12
    assert np.all(np.abs(post.mean) < 0.15 * sd)


def test_posterior_reports_samples_summaries_and_chain_diagnostics(axzb_problem, axzb_posterior):
    _, _, est = axzb_problem
    post = axzb_posterior
    S = post.tangent.shape[0]
    assert post.tangent.shape == (S, 12) and S >= 48 * 700
    assert post.X_samples.shape == (S, 4, 4) and post.Z_samples.shape == (S, 4, 4)
    # The SE(3) samples are the retractions of the tangent samples at the estimate.
    np.testing.assert_allclose(
        post.X_samples[5], np.asarray(est.X) @ np.asarray(exp(post.tangent[5, :6])), atol=1e-12
    )
    np.testing.assert_allclose(
        post.tangent_of(post.X_samples[7], post.Z_samples[7]), post.tangent[7], atol=1e-9
    )
    # Summaries in mm and degrees.
    sdX = np.sqrt(np.diag(post.covariance))[:6]
    np.testing.assert_allclose(post.summary["X"]["translation_mm"]["std"], 1e3 * sdX[:3], rtol=1e-3)
    np.testing.assert_allclose(
        post.summary["X"]["rotation_deg"]["std"], np.rad2deg(sdX[3:]), rtol=1e-3
    )
    lo, hi = (
        post.summary["Z"]["rotation_deg"]["ci95_low"],
        post.summary["Z"]["rotation_deg"]["ci95_high"],
    )
    sdZ = np.rad2deg(np.sqrt(np.diag(post.covariance))[9:])
    np.testing.assert_allclose(hi - lo, 2 * 1.96 * sdZ, rtol=0.1)  # Gaussian at low noise
    np.testing.assert_allclose(
        post.summary["X"]["position_mm"]["mean"],
        1e3 * np.asarray(est.X)[:3, 3],
        atol=3 * 1e3 * sdX[:3].max(),
    )
    assert 0.2 < post.acceptance_fraction < 0.7
    assert post.autocorr_time.shape == (12,) and np.all(post.autocorr_time > 1)


def test_posterior_is_reproducible_and_warns_on_short_chain(axzb_problem):
    prob, noise, est = axzb_problem
    kw = dict(noise=noise, n_samples=48 * 20, burn=5)
    with pytest.warns(ChainTooShortWarning, match="chain too short"):
        a = posterior(est, prob.A, prob.B, seed=11, **kw)
    assert a.chain_too_short
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        b = posterior(est, prob.A, prob.B, seed=11, **kw)
        c = posterior(est, prob.A, prob.B, seed=12, **kw)
    np.testing.assert_array_equal(a.tangent, b.tangent)
    assert not np.allclose(a.tangent, c.tangent)


def test_noise_scale_posterior_matches_its_closed_form(axzb_problem):
    # With a Gaussian likelihood in delta (low noise), integrating delta out leaves
    # p(eta) ~ exp(-(M - p) eta - |r0|^2 exp(-2 eta) / 2) under the Jeffreys prior, i.e.
    # s^2 = |r0|^2 / chi2(M - p): the sampled noise scale must have those quantiles. The model
    # is twice too large (data made with NOISE), so s must also come out well below 1.
    from scipy import stats

    prob, _, _ = axzb_problem
    wrong = NoiseModel(**{k: 2 * v for k, v in NOISE.items()})
    est = refine(prob.A, prob.B, prob.X, prob.Z, noise=wrong)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        post = posterior(
            est,
            prob.A,
            prob.B,
            noise=wrong,
            n_samples=48 * 400,
            burn=100,
            seed=0,
            sample_noise_scale=True,
        )
    r0sq, dof = 2 * float(est.cost), est.residuals.shape[0] - 12
    expected = np.sqrt(r0sq / stats.chi2.ppf([0.975, 0.5, 0.025], dof))
    got = np.quantile(post.noise_scale, [0.025, 0.5, 0.975])
    np.testing.assert_allclose(got, expected, rtol=0.04)
    assert post.summary["noise_scale"]["ci95_high"] < 0.8
    assert post.autocorr_time.shape == (13,)
    # The delta marginal is the Laplace covariance of the wrong model times E[s^2].
    ratio = np.diag(post.covariance) / np.diag(np.asarray(est.covariance))
    np.testing.assert_allclose(ratio, np.mean(post.noise_scale**2), rtol=0.15)


def test_posterior_on_motion_pairs_and_bad_input(axzb_problem):
    prob, noise, est = axzb_problem
    Am = np.linalg.inv(np.asarray(prob.A[:-1])) @ np.asarray(prob.A[1:])
    Bm = np.linalg.inv(np.asarray(prob.B[:-1])) @ np.asarray(prob.B[1:])
    # Only .X and .covariance (the walkers' start) matter here; a rough start is enough.
    estX = SimpleNamespace(X=prob.X, covariance=np.diag([1e-8] * 6), converged=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ChainTooShortWarning)
        post = posterior(estX, Am, Bm, noise=noise, n_samples=32 * 30, burn=10)
    assert post.tangent.shape[1] == 6 and post.Z_samples is None and post.covariance.shape == (6, 6)
    with pytest.raises(ValueError, match="all zero"):
        posterior(est, prob.A, prob.B, noise=NoiseModel())
    with pytest.raises(ValueError, match="12x12"):
        posterior(eqx.tree_at(lambda e: e.covariance, est, np.eye(6)), prob.A, prob.B, noise=noise)
    unobservable = eqx.tree_at(lambda e: e.covariance, est, np.diag([np.inf] + [1e-8] * 11))
    with pytest.raises(ValueError, match="not identified"):
        posterior(unobservable, prob.A, prob.B, noise=noise)
    with pytest.raises(ValueError, match="measurements"):
        posterior(
            est,
            prob.A,
            prob.B,
            noise=NoiseModel(rot_A=np.full(3, 1e-3), trans_A=1e-3, rot_B=1e-3, trans_B=1e-3),
        )


def test_posterior_region_has_its_level(axzb_problem, axzb_posterior):
    # Points drawn from the Laplace Gaussian (= the posterior at this noise, checked above) must
    # fall in the 95 % region about 95 % of the time: 300 draws, binomial sd 1.3 %.
    _, _, est = axzb_problem
    post = axzb_posterior
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(np.asarray(est.covariance))
    d = rng.standard_normal((300, 12)) @ L.T
    Xs = np.asarray(est.X) @ np.asarray(exp(d[:, :6]))
    Zs = np.asarray(est.Z) @ np.asarray(exp(d[:, 6:]))
    frac = np.mean([post.contains(x, z) for x, z in zip(Xs, Zs)])
    assert 0.91 < frac < 0.99, frac
    assert post.contains(est.X, est.Z)
    assert not post.contains(Xs[0] @ np.asarray(exp(np.r_[0.01, 0, 0, 0, 0, 0])), Zs[0])
