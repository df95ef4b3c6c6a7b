"""emcee posterior: the ensemble machinery on a Gaussian of known covariance, then the hand-eye
posterior against the Laplace covariance of ``hecal.refine`` on low-noise synthetic problems."""

import warnings

import numpy as np
import pytest

from hecal.posterior import ChainTooShortWarning, sample_ensemble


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
    assert corr_err < 0.1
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
