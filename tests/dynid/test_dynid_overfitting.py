"""dynid.identify's overfitting verdict (dynid.identification.overfitting): blocked
cross-validation on simulated TX90 torques. A short log identified with a friction term too many
(Stribeck) overfits; a filtered controller log of one trajectory period with the true model does
not, and its per-parameter stability statistics follow their null law. The exact fold law itself is
checked by Monte Carlo on a small regression whose blocks excite different directions. The robot,
its torques and the noise are test_dynid_identify's."""

from types import SimpleNamespace

import jax
import numpy as np
import pytest
import scipy.stats
from test_dynid_identify import EPS, box_inertial, torques

import dynid
from dynid.identification.overfitting import (
    MAX_FITTED_SHARE,
    fold_law,
    fold_masks,
    weighted_chi2_quantile,
)
from dynid.identification.result import Identification
from dynid.identification.setup import identification_regressor
from robocal.lsq import weighted_least_squares

SIGMA = 0.05  # torque noise (N m), white


@pytest.fixture(scope="module")
def robot():
    r = dynid.models.tx90()
    n = r.n_joints
    p = np.asarray(r.parameters).copy()
    joint = np.stack(
        [0.5 + 0.1 * np.arange(n), 2.0 + 0.3 * np.arange(n), 3.0 - 0.2 * np.arange(n),
         0.1 * np.arange(n) - 0.2], 1,
    )  # fmt: skip
    p[10 * n :] = joint.reshape(-1)
    p[50:60] = box_inertial(2.0, 0.1, 0.1, 0.2, [0.0, 0.0, 0.12])
    return r.with_parameters(p), p


def samples(robot, T, seed):
    r, p = robot
    rng = np.random.default_rng(seed)
    n = r.n_joints
    q = rng.uniform(-2.0, 2.0, (T, n))
    qd = rng.normal(size=(T, n))
    qdd = 2.0 * rng.normal(size=(T, n))
    tau = torques(r, p, q, qd, qdd) + SIGMA * rng.normal(size=(T, n))
    return SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau)


def test_a_short_log_with_a_friction_term_too_many_overfits(robot):
    # 20 samples x 6 joints = 120 equations for 64 base parameters (the truth has no Stribeck
    # term): the fit absorbs about half the noise. Its held-out error is large but what the
    # folds' covariances predict (a correct model), so the fitted share decides
    s = samples(robot, 20, seed=0)
    est = dynid.identify(robot[0], s, friction="viscous+coulomb+stribeck", eps=EPS)
    cv = est.cross_validation
    assert cv.overfit and cv.fits_noise, cv.summary()
    assert cv.fitted_share > MAX_FITTED_SHARE
    assert cv.mse_ratio > 1.0 and np.all(cv.rms_ratio > 1.0)
    assert set(cv.unstable) <= set(est.base_names)
    assert cv.summary().startswith("OVERFIT")
    print(cv.summary())


def test_a_filtered_log_of_one_period_with_the_true_model_does_not_overfit():
    # the CLI test's log (one 4 s period of its trajectory, 500 Hz, the 10 Hz default filter)
    # with another noise draw: blocks of 0.8 s excite different directions, the folds' held-out
    # error is many times the in-sample one, and expected
    r = dynid.models.tx90()
    n = r.n_joints
    rng = np.random.default_rng(0)
    traj = dynid.FourierTrajectory(
        0.4 * rng.normal(size=(n, 3)), 0.4 * rng.normal(size=(n, 3)), np.zeros(n), 0.5 * np.pi
    )
    log = dynid.simulate_controller_log(
        r, traj, duration=4.0, rate=500.0, noise_tau=SIGMA, key=jax.random.PRNGKey(1)
    )
    s = dynid.preprocess(log, cutoff=10.0, velocity="positions")
    est = dynid.identify(r, s)
    cv = est.cross_validation
    print(cv.summary())
    assert cv.gap == 20  # 2 rate / cutoff at the decimated 100 Hz
    assert not cv.overfit and cv.unstable == (), cv.summary()
    assert cv.mse_ratio <= cv.ratio_limit and cv.fitted_share <= MAX_FITTED_SHARE
    # z_i ~ N(0, 1) for each parameter: the count above the 95 % quantile is binomial(P, 0.05)
    # for independent parameters; allow its 99.9 % quantile
    P = len(cv.names)
    over = int(np.sum(np.asarray(cv.stability) > scipy.stats.norm.isf(0.05)))
    assert over <= scipy.stats.binom.ppf(0.999, P, 0.05), (over, P)
    # each fold's estimate is robocal.lsq's WLS of the fold's training rows (the main estimator)
    _, train = fold_masks([len(s.q)], cv.n_folds, cv.gap)
    t = train[0]
    Phi = identification_regressor(est.setup, s.q[t], s.qd[t], s.qdd[t])
    ref = weighted_least_squares(Phi, s.tau[t]).wls.beta
    np.testing.assert_allclose(cv.fold_parameters[0], ref, rtol=1e-5, atol=1e-7)
    # serialised with the identification, and off with cv_folds=0
    back = Identification.from_json(est.to_json(), r).cross_validation
    assert back == cv
    assert dynid.identify(r, s, cv_folds=0).cross_validation is None


def test_thefold_law_matches_monte_carlo():
    # white OLS, 3 blocks of 40 rows x 2 joints, P = 6 columns of which two live mostly in one
    # block each (heterogeneous blocks), gap 2: the excess D and each parameter's chi-square
    # against their exact law, over N noise draws
    rng = np.random.default_rng(3)
    T, n, P, K, N = 120, 2, 6, 3, 4000
    A = rng.normal(size=(T, n, P))
    A[:40, :, 4] *= 0.1
    A[80:, :, 5] *= 0.1
    labels, train = fold_masks([T], K, 2)
    B = np.einsum("tjp,tjq->pq", A, A)
    law = fold_law(A, np.linalg.inv(B), labels, train)
    X = A.reshape(T * n, P)
    e = rng.normal(size=(T * n, N))
    beta = np.linalg.solve(B, X.T @ e)
    r_in = e - X @ beta
    D = np.zeros(N)
    dev = np.zeros((K, P, N))
    for k in range(K):
        tr, ho = np.repeat(train[k], n), np.repeat(labels == k, n)
        bk = np.linalg.solve(X[tr].T @ X[tr], X[tr].T @ e[tr])
        D += np.sum((X[ho] @ bk - e[ho]) ** 2 - r_in[ho] ** 2, axis=0)
        dev[k] = bk - beta
    lam = law.weights
    mu, sd = lam.sum(), np.sqrt(2 * np.sum(lam**2))
    z = scipy.stats.norm.isf(1e-4)  # two-sided 2e-4 for each check
    assert abs(D.mean() - mu) <= z * D.std() / np.sqrt(N), (D.mean(), mu)
    # the sample sd's own sd is sd sqrt((kurtosis - 1) / 4N), kurtosis at most chi2_1's 15
    assert abs(D.std() / sd - 1) <= z * np.sqrt(3.5 / N), (D.std(), sd)
    lo, hi = scipy.stats.binom.ppf([1e-4, 1 - 1e-4], N, 0.01)
    assert lo <= np.sum(D > weighted_chi2_quantile(lam, 0.99)) <= hi
    for i in range(P):
        idx = np.arange(K) * P + i
        V = law.deviations[np.ix_(idx, idx)]
        stat = np.einsum("kn,kl,ln->n", dev[:, i], np.linalg.pinv(V), dev[:, i])
        assert lo <= np.sum(stat > scipy.stats.chi2.ppf(0.99, K)) <= hi, i


def test_the_saddlepoint_quantile_of_a_weighted_chi_square():
    # equal weights: 2 chi2(m); the saddlepoint's relative error falls at least as 1 / m from
    # about 0.5 % at m = 1 (Kuonen 1999)
    for m in (1, 3, 20, 200):
        for p in (0.95, 0.99):
            q = weighted_chi2_quantile(np.full(m, 2.0), p)
            assert abs(q / (2.0 * scipy.stats.chi2.ppf(p, m)) - 1) < 0.01 / m, (m, p, q)
