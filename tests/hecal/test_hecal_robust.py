"""hecal.ml.robust: robust losses, and consensus refinement with 20 % gross outliers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _hecal import refine

import hecal
from hecal.closed_form import axzb
from hecal.data import synthetic
from hecal.ml import robust
from robocal import lie

N = 20
NOISE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=5e-3)


def test_robust_transform_gives_rho():
    """|transformed r_k|^2 = rho(|r_k|^2); Huber leaves inliers untouched; Cauchy redescends."""
    r = jnp.asarray(
        np.random.default_rng(0).normal(size=(50, 6)) * np.linspace(0.1, 30, 50)[:, None]
    )
    s = np.sum(np.asarray(r) ** 2, axis=1)
    c2 = robust.CHI2_6[0.95]
    assert abs(c2 - robust.chi2_6_quantile(0.95)) < 1e-9
    huber = np.where(s <= c2, s, 2 * np.sqrt(c2 * s) - c2)
    cauchy = c2 * np.log1p(s / c2)
    np.testing.assert_allclose(
        np.sum(robust.robust_residuals(r, "huber") ** 2, 1), huber, rtol=1e-12
    )
    np.testing.assert_allclose(
        np.sum(robust.robust_residuals(r, "cauchy") ** 2, 1), cauchy, rtol=1e-12
    )
    inl = s <= c2
    np.testing.assert_allclose(robust.robust_residuals(r, "huber")[inl], r[inl])
    w = np.asarray(robust.irls_weights(r, "cauchy"))[np.argsort(s)]
    np.testing.assert_allclose(w, 1 / (1 + np.sort(s) / c2), rtol=1e-12)  # rho'(s)
    assert w[-1] < 0.02  # gross residuals hardly count


def _corrupted(seed):
    key = jax.random.PRNGKey(seed)
    p = synthetic.sample_problem(key, N, rot_range=jnp.deg2rad(40.0), **NOISE)
    rng = np.random.default_rng(seed)
    bad = rng.choice(N, size=N // 5, replace=False)  # 20 % gross outliers on the tracker poses
    gross = np.concatenate(
        [
            rng.uniform(0.05, 0.3, (len(bad), 3)) * rng.choice([-1, 1], (len(bad), 3)),
            rng.uniform(0.2, 0.6, (len(bad), 3)) * rng.choice([-1, 1], (len(bad), 3)),
        ],
        axis=1,
    )
    B = np.asarray(p.B).copy()
    B[bad] = B[bad] @ np.asarray(lie.exp(jnp.asarray(gross)))
    return p, B, bad


@pytest.fixture(scope="module")
def consensus_runs():
    """Four problems with 20 % gross tracker outliers, each solved clean, robust and plain."""
    noise = hecal.NoiseModel(**NOISE)
    runs = []
    for seed in range(4):
        p, B_bad, bad = _corrupted(seed)
        clean = refine(p.A, p.B, noise=noise, absolute=True)
        est = refine(
            p.A, B_bad, noise=noise, absolute=True, robust="ransac", key=jax.random.PRNGKey(seed)
        )
        # hecal.batch.solve_axzb refuses these data (angles of A and B motions disagree); its pure
        # core computes the plain closed form, which breaks:
        X_cf, _ = axzb.solve(p.A, jnp.asarray(B_bad), "shah")
        runs.append((p, bad, clean, est, X_cf))
    return runs


def test_consensus_with_20_percent_outliers(consensus_runs):
    err_clean, err_robust, err_cf = [], [], []
    for p, bad, clean, est, X_cf in consensus_runs:
        # The outliers are found, and only them.
        assert set(np.flatnonzero(~np.asarray(est.inliers))) == set(bad.tolist())
        for store, X in ((err_clean, clean.X), (err_robust, est.X), (err_cf, X_cf)):
            store.append((float(lie.rotation_error(X, p.X)), float(lie.translation_error(X, p.X))))
    rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0))  # noqa: E731
    clean_rms, robust_rms, cf_rms = rms(err_clean), rms(err_robust), rms(err_cf)
    assert np.all(robust_rms <= 1.5 * clean_rms), (robust_rms, clean_rms)
    assert np.all(cf_rms > 5 * clean_rms), (cf_rms, clean_rms)  # the plain closed form breaks


def test_consensus_refinement_reports_converged(consensus_runs):
    """Every consensus refinement converges. Seed 3's LM stalls at the optimum (cost constant to
    1e-14) without meeting optimistix's step criterion; the first-order test of the result
    (``hecal.ml.refine._stationary``) recognises the optimum."""
    assert all(bool(est.converged) for *_, est, _ in consensus_runs)
