"""robocal.hac: the covariance of least squares for residuals correlated in time, against
independent truth: the exact expectation of the residuals' covariance through the hat matrix,
the white formula for white residuals, Monte Carlo covariances of the estimator under filtered
and AR(1) errors, and the coverage of identify's 95 % region on preprocessed simulated logs."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import dynid
from dynid.data.samples import lowpass
from robocal.hac import hac_covariance, parzen, sample_differences
from robocal.lsq import least_squares


def slow_regressor(T: int, n: int, P: int, rate: float = 125.0, seed: int = 0) -> np.ndarray:
    """``(T, n, P)``: a constant column and sinusoids of 0.05-1.5 Hz (slow against a 10 Hz
    low-pass at ``rate``), different per joint."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / rate
    f = rng.uniform(0.05, 1.5, (n, P))
    ph = rng.uniform(0, 2 * np.pi, (n, P))
    Phi = np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])
    Phi[:, :, 0] = 1.0
    return Phi


def test_one_lag_kernel_corrects_the_residuals_exactly():
    # White errors with a cross-joint covariance Omega. The exact expectation of the residuals'
    # lag-0 covariance is the hat matrix's: E[r r^T] = (I - H)(I_T x Omega)(I - H), H built
    # explicitly on the T n stacked rows. Residuals with exactly that lag-0 covariance must give
    # back Omega (bandwidth 1: only lag 0).
    T, n, P = 120, 3, 7
    Phi = slow_regressor(T, n, P, rate=20.0)
    Lo = np.array([[1.0, 0.0, 0.0], [0.4, 0.8, 0.0], [-0.3, 0.2, 0.5]])
    omega = Lo @ Lo.T
    A = Phi.reshape(T * n, P)
    H = A @ np.linalg.solve(A.T @ A, A.T)
    M = np.eye(T * n) - H
    E = M @ np.kron(np.eye(T), omega) @ M.T
    gamma0 = sum(E[u * n : (u + 1) * n, u * n : (u + 1) * n] for u in range(T)) / T
    Q = np.linalg.qr(np.random.default_rng(1).normal(size=(T, n)))[0]
    r = np.sqrt(T) * Q @ np.linalg.cholesky(gamma0).T  # r^T r / T = gamma0 exactly
    h = hac_covariance(jnp.asarray(Phi), jnp.asarray(r), bandwidth=1.0)
    np.testing.assert_allclose(h.long_run, omega, rtol=1e-10, atol=1e-12)
    # and the covariance is Grenander's B^-1 (sum_t A_t^T Omega A_t) B^-1 with that Omega
    Binv = np.linalg.inv(A.T @ A)
    mid = np.einsum("tkp,kl,tlq->pq", Phi, omega, Phi)
    np.testing.assert_allclose(h.covariance, Binv @ mid @ Binv, rtol=1e-9)


def test_one_joint_one_lag_is_the_classical_white_covariance():
    # n = 1, bandwidth 1: |r|^2 / (T - P) (Phi^T Phi)^-1, least_squares' own covariance
    Phi = slow_regressor(300, 1, 5)
    tau = np.random.default_rng(2).normal(size=(300, 1))
    ls = least_squares(jnp.asarray(Phi), jnp.asarray(tau))
    h = hac_covariance(jnp.asarray(Phi), ls.residuals, bandwidth=1.0)
    np.testing.assert_allclose(h.covariance, ls.covariance, rtol=1e-10)


def test_white_residuals_give_the_white_covariance():
    # One long draw of white errors (unequal per joint, weighted as WLS does): the default
    # bandwidth stays small and the HAC covariance equals (A^T A)^-1 within the sampling error
    # of the long-run estimate, sd ~ sqrt(2 sum_l k(l/b)^2 / T) per entry.
    T, n, P = 8000, 2, 6
    Phi = slow_regressor(T, n, P, seed=3)
    sigma = np.array([0.5, 2.0])
    tau = np.random.default_rng(4).normal(size=(T, n)) * sigma
    w = jnp.asarray(1.0 / sigma)
    ls = least_squares(jnp.asarray(Phi), jnp.asarray(tau), weights=w)
    h = hac_covariance(jnp.asarray(Phi), ls.residuals, w)
    b = float(h.bandwidth)
    assert 1.0 <= b < 12.0, b
    lags = np.arange(1, int(b) + 2)
    sd = np.sqrt(2 * (1 + 2 * np.sum(np.asarray(parzen(lags / b)) ** 2)) / T)
    Lw = np.linalg.cholesky(np.asarray(ls.covariance))
    Li = np.linalg.inv(Lw)
    lam = np.linalg.eigvalsh(Li @ np.asarray(h.covariance) @ Li.T)
    assert np.max(np.abs(lam - 1.0)) < 5 * sd, (lam, sd)


def _filtered(key, T, n):
    # white at 250 Hz through dynid.preprocess's low-pass (10 Hz, order 4, zero phase), every
    # second sample kept: the torque error of a preprocessed log
    x = np.asarray(jax.random.normal(key, (2 * T + 400, n)))
    return lowpass(x, 10.0, 250.0)[200 : 200 + 2 * T : 2]


def _ar1(key, T, n, phi=0.5):
    x = np.asarray(jax.random.normal(key, (T + 200, n)))
    y = np.zeros_like(x)
    for t in range(1, len(x)):
        y[t] = phi * y[t - 1] + x[t]
    return y[200:]


@pytest.mark.parametrize(
    "process, bandwidth", [(_filtered, None), (_ar1, 30.0)], ids=["filtered", "ar1"]
)
def test_hac_covariance_matches_the_monte_carlo_covariance(process, bandwidth):
    # K draws of correlated errors (joints mixed: cross-joint correlation) on a fixed slow
    # regressor; WLS with known weights. Honest covariances make e^T C^-1 e chi2(P): its mean
    # over trials / P is 1 within sd sqrt(2 / (P K)) (4 sd allowed). The white covariance is
    # far off (the filter's long-run variance ratio is ~7, the AR(1)'s 3), so this can fail.
    T, n, P, K = 1500, 3, 12, 200
    Phi = jnp.asarray(slow_regressor(T, n, P, seed=5))
    mix = np.array([[1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.0, -0.3, 0.4]])
    keys = jax.random.split(jax.random.PRNGKey(6), K)
    errors = np.stack([process(k, T, n) @ mix.T for k in keys])
    w = jnp.asarray(1.0 / np.sqrt(np.mean(errors**2, axis=(0, 1))))

    def fit(tau):
        ls = least_squares(Phi, tau, weights=w)
        h = hac_covariance(Phi, ls.residuals, w, bandwidth, beta=ls.beta)
        return ls.beta, ls.covariance, h.covariance

    beta, white, hac = jax.jit(jax.vmap(fit))(jnp.asarray(errors))  # truth: beta = 0
    chi2 = lambda C: np.einsum("kp,kpq,kq->k", beta, np.linalg.inv(C), beta)  # noqa: E731
    bound = 4 * np.sqrt(2 / (P * K))
    assert abs(chi2(hac).mean() / P - 1.0) < bound, chi2(hac).mean() / P
    assert chi2(white).mean() / P > 2.5
    # and the Monte Carlo variances, parameter by parameter (median ratio; sd ~ sqrt(2 / K))
    ratio = np.mean(np.asarray(beta) ** 2, 0) / np.mean(np.diagonal(hac, axis1=1, axis2=2), 0)
    assert abs(np.median(ratio) - 1.0) < 4 * np.sqrt(2 / K)


def test_sample_differences_are_central_and_stop_at_each_log():
    x = jnp.asarray(np.random.default_rng(7).normal(size=(10, 2)))
    groups = jnp.asarray([0] * 6 + [1] * 4)
    d = np.asarray(sample_differences(x, n_samples=9, groups=groups))
    x = np.asarray(x)
    np.testing.assert_allclose(d[:6], np.gradient(x[:6], axis=0), rtol=1e-14)
    np.testing.assert_allclose(d[6:9], np.gradient(x[6:9], axis=0), rtol=1e-14)
    assert np.all(d[9] == 0.0)  # a padded row


def test_errors_growing_with_the_torque_rate_are_accounted_for():
    # The torque read at instants jittered by a filtered white series (one per sample, shared by
    # the joints): errors f_t delta_t + noise, f_t the true torque's change per sample. Truth for
    # the rate variance: the jitter's long-run variance, s^2 |H(0)|^2 / 2 (the low-pass has unit
    # DC gain at 250 Hz; every second sample kept), independent of the estimator. The estimated
    # omega is unbiased (mean within 4 sd of the mean), the covariance honest (mean chi2 / P is 1
    # within 4 sd), and it can fail: the stationary estimate is off by over 4 sd on this
    # regressor (its error depends on how the rate lines up with the columns).
    T, n, P, K, s = 1500, 3, 12, 300, 10.0
    rng = np.random.default_rng(1)
    Phi_np = slow_regressor(T, n, P, seed=5)
    beta_true = 3.0 * rng.normal(size=P)
    tau_true = Phi_np @ beta_true
    f = np.gradient(tau_true, axis=0)
    keys = jax.random.split(jax.random.PRNGKey(8), K)
    errors = np.stack(
        [0.3 * _filtered(k, T, n) + s * f * _filtered(jax.random.fold_in(k, 1), T, 1) for k in keys]
    )
    Phi = jnp.asarray(Phi_np)
    w = jnp.asarray(1.0 / np.sqrt(np.mean(errors**2, axis=(0, 1))))

    def fit(tau):
        ls = least_squares(Phi, tau, weights=w)
        h = hac_covariance(Phi, ls.residuals, w, beta=ls.beta)
        return (
            ls.beta,
            h.covariance,
            h.rate_variance,
            hac_covariance(Phi, ls.residuals, w).covariance,
        )

    beta, rate_cov, omega, stationary = jax.jit(jax.vmap(fit))(jnp.asarray(tau_true + errors))
    omega = np.asarray(omega)
    assert abs(omega.mean() - s**2 / 2) < 4 * omega.std() / np.sqrt(K), omega.mean()
    e = np.asarray(beta) - beta_true
    chi2 = lambda C: np.einsum("kp,kpq,kq->k", e, np.linalg.inv(C), e).mean() / P  # noqa: E731
    assert abs(chi2(rate_cov) - 1.0) < 4 * np.sqrt(2 / (P * K)), chi2(rate_cov)
    # along the directions where the two covariances differ most (generalised eigenvectors of
    # their means, chosen without the errors), the realised variance / the predicted one is 1
    # within 4 sd (sqrt(2 / K) each) for the rate-aware covariance, not for the stationary one
    Cr, Cs = np.asarray(rate_cov), np.asarray(stationary)
    L = np.linalg.cholesky(Cs.mean(0))
    Li = np.linalg.inv(L)
    _, U = np.linalg.eigh(Li @ Cr.mean(0) @ Li.T)
    V = Li.T @ U[:, [0, -1]]  # the smallest and largest ratio

    def realised_over_predicted(C):
        return np.mean((e @ V) ** 2, 0) / np.mean(np.einsum("pi,kpq,qi->ki", V, C, V), 0)

    assert np.all(np.abs(realised_over_predicted(Cr) - 1.0) < 4 * np.sqrt(2 / K))
    assert np.any(np.abs(realised_over_predicted(Cs) - 1.0) > 4 * np.sqrt(2 / K))


@pytest.fixture(scope="module")
def preprocessed_logs():
    # TX90, a 5-harmonic random excitation (0.1 Hz), 12 s logged at 250 Hz with the default
    # study's impairments (no query jitter: every log has the same length), preprocessed with
    # the known torque delay; K logs from independent draws.
    robot = dynid.models.tx90()
    rng = np.random.default_rng(11)
    n = robot.n_joints
    traj = dynid.FourierTrajectory(
        0.25 * rng.normal(size=(n, 5)), 0.25 * rng.normal(size=(n, 5)), np.zeros(n), 0.2 * np.pi
    )
    from dynid.data.log import SamplingModel, simulate_controller_arrays

    model = SamplingModel(
        rate=250.0, jitter=0.0, latency=0.002, torque_delay=0.004, torque_jitter=0.001,
        repeat_prob=0.0, quantization_q=1e-5, quantization_tau=0.01, noise_q=1e-5, noise_tau=0.5,
    )  # fmt: skip
    K = 30
    sim = jax.jit(
        jax.vmap(
            lambda k: simulate_controller_arrays(
                k, model, traj.sample, robot.inverse_dynamics, 3000
            )
        )
    )
    t, q, tau, _ = jax.device_get(sim(jax.random.split(jax.random.PRNGKey(12), K)))
    logs = [
        dynid.preprocess(dynid.JointLog(t[i], q[i], tau[i]), torque_delay=0.004) for i in range(K)
    ]
    return robot, logs


@pytest.fixture(scope="module")
def fits(preprocessed_logs):
    """Per log: identify's estimator (Gautier's WLS) with both covariances, by the compiled
    :func:`robocal.lsq.fit_weighted_least_squares` (the same code identify runs, padded to one
    compilation for every log; CholeskyQR2, as the sweep task)."""
    from dynid.identification.setup import identification_regressor, identification_setup
    from robocal.lsq import fit_weighted_least_squares

    robot, logs = preprocessed_logs
    setup = identification_setup(robot)
    out = []
    for s in logs:
        Phi = np.asarray(identification_regressor(setup, s.q, s.qd, s.qdd))
        tau = np.asarray(s.tau)
        out.append(fit_weighted_least_squares(Phi, tau, "cholesky_qr2", covariance="hac"))
    return setup, _true_base(robot, setup), out


def test_95_percent_region_covers_the_truth_on_preprocessed_logs(fits):
    setup, truth, fit = fits
    P = setup.n_base
    limit = stats.chi2.ppf(0.95, P)
    inside = {"hac": 0, "white": 0}
    for f in fit:
        e = np.asarray(f.wls.beta) - truth
        for kind, C in (("hac", f.hac.covariance), ("white", f.wls.covariance)):
            inside[kind] += e @ np.linalg.solve(np.asarray(C), e) <= limit
    K = len(fit)
    # at the aim's low end (90 %) fewer than this many inside has probability below 0.1 %
    assert inside["hac"] >= stats.binom.ppf(0.001, K, 0.90), inside
    assert inside["white"] < stats.binom.ppf(0.001, K, 0.90), inside


def _true_base(robot, setup):
    from experiments.tasks.dynid import true_base

    return true_base(robot, setup)


def test_identify_uses_the_hac_covariance_and_records_it(preprocessed_logs, fits):
    robot, logs = preprocessed_logs
    setup, _, fit = fits
    s = logs[0]
    est = dynid.identify(robot, s, setup=setup)
    assert est.covariance_kind == "hac" and est.hac_bandwidth == pytest.approx(
        float(fit[0].hac.bandwidth), rel=1e-6
    )
    # the one implementation: identify (QR) and the compiled fit (CholeskyQR2) agree to rounding
    np.testing.assert_allclose(est.base_covariance, fit[0].hac.covariance, rtol=1e-6)
    white = dynid.identify(robot, s, setup=setup, covariance="white")
    assert white.covariance_kind == "white" and white.hac_bandwidth is None
    np.testing.assert_allclose(white.base_covariance, fit[0].wls.covariance, rtol=1e-6)
    np.testing.assert_allclose(est.base_parameters, white.base_parameters, rtol=1e-12)
    # predict_std uses it: the parameter part of the predictive variance is a^T C a
    q, qd, qdd = s.q[:50], s.qd[:50], s.qdd[:50]
    from dynid.identification.setup import identification_regressor

    a = np.asarray(identification_regressor(setup, q, qd, qdd))
    var = np.einsum("tjp,pq,tjq->tj", a, np.asarray(fit[0].hac.covariance), a)
    var = var + np.asarray(est.residual_std) ** 2
    np.testing.assert_allclose(est.predict_std(q, qd, qdd), np.sqrt(var), rtol=1e-6)
    back = dynid.Identification.from_json(est.to_json(), robot)
    assert back.covariance_kind == "hac" and back.hac_bandwidth == est.hac_bandwidth
    with pytest.raises(ValueError, match="covariance must be one of"):
        dynid.identify(robot, SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=s.tau[:50]), covariance="x")


def test_report_coverage_counts_the_trials_inside_the_95_percent_region():
    # dynid_summary's coverage against a count by hand: cell 0 has 3 of 4 usable trials inside
    # chi2_P(0.95) (one failed trial, whose statistic must not count), cell 1 none of 2
    import xarray as xr

    from experiments.report import dynid_summary

    P = 4
    limit = stats.chi2.ppf(0.95, P)
    chi2 = np.array([[1.0, 2.0, limit + 1.0, 3.0, 0.5], [limit * 2, limit + 0.1, 0.1, 0.1, 0.1]])
    failed = np.array([[0, 0, 0, 0, 1], [0, 0, 1, 1, 1]], np.int8)
    shape = chi2.shape
    ds = xr.Dataset(
        {
            "failed": (("cell", "trial"), failed),
            "trial_done": (("cell", "trial"), np.ones(shape, bool)),
            "base_chi2": (("cell", "trial"), chi2),
            "base_error": (("cell", "trial", "parameter"), np.ones(shape + (P,))),
            "base_std": (("cell", "trial", "parameter"), np.ones(shape + (P,))),
            **{
                v: (("cell", "trial"), np.ones(shape))
                for v in ("param_error", "model_error", "torque_error")
            },
        }
    )
    summ = dynid_summary(ds)
    np.testing.assert_allclose(summ["coverage"], [0.75, 0.0])
    np.testing.assert_allclose(summ["efficiency"], [1.0, 1.0])
    # results written before base_chi2 existed: no coverage, the rest unchanged
    assert np.all(np.isnan(dynid_summary(ds.drop_vars("base_chi2"))["coverage"]))
