"""dynid.identify on simulated TX90 data: exact recovery, honest covariance, physical consistency,
refusals. The truth is the robot's own parameter vector mapped by dynid.base_parameters' K
(checked against Pinocchio in the regressor tests); torques come from
dynid.Robot.inverse_dynamics."""

import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dynid
from dynid.identification.pipeline import identify
from dynid.identification.result import Identification
from dynid.identification.setup import (
    NotExcitedError,
    identification_regressor,
    identification_setup,
)
from dynid.model import physical
from robocal.lsq import least_squares

EPS = 0.01  # Coulomb smoothing of the identification model (rad/s)
T = 400  # samples: pads to one compiled chunk of 512


@pytest.fixture(scope="module")
def tx90():
    robot = dynid.models.tx90()
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    joint = np.stack(
        [
            0.5 + 0.1 * np.arange(n),  # armature (kg m^2)
            2.0 + 0.3 * np.arange(n),  # viscous (N m s / rad)
            3.0 - 0.2 * np.arange(n),  # Coulomb (N m)
            0.1 * np.arange(n) - 0.2,  # offset (N m)
        ],
        1,
    )
    p[10 * n :] = joint.reshape(-1)
    # The CAD flange is a 31 g disc whose pseudo-inertia is nearly singular (eigenvalue 5e-7):
    # mount a 2 kg tool (a 10 x 10 x 20 cm box, centre 12 cm along the flange axis) so that the
    # truth lies well inside the physical set.
    p[50:60] = box_inertial(2.0, 0.1, 0.1, 0.2, [0.0, 0.0, 0.12])
    robot = robot.with_parameters(p)
    setup = identification_setup(robot, eps=EPS)
    return robot, setup, p


def box_inertial(m, a, b, c, com):
    com = np.asarray(com)
    ic = m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    i0 = ic + m * (com @ com * np.eye(3) - np.outer(com, com))
    return np.array([m, *(m * com), i0[0, 0], i0[0, 1], i0[1, 1], i0[0, 2], i0[1, 2], i0[2, 2]])


def torques(robot, p, q, qd, qdd):
    """Rigid body + armature + viscous + offset from the robot, smoothed Coulomb added here."""
    n = robot.n_joints
    pc = p.copy()
    pc[10 * n + 2 :: 4] = 0.0
    fc = p[10 * n + 2 :: 4]
    return np.asarray(robot.with_parameters(pc).inverse_dynamics(q, qd, qdd)) + fc * np.tanh(
        qd / EPS
    )


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.0, 2.0, (T, n))
    qd = rng.normal(size=(T, n))
    qdd = 2.0 * rng.normal(size=(T, n))
    return q, qd, qdd


def true_base(setup, p):
    n = setup.robot.n_joints
    rb = np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])
    beta_rb = np.asarray(setup.K_rb) @ p[rb]
    friction = p[10 * n :].reshape(n, 4)[:, 1:].reshape(-1)  # (fv, fc, fo) per joint
    return np.concatenate([beta_rb, friction])


@pytest.fixture(scope="module")
def noise_free(tx90):
    robot, setup, p = tx90
    q, qd, qdd = states(robot.n_joints)
    tau = torques(robot, p, q, qd, qdd)
    return SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau)


def test_base_regressor_reproduces_the_robot_torques(tx90, noise_free):
    robot, setup, p = tx90
    s = noise_free
    Phi = identification_regressor(setup, s.q, s.qd, s.qdd)
    np.testing.assert_allclose(Phi @ true_base(setup, p), s.tau, atol=1e-9)
    assert Phi.shape[-1] == setup.n_base == len(setup.names)
    assert setup.names[-3:] == tuple(
        f"{robot.joint_names[-1]}.{c}" for c in ("viscous", "coulomb", "offset")
    )


@pytest.mark.parametrize("method", ["ols", "wls"])
def test_least_squares_recover_true_base_parameters_noise_free(tx90, noise_free, method):
    robot, setup, p = tx90
    est = identify(robot, noise_free, method=method, setup=setup)
    truth = true_base(setup, p)
    np.testing.assert_allclose(est.parameters, truth, atol=1e-8 * max(1.0, np.abs(truth).max()))
    assert est.names == setup.names
    assert np.isfinite(est.condition_number) and est.condition_number > 1
    assert est.residual_std.shape == (robot.n_joints,)
    assert np.all(np.asarray(est.residual_std) < 1e-9)
    pred = est.predict(noise_free.q, noise_free.qd, noise_free.qdd)
    np.testing.assert_allclose(pred, noise_free.tau, atol=1e-8)


def test_reported_covariance_matches_the_spread_over_noise_trials(tx90, noise_free):
    # Fixed states, 48 noise draws, vmapped. With the true covariance C, the whitened error
    # e^T C^-1 e is chi^2 with P degrees of freedom: its mean over trials must be ~P (the
    # standard error of the mean is sqrt(2 P / 48), about 0.2 P... for P = 58 about 9 %).
    robot, setup, p = tx90
    s = noise_free
    n = robot.n_joints
    Phi = identification_regressor(setup, s.q, s.qd, s.qdd)
    truth = true_base(setup, p)
    sigma = jnp.asarray(0.05 + 0.1 * np.arange(n))  # unequal per joint: WLS territory
    keys = jax.random.split(jax.random.PRNGKey(3), 48)
    noise = jax.vmap(lambda k: sigma * jax.random.normal(k, (T, n)))(keys)
    taus = jnp.asarray(s.tau) + noise

    ols = jax.vmap(least_squares, in_axes=(None, 0))(Phi, taus)
    w = 1.0 / sigma
    wls = jax.vmap(least_squares, in_axes=(None, 0, None))(Phi, taus, w)
    P = truth.size
    for res in (wls,):
        e = np.asarray(res.beta) - truth
        C = np.asarray(res.covariance[0])
        d2 = np.einsum("ti,ij,tj->t", e, np.linalg.inv(C), e)
        assert abs(d2.mean() / P - 1.0) < 0.2, d2.mean() / P
    # OLS reports sigma^2 (Phi^T Phi)^-1 with a pooled sigma: with unequal joint noise that is
    # not its true covariance, but its trace-scale must still be right within a factor 2.
    e = np.asarray(ols.beta) - truth
    emp = e.T @ e / e.shape[0]
    rep = np.asarray(ols.covariance).mean(0)
    assert 0.5 < np.trace(emp) / np.trace(rep) < 2.0
    # WLS is at least as efficient as OLS (Gauss-Markov), on average over parameters
    ew = np.asarray(wls.beta) - truth
    assert np.mean(ew**2) <= np.mean(e**2)
    # the identify() path reports the same WLS covariance on one trial (weights estimated)
    est = identify(
        robot,
        SimpleNamespace(q=s.q, qd=s.qd, qdd=s.qdd, tau=np.asarray(taus[0])),
        "wls",
        setup=setup,
    )
    ratio = np.diag(est.covariance) / np.diag(np.asarray(wls.covariance[0]))
    assert 0.6 < np.median(ratio) < 1.6
    np.testing.assert_allclose(
        est.relative_std,
        100 * np.sqrt(np.diag(est.covariance)) / np.abs(est.parameters),
        rtol=1e-10,
    )
    np.testing.assert_allclose(est.residual_std, sigma, rtol=0.25)


@pytest.fixture(scope="module")
def physical_fit(tx90, noise_free):
    robot, setup, p = tx90
    s = noise_free
    rng = np.random.default_rng(7)
    noisy = SimpleNamespace(
        q=s.q, qd=s.qd, qdd=s.qdd, tau=s.tau + 0.05 * rng.normal(size=s.tau.shape)
    )
    est = identify(robot, noisy, method="physical", setup=setup)
    wls = identify(robot, noisy, method="wls", setup=setup)
    return noisy, est, wls


def test_physical_estimate_is_consistent_and_fits_like_least_squares(
    tx90, noise_free, physical_fit
):
    robot, setup, p = tx90
    s = noise_free
    n = robot.n_joints
    noisy, est, wls = physical_fit
    assert est.converged, est.n_steps
    pi = np.asarray(est.parameters[: 10 * n]).reshape(n, 10)
    assert np.all(np.asarray(physical.pseudo_inertia_eigenvalues(pi))[:, 0] > 0)
    fr = np.asarray(est.parameters[11 * n :]).reshape(n, 3)
    assert np.all(np.asarray(est.parameters[10 * n : 11 * n]) > 0)  # armature
    assert np.all(fr[:, :2] > 0)  # viscous, Coulomb
    assert est.names == setup.full_names
    # the truth is physical, so the constrained fit is as good as least squares
    r_phys = s.tau - np.asarray(est.predict(s.q, s.qd, s.qdd))
    r_wls = s.tau - np.asarray(wls.predict(s.q, s.qd, s.qdd))
    assert np.linalg.norm(r_phys) < 1.1 * np.linalg.norm(r_wls)
    # and its base parameters agree with WLS within a few reported standard deviations
    z = (np.asarray(est.base_parameters) - np.asarray(wls.parameters)) / np.sqrt(
        np.diag(wls.covariance)
    )
    assert np.max(np.abs(z)) < 5
    # the identified robot reproduces the identified torques: its own inverse dynamics (the
    # recursive Newton-Euler of dynid.batch.inverse_dynamics, not the regressor) gives the torques
    # that the identification predicts, to rounding
    r2 = est.physical_robot()
    tau_robot = np.asarray(dynid.batch.inverse_dynamics(r2, s.q, s.qd, s.qdd))
    tau_est = np.asarray(est.predict(s.q, s.qd, s.qdd))
    np.testing.assert_allclose(tau_robot, tau_est, rtol=0, atol=1e-9 * np.abs(tau_est).max())


def test_json_round_trip(tx90, noise_free):
    robot, setup, p = tx90
    est = identify(robot, noise_free, method="ols", setup=setup)
    back = Identification.from_json(est.to_json(), robot)
    s = noise_free
    np.testing.assert_array_equal(back.parameters, est.parameters)
    np.testing.assert_allclose(
        back.predict(s.q, s.qd, s.qdd), est.predict(s.q, s.qd, s.qdd), atol=1e-12
    )
    assert back.names == est.names and back.method == "ols"
    d = json.loads(est.to_json())
    d["joint_names"][0] = "another_joint"
    with pytest.raises(ValueError, match="joints"):
        Identification.from_json(json.dumps(d), robot)
    with pytest.raises(ValueError, match="not a dynid"):
        Identification.from_json("{}", robot)


def test_unexcited_parameters_are_named(tx90, noise_free):
    robot, setup, p = tx90
    s = noise_free
    q, qd, qdd = (np.array(x) for x in (s.q, s.qd, s.qdd))
    q[:, 5] = 0.3  # the wrist's last joint never moves: its friction and inertia are unseen
    qd[:, 5] = 0.0
    qdd[:, 5] = 0.0
    tau = torques(robot, p, q, qd, qdd)
    with pytest.raises(NotExcitedError) as err:
        identify(robot, SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau), setup=setup)
    msg = str(err.value)
    j6 = robot.joint_names[5]
    assert f"{j6}.viscous" in msg and f"{j6}.coulomb" in msg
    assert isinstance(err.value, ValueError)


def test_bad_input_is_refused(tx90, noise_free):
    robot, setup, p = tx90
    s = noise_free
    bad = np.array(s.tau)
    bad[17, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        identify(robot, SimpleNamespace(q=s.q, qd=s.qd, qdd=s.qdd, tau=bad), setup=setup)
    with pytest.raises(ValueError, match="joint-count mismatch"):
        identify(robot, SimpleNamespace(q=s.q[:, :5], qd=s.qd, qdd=s.qdd, tau=s.tau), setup=setup)
    # a raw JointLog is identified with defaults chosen by cross-validation
    # (dynid.identification.selection),
    # but not with the options that take preprocessed samples; several raw logs are refused
    raw = dynid.JointLog(np.arange(T) * 0.01, s.q, s.tau)
    with pytest.raises(ValueError, match="preprocessed samples"):
        identify(robot, raw, currents=True, setup=setup)
    with pytest.raises(TypeError, match="q, qd, qdd and tau"):
        identify(robot, [raw, raw], setup=setup)
    with pytest.raises(ValueError, match="method"):
        identify(robot, s, method="lasso", setup=setup)
    with pytest.raises(ValueError, match="more samples"):
        short = SimpleNamespace(q=s.q[:5], qd=s.qd[:5], qdd=s.qdd[:5], tau=s.tau[:5])
        identify(robot, short, setup=setup)
    with pytest.raises(ValueError, match="friction terms"):
        identification_setup(robot, friction="viscous+magic")


def test_posterior_samples_are_physical_and_centred_on_the_estimate(tx90, physical_fit):
    from robocal.mcmc import ChainTooShortWarning

    robot, setup, p = tx90
    n = robot.n_joints
    noisy, est, wls = physical_fit
    with pytest.warns(ChainTooShortWarning):  # a deliberately short chain for test time
        post = dynid.identification_posterior(est, noisy, n_samples=6000, burn=50, seed=1)
    assert post.chain_too_short and 0.0 < post.acceptance_fraction < 1.0
    pi = post.parameters[:, : 10 * n].reshape(-1, n, 10)
    # PD by construction (U U^T); eigvalsh of a nearly singular J rounds at ~1e-16 of its scale
    ev = np.asarray(physical.pseudo_inertia_eigenvalues(pi))
    assert np.all(ev[..., 0] > -1e-12 * ev[..., -1])
    assert np.all(post.parameters[:, 10 * n : 11 * n] > 0)
    # well-determined base parameters: posterior mean within 3 Laplace std of the estimate
    sd = np.sqrt(np.diag(np.asarray(est.base_covariance)))
    z = (post.base_mean - np.asarray(est.base_parameters)) / sd
    assert np.median(np.abs(z)) < 1.0
    with pytest.raises(ValueError, match="physical"):
        dynid.identification_posterior(wls, noisy)


def test_the_physical_result_keeps_its_normal_equations_for_the_posterior(tx90, physical_fit):
    # the posterior reads the identification's own normal equations (also through JSON), and
    # builds the same ones from the samples for an identification that lacks them
    from robocal.lsq import normal_equations
    from robocal.mcmc import ChainTooShortWarning

    robot, setup, p = tx90
    noisy, est, wls = physical_fit
    assert wls.normal_equations is None and est.normal_equations is not None
    Phi = identification_regressor(setup, noisy.q, noisy.qd, noisy.qdd, full=True)
    ref = normal_equations(Phi, jnp.asarray(noisy.tau), est.joint_weights)
    for a, b in zip(est.normal_equations, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    back = Identification.from_json(est.to_json(), robot)
    for a, b in zip(back.normal_equations, est.normal_equations, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15)
    bare = Identification.from_json(wls.to_json(), robot)
    assert bare.normal_equations is None
    kw = dict(n_samples=400, burn=10, seed=2)
    with pytest.warns(ChainTooShortWarning):
        kept = dynid.identification_posterior(est, **kw)
        rebuilt = dynid.identification_posterior(_without_normal_equations(est), noisy, **kw)
    np.testing.assert_array_equal(kept.theta, rebuilt.theta)
    with pytest.raises(ValueError, match="identification samples"):
        dynid.identification_posterior(
            est,
            SimpleNamespace(**{k: getattr(noisy, k)[:100] for k in ("q", "qd", "qdd", "tau")}),
            **kw,
        )
    with pytest.raises(ValueError, match="pass the samples"):
        dynid.identification_posterior(_without_normal_equations(est), **kw)


def _without_normal_equations(est):
    import equinox as eqx

    return eqx.tree_at(lambda e: e.normal_equations, est, None, is_leaf=lambda x: x is None)
