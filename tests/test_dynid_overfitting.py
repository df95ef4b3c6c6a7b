"""dynid.identify's overfitting verdict (dynid.overfitting): blocked cross-validation on simulated
TX90 torques. A short log identified with a friction term too many (Stribeck) overfits; a long
log with the true model does not, and its per-parameter stability statistics follow their null
law. The robot, its torques and the noise are test_dynid_identify's."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.stats
from test_dynid_identify import EPS, box_inertial, torques

import dynid
from dynid.identification import Identification
from dynid.lsq import weighted_least_squares
from dynid.overfitting import fold_masks
from dynid.problem import identification_regressor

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
    # term): a fold keeps 96 rows, barely more than the parameters
    s = samples(robot, 20, seed=0)
    est = dynid.identify(robot[0], s, friction="viscous+coulomb+stribeck", eps=EPS)
    cv = est.cross_validation
    assert cv.overfit and cv.gap_significant, cv.summary()
    assert cv.mse_ratio > cv.ratio_limit > cv.expected_ratio > 1.0
    assert np.all(cv.rms_ratio > 1.0)
    assert len(cv.unstable) > 0 and set(cv.unstable) <= set(est.base_names)
    assert cv.summary().startswith("OVERFIT")
    print(cv.summary())


def test_a_long_log_with_the_true_model_does_not_overfit(robot):
    r, _ = robot
    s = samples(robot, 400, seed=1)
    est = dynid.identify(r, s, eps=EPS)
    cv = est.cross_validation
    print(cv.summary())
    assert not cv.overfit and cv.unstable == (), cv.summary()
    assert cv.expected_ratio <= cv.ratio_limit and cv.mse_ratio <= cv.ratio_limit
    # white noise: the in-sample RMS is the noise less the fitted share, the held-out one more
    assert np.all(np.asarray(cv.in_sample_rms) < SIGMA * 1.1)
    assert np.all(cv.rms_ratio > 1.0)
    # z_i^2 ~ chi2(K - 1) / (K - 1) for each parameter: the count above the 95 % quantile is
    # binomial(P, 0.05) for independent parameters; allow its 99.9 % quantile
    K, P = cv.n_folds, len(cv.names)
    z2 = np.asarray(cv.stability) ** 2
    over = int(np.sum(z2 > scipy.stats.chi2.ppf(0.95, K - 1) / (K - 1)))
    assert over <= scipy.stats.binom.ppf(0.999, P, 0.05), (over, P)
    # each fold's estimate is dynid.lsq's WLS of the fold's training rows (the main estimator)
    _, train = fold_masks([len(s.q)], K)
    Phi = identification_regressor(est.setup, s.q[train[0]], s.qd[train[0]], s.qdd[train[0]])
    ref = weighted_least_squares(Phi, s.tau[train[0]]).wls.beta
    np.testing.assert_allclose(cv.fold_parameters[0], ref, rtol=1e-7, atol=1e-9)
    # serialised with the identification, and off with cv_folds=0
    back = Identification.from_json(est.to_json(), r).cross_validation
    assert back == cv
    assert dynid.identify(r, s, eps=EPS, cv_folds=0).cross_validation is None
