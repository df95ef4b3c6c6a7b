"""robocal.lsq: the one least-squares implementation (normal equations, QR or CholeskyQR2, Gautier's
two-step WLS, the compiled fit on padded sample counts) on the TX90 identification regressor."""

import jax.numpy as jnp
import numpy as np
import pytest

import dynid
from dynid.identification.setup import identification_regressor, identification_setup
from robocal.lsq import (
    factor_normal_equations,
    fit_weighted_least_squares,
    least_squares,
    normal_equations,
    padded_samples,
    weighted_least_squares,
)

T = 300  # samples (pads to 512 in the compiled fit)


@pytest.fixture(scope="module")
def problem():
    robot = dynid.models.tx90()
    setup = identification_setup(robot)
    rng = np.random.default_rng(0)
    n = robot.n_joints
    q, qd, qdd = rng.uniform(-2, 2, (T, n)), rng.normal(size=(T, n)), 2 * rng.normal(size=(T, n))
    Phi = identification_regressor(setup, q, qd, qdd)
    beta = rng.normal(size=Phi.shape[-1])
    sigma = 0.05 + 0.1 * np.arange(n)
    tau = jnp.einsum("tnp,p->tn", Phi, beta) + sigma * rng.normal(size=(T, n))
    return Phi, tau


def test_cholesky_qr2_is_the_qr_estimate_to_rounding(problem):
    Phi, tau = problem
    qr = weighted_least_squares(Phi, tau)
    cq = weighted_least_squares(Phi, tau, solver="cholesky_qr2")
    for a, b in ((qr.ols, cq.ols), (qr.wls, cq.wls)):
        scale = np.abs(np.asarray(a.beta)).max()
        np.testing.assert_allclose(b.beta, a.beta, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-8, atol=0)
        np.testing.assert_allclose(b.residual_std, a.residual_std, rtol=1e-10)
    np.testing.assert_allclose(cq.weights, qr.weights, rtol=1e-10)
    with pytest.raises(ValueError, match="solver"):
        least_squares(Phi, tau, solver="svd")


def test_compiled_fit_on_padded_samples_equals_the_plain_fit(problem):
    Phi, tau = problem
    assert padded_samples(T) == 512 and padded_samples(5000) == 6144 and padded_samples(3) == 64
    ref = weighted_least_squares(Phi, tau)
    for solver in ("qr", "cholesky_qr2"):
        fit = fit_weighted_least_squares(np.asarray(Phi), np.asarray(tau), solver=solver)
        scale = np.abs(np.asarray(ref.wls.beta)).max()
        np.testing.assert_allclose(fit.wls.beta, ref.wls.beta, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(fit.wls.covariance, ref.wls.covariance, rtol=1e-8)
        np.testing.assert_allclose(fit.ols.residual_std, ref.ols.residual_std, rtol=1e-10)
        assert fit.wls.residuals.shape == tau.shape


def test_normal_equations_and_their_factor(problem):
    Phi, tau = problem
    T_, n, P = Phi.shape
    w = 1.0 / (0.05 + 0.1 * np.arange(n))
    ne = normal_equations(Phi, tau, jnp.asarray(w))
    A = np.asarray(Phi * w[None, :, None]).reshape(-1, P)
    y = np.asarray(tau * w[None, :]).reshape(-1)
    np.testing.assert_allclose(ne.WtW, A.T @ A, rtol=1e-12)
    np.testing.assert_allclose(ne.Wty, A.T @ y, rtol=1e-12)
    assert ne.n_rows == T_ * n and np.isclose(ne.yty, y @ y)
    # |R p - z|^2 = p^T G p - 2 b^T p + const: the same minimiser as the weighted fit
    R, z = factor_normal_equations(ne)
    p = np.linalg.lstsq(R, z, rcond=None)[0]
    wls = least_squares(Phi, tau, weights=jnp.asarray(w))
    np.testing.assert_allclose(p, wls.beta, rtol=0, atol=1e-8 * np.abs(p).max())
