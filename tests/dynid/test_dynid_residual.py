"""dynid.HighOrderResidual: a high-order neural residual beside the rigid body (Kosmatopoulos et
al. 1995), on simulated TX90 data with a model error the rigid body cannot express.

Truth: dynid.models.tx90() with armature, viscous, smoothed Coulomb and offsets (as in
test_dynid_identify), plus a model error per joint: position-dependent friction
``a_j (1 + sin(q_j) / 2) tanh(qd_j / 0.2)``, a Stribeck bump ``exp(-(qd_j / 0.3)^2)`` times the
direction, and a saturating cable/spring torque ``tanh(2 (q_j - 0.3))`` (N m). States are drawn
independently per sample (they cover the residual's inputs, which one periodic trajectory does
not: a residual learnt on one path says nothing off it); the held-out set is another draw.
"""

import json
import warnings
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from scipy.stats import binom, chi2

import dynid
from dynid.identification.result import Identification
from dynid.identification.setup import identification_setup

EPS = 0.01  # Coulomb smoothing of the identification model (rad/s)
SIGMA = 0.1  # torque noise (N m)
T = 600  # identification samples (pads to one compiled regressor chunk)


def box_inertial(m, a, b, c, com):
    com = np.asarray(com)
    ic = m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    i0 = ic + m * (com @ com * np.eye(3) - np.outer(com, com))
    return np.array([m, *(m * com), i0[0, 0], i0[0, 1], i0[1, 1], i0[0, 2], i0[1, 2], i0[2, 2]])


@pytest.fixture(scope="module")
def tx90():
    robot = dynid.models.tx90()
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    joint = np.stack(
        [0.5 + 0.1 * np.arange(n), 2.0 + 0.3 * np.arange(n), 3.0 - 0.2 * np.arange(n),
         0.1 * np.arange(n) - 0.2],
        1,
    )  # fmt: skip
    p[10 * n :] = joint.reshape(-1)
    p[50:60] = box_inertial(2.0, 0.1, 0.1, 0.2, [0.0, 0.0, 0.12])  # a 2 kg tool
    robot = robot.with_parameters(p)
    setup = identification_setup(robot, eps=EPS)
    rb = np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])
    truth_rb = np.asarray(setup.K_rb) @ p[rb]  # rigid-body (inertial + armature) base parameters
    return SimpleNamespace(robot=robot, setup=setup, p=p, truth_rb=truth_rb)


def model_error(q, qd):
    n = q.shape[1]
    a = 0.3 * (1.5 + 0.2 * np.arange(n))
    return (
        a * (1 + 0.5 * np.sin(q)) * np.tanh(qd / 0.2)
        + 0.8 * np.exp(-((qd / 0.3) ** 2)) * np.tanh(qd / 0.02)
        + np.tanh(2 * (q - 0.3))
    )


def draw(tx90, T, seed, error=True):
    robot, p = tx90.robot, tx90.p
    n = robot.n_joints
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, (T, n))
    qd = 0.7 * rng.normal(size=(T, n))
    qdd = 2.0 * rng.normal(size=(T, n))
    pc = p.copy()
    pc[10 * n + 2 :: 4] = 0.0  # smoothed Coulomb added below, as the identification models it
    tau = np.asarray(robot.with_parameters(pc).inverse_dynamics(q, qd, qdd))
    tau = tau + p[10 * n + 2 :: 4] * np.tanh(qd / EPS)
    if error:
        tau = tau + model_error(q, qd)
    return SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau + SIGMA * rng.normal(size=(T, n)))


@pytest.fixture(scope="module")
def fits(tx90):
    train, test = draw(tx90, T, 1), draw(tx90, T, 2)
    rigid = dynid.identify(tx90.robot, train, setup=tx90.setup)
    with warnings.catch_warnings():
        warnings.simplefilter("error", dynid.ResidualNotHelpfulWarning)
        gray = dynid.identify(
            tx90.robot, train, setup=tx90.setup, residual=dynid.HighOrderResidual(order=2)
        )
    return SimpleNamespace(train=train, test=test, rigid=rigid, gray=gray)


def rb_distance(est, tx90):
    """Squared Mahalanobis distance of the rigid-body base parameters from the truth, in the
    estimate's own (marginal) covariance: chi^2 with ``len(rb_names)`` degrees of freedom for an
    unbiased estimate with an honest covariance."""
    k = len(tx90.setup.rb_names)
    d = np.asarray(est.base_parameters)[:k] - tx90.truth_rb
    C = np.asarray(est.base_covariance)[:k, :k]
    return float(d @ np.linalg.solve(C, d))


def test_residual_recovers_the_model_error_and_unbiases_the_rigid_body(tx90, fits):
    f = fits.gray.residual
    assert fits.gray.uses_residual and f.helps
    assert f.cv_improvement > 0.5 and f.held_in_improvement >= f.cv_improvement - 0.05
    assert f.log_bayes_factor > 0 and 0 < f.dof < f.weights.size
    s = fits.test
    e_rigid = dynid.relative_error(fits.rigid.predict(s.q, s.qd, s.qdd), s.tau)
    e_gray = dynid.relative_error(fits.gray.predict(s.q, s.qd, s.qdd), s.tau)
    assert e_gray < 0.5 * e_rigid, (e_gray, e_rigid)
    # the model error biases the rigid-only fit far beyond its std; jointly with the residual the
    # rigid-body base parameters lie within the 99.9 % chi^2 quantile of their posterior (the
    # friction coefficients share directions with the friction-like error: not tested)
    bound = chi2.ppf(0.999, len(tx90.setup.rb_names))
    assert rb_distance(fits.rigid, tx90) > 10 * bound
    assert rb_distance(fits.gray, tx90) < bound, (rb_distance(fits.gray, tx90), bound)
    # the estimate's base block is the joint posterior's marginal
    P = tx90.setup.n_base
    np.testing.assert_array_equal(fits.gray.base_covariance, f.covariance[:P, :P])


def test_gcv_chooses_a_prior_like_the_evidence(tx90, fits):
    gcv = dynid.identify(
        tx90.robot, fits.train, setup=tx90.setup, residual=dynid.HighOrderResidual(prior="gcv")
    )
    lam_e, lam_g = fits.gray.residual.ridge, gcv.residual.ridge
    assert 0.1 < lam_g / lam_e < 10, (lam_e, lam_g)
    assert gcv.residual.helps


def test_without_model_error_the_guard_keeps_the_rigid_body(tx90):
    train = draw(tx90, T, 3, error=False)
    rigid = dynid.identify(tx90.robot, train, setup=tx90.setup)
    with pytest.warns(dynid.ResidualNotHelpfulWarning, match="rigid-body estimate is kept"):
        est = dynid.identify(
            tx90.robot, train, setup=tx90.setup, residual=dynid.HighOrderResidual()
        )
    assert est.residual is not None and not est.residual.helps and not est.uses_residual
    assert est.residual.cv_improvement <= est.residual.model.min_improvement
    np.testing.assert_array_equal(est.base_parameters, rigid.base_parameters)
    np.testing.assert_array_equal(est.base_covariance, rigid.base_covariance)
    np.testing.assert_array_equal(est.residual_std, rigid.residual_std)
    s = draw(tx90, 50, 4, error=False)
    np.testing.assert_array_equal(est.predict(s.q, s.qd, s.qdd), rigid.predict(s.q, s.qd, s.qdd))


def test_predictive_interval_covers_95_percent_of_held_out_torques(fits):
    # N = T x n held-out torques with independent noise. If the 95 % interval is calibrated the
    # number inside is Binomial(N, 0.95) (the small parameter and weight error is shared between
    # samples, which the binomial ignores: its variance is ~6 % of the predictive one here); the
    # test accepts the central 99.9 % of that distribution, [binom.ppf(5e-4), binom.ppf(1-5e-4)]
    # (N = 3600: about 0.95 +- 0.012).
    s = fits.test
    pred = np.asarray(fits.gray.predict(s.q, s.qd, s.qdd))
    sd = np.asarray(fits.gray.predict_std(s.q, s.qd, s.qdd))
    assert sd.shape == s.tau.shape and np.all(sd > fits.gray.residual.noise_std * 0.999)
    inside = int(np.sum(np.abs(s.tau - pred) <= 1.959964 * sd))
    N = s.tau.size
    lo, hi = binom.ppf(5e-4, N, 0.95), binom.ppf(1 - 5e-4, N, 0.95)
    assert lo <= inside <= hi, (inside / N, lo / N, hi / N)
    # the rigid-only interval is not calibrated on this data: the unmodelled error is structured
    r = np.asarray(fits.rigid.predict(s.q, s.qd, s.qdd))
    rsd = np.asarray(fits.rigid.predict_std(s.q, s.qd, s.qdd))
    assert not lo <= int(np.sum(np.abs(s.tau - r) <= 1.959964 * rsd)) <= hi
    one = np.asarray(fits.gray.predict_std(s.q[0], s.qd[0], s.qdd[0]))
    np.testing.assert_allclose(one, sd[0], rtol=1e-12)


def test_json_round_trip(tx90, fits):
    est = fits.gray
    back = Identification.from_json(est.to_json(), tx90.robot)
    s = fits.test
    assert back.uses_residual and back.residual.model == est.residual.model
    np.testing.assert_allclose(
        back.predict(s.q, s.qd, s.qdd), est.predict(s.q, s.qd, s.qdd), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(
        back.predict_std(s.q, s.qd, s.qdd), est.predict_std(s.q, s.qd, s.qdd), rtol=1e-10
    )
    assert back.residual.cv_improvement == est.residual.cv_improvement
    d = json.loads(est.to_json())
    d["residual"]["model"]["kind"] = "GaussianProcess"
    with pytest.raises(ValueError, match="unknown residual model"):
        Identification.from_json(json.dumps(d), tx90.robot)


def test_online_law_learns_the_residual_over_a_stream(tx90, fits):
    # start from the rigid-only base parameters with zero residual weights, stream fresh samples
    import equinox as eqx

    state = dynid.online_residual(fits.gray, gain=0.5, start="zero")
    state = eqx.tree_at(lambda s: s.beta, state, fits.rigid.base_parameters)
    stream = draw(tx90, 1500, 5)
    errors = []
    for k in range(stream.q.shape[0]):
        state, e = dynid.online_step(state, stream.q[k], stream.qd[k], stream.qdd[k], stream.tau[k])
        if k == 0:
            cache = dynid.online_step._cache_size()
        errors.append(np.asarray(e))
    assert dynid.online_step._cache_size() == cache  # one compilation serves the whole stream
    rms = np.sqrt(np.mean(np.square(errors), axis=1))
    first, last = rms[:200].mean(), rms[-200:].mean()
    assert last < 0.75 * first, (first, last)
    s = fits.test
    e_online = dynid.relative_error(state.predict(s.q, s.qd, s.qdd), s.tau)
    e_rigid = dynid.relative_error(fits.rigid.predict(s.q, s.qd, s.qdd), s.tau)
    assert e_online < 0.5 * e_rigid, (e_online, e_rigid)
    # a new gain is an array leaf: no recompilation
    state = eqx.tree_at(lambda s: s.gain, state, jax.numpy.asarray(0.1, state.gain.dtype))
    dynid.online_step(state, stream.q[0], stream.qd[0], stream.qdd[0], stream.tau[0])
    assert dynid.online_step._cache_size() == cache


def test_bad_configurations_are_refused(tx90, fits):
    with pytest.raises(ValueError, match="order"):
        dynid.HighOrderResidual(order=0)
    with pytest.raises(ValueError, match="prior"):
        dynid.HighOrderResidual(prior="aic")
    with pytest.raises(ValueError, match="inputs"):
        dynid.HighOrderResidual(inputs="everything")
    with pytest.raises(TypeError, match="HighOrderResidual"):
        dynid.identify(tx90.robot, fits.train, setup=tx90.setup, residual="hon")
    with pytest.raises(ValueError, match="ols' or 'wls"):
        dynid.identify(
            tx90.robot, fits.train, method="physical", setup=tx90.setup,
            residual=dynid.HighOrderResidual(),
        )  # fmt: skip
    with pytest.raises(ValueError, match="has no residual"):
        dynid.online_residual(fits.rigid)
    small = SimpleNamespace(**{k: getattr(fits.train, k)[:40] for k in ("q", "qd", "qdd", "tau")})
    with pytest.raises(ValueError, match="smaller residual"):
        dynid.identify(
            tx90.robot, small, setup=tx90.setup, residual=dynid.HighOrderResidual(inputs="state")
        )
