"""Identification from logs without time (dynid.identification.quasistatic) on simulated rows with
known truth, the friction state, the per-row differences, and the URDF reader's account of
half-expanded xacro files.

The simulated log: the TX90 (dynid.models.tx90()) moving slowly along a smooth path with two
stretches at rest, positions quantised to 1 urad encoder steps, the torques of its gravity
(its own inertials through the gravity base projection), a Coulomb coefficient on the friction
state and an offset per joint, plus noise. The estimate's error must be consistent with its
covariance: over trials, ``chi2 = d^T C^-1 d`` of the base parameters' error ``d``, each
below the chi-square quantile that 40 trials together exceed with probability 1 % when the
covariance is right (``chi2.ppf(1 - 0.01 / 40, P)``, Bonferroni: a per-trial 0.999 quantile
fails one of 40 correct trials 4 % of the time).
"""

import json

import numpy as np
import pytest
import scipy.stats

import dynid
from dynid.identification.quasistatic import (
    blocked_folds,
    fit_static,
    held_out_predictions,
    residuals_correlated,
)
from dynid.identification.result import Identification
from dynid.identification.setup import (
    NotExcitedError,
    row_differences,
    static_regressor,
    static_setup,
)
from dynid.model.friction import friction_state, motion_threshold, position_resolution

RESOLUTION = 1e-6  # rad, the simulated encoder step
T = 900
TRIALS = 40
FAMILY_LEVEL = 0.01  # probability that a correct covariance fails the per-trial bound
SIGMA = np.array([0.5, 0.8, 0.3, 0.1, 0.08, 0.05])  # N m, per joint
COULOMB = np.array([6.0, 8.0, 4.0, 1.5, 1.0, 0.6])  # N m
OFFSET = np.array([0.5, -1.0, 0.3, 0.1, -0.05, 0.02])  # N m


def _path(robot, seed=1):
    """Slow smooth motion of every joint with two stretches at rest (100 rows each), quantised."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    n = robot.n_joints
    phase, period = rng.uniform(0, 2 * np.pi, n), rng.uniform(250, 500, n)
    u = np.concatenate(
        [np.zeros(100), np.linspace(0, 1, 350), np.ones(100), np.linspace(1, 2, 350)]
    )
    q = 0.5 * (lo + hi) + 0.35 * (hi - lo) * np.sin(2 * np.pi * u[:, None] * T / period + phase)
    return np.round(q / RESOLUTION) * RESOLUTION


@pytest.fixture(scope="module")
def sim():
    robot = dynid.models.tx90()
    q = _path(robot)
    setup = static_setup(robot, q, at_rest="hold")
    Phi = np.asarray(static_regressor(setup, q))
    # the truth: the robot's own inertials through the gravity base projection, then friction
    p_rb = np.concatenate([np.asarray(robot.inertial).reshape(-1), np.asarray(robot.armature)])
    beta = np.concatenate(
        [np.asarray(setup.K_rb) @ p_rb, np.stack([COULOMB, OFFSET], 1).reshape(-1)]
    )
    return robot, q, setup, Phi, beta


def _bound(P: int) -> float:
    return float(scipy.stats.chi2.ppf(1.0 - FAMILY_LEVEL / TRIALS, P))


def _chi2(est, beta):
    d = np.asarray(est.base_parameters) - beta
    return float(d @ np.linalg.solve(np.asarray(est.base_covariance), d))


def test_gravity_base_and_regressor_reproduce_the_gravity_torques(sim):
    robot, q, setup, Phi, beta = sim
    base = dynid.base_parameters(robot, static=True)
    assert base.static and base.count == len(setup.rb_names) == 10
    # only masses and first moments act at rest: no inertia tensor, no rotor inertia
    assert all(nm.split(".")[1] in ("m", "m_cx", "m_cy", "m_cz") for nm in base.names)
    tensors = [nm for nm in robot.parameter_names[: 10 * robot.n_joints] if ".I_" in nm]
    assert set(tensors) <= set(base.unidentifiable)
    g = Phi[..., : base.count] @ beta[: base.count]
    np.testing.assert_allclose(g, np.asarray(robot.gravity(q)), atol=1e-9)
    assert setup.names[base.count :] == tuple(
        f"joint_{j + 1}.{c}" for j in range(6) for c in ("coulomb", "offset")
    )


def test_white_noise_error_consistent_with_covariance(sim):
    """White noise: 40 trials, each ``chi2`` below the bound (module docstring), their mean within
    three of
    its standard deviations ``sqrt(2 P / 40)`` of ``P``; the residuals found uncorrelated (the
    check has level 1 % per trial: 3 or more of 40 trials flagged has probability 0.008)."""
    robot, q, setup, Phi, beta = sim
    P = beta.size
    rng = np.random.default_rng(7)
    chi2, kinds = [], []
    for _ in range(TRIALS):
        tau = Phi @ beta + SIGMA * rng.normal(size=(T, robot.n_joints))
        est = fit_static(setup, Phi, tau)
        chi2.append(_chi2(est, beta))
        kinds.append(est.covariance_kind)
    chi2 = np.array(chi2)
    assert np.all(chi2 < _bound(P)), chi2
    assert abs(chi2.mean() - P) < 3 * np.sqrt(2 * P / TRIALS), chi2.mean()
    assert kinds.count("hac") < 3, kinds


def test_correlated_noise_uses_hac_and_stays_within_bound(sim):
    """Noise correlated over 10 rows (a moving average of white noise): the check finds the
    residuals correlated in every trial and the HAC covariance keeps each trial's chi2 below
    the bound (module docstring); the white covariance would not (its mean chi2 is several times
    ``P``). The HAC's mean chi2 here is about 26 for ``P = 22``: its variance is some 15 % low
    for this correlation, the fitted residuals' downward bias that :mod:`robocal.hac` documents,
    so the mean is not held to ``P``."""
    robot, q, setup, Phi, beta = sim
    P = beta.size
    rng = np.random.default_rng(8)
    width = 10
    chi2_hac, chi2_white = [], []
    for _ in range(TRIALS):
        e = rng.normal(size=(T + width - 1, robot.n_joints))
        kernel = np.ones(width) / np.sqrt(width)
        e = np.stack([np.convolve(e[:, j], kernel, "valid") for j in range(robot.n_joints)], 1)
        tau = Phi @ beta + SIGMA * e
        est = fit_static(setup, Phi, tau)
        assert est.covariance_kind == "hac"
        chi2_hac.append(_chi2(est, beta))
        chi2_white.append(_chi2(fit_static(setup, Phi, tau, covariance="white"), beta))
    bound = _bound(P)
    assert np.all(np.array(chi2_hac) < bound), chi2_hac
    assert np.mean(chi2_white) > bound


def test_identify_static_predicts_round_trips_and_refuses(sim):
    robot, q, setup, Phi, beta = sim
    tau = Phi @ beta + SIGMA * np.random.default_rng(3).normal(size=(T, robot.n_joints))
    est = dynid.identify_static(robot, q, tau, at_rest="hold")
    assert isinstance(est, Identification) and est.names == setup.names
    assert est.setup.static == setup.static
    np.testing.assert_allclose(est.predict(q), Phi @ np.asarray(est.base_parameters), atol=1e-9)
    assert np.all(np.isfinite(est.predict_std(q)))
    back = Identification.from_json(est.to_json(), robot)
    assert back.setup.static == est.setup.static
    np.testing.assert_allclose(back.predict(q), est.predict(q), atol=1e-9)
    assert json.loads(est.to_json())["static"]["at_rest"] == "hold"
    with pytest.raises(ValueError, match="positions alone"):
        est.predict(q, np.zeros_like(q), np.zeros_like(q))
    samples = dynid.preprocess(dynid.JointLog(np.arange(T) * 0.01, q, tau))
    with pytest.raises(ValueError, match="identify_static"):
        dynid.identify(robot, samples, setup=setup)
    with pytest.raises(ValueError, match="method"):
        dynid.identify_static(robot, q, tau, method="physical")


def test_a_joint_that_never_moves_has_no_coulomb_coefficient(sim):
    robot, q, setup, Phi, beta = sim
    # joint 1 turns about the vertical: holding it still changes no gravity torque
    q = q.copy()
    q[:, 0] = 0.2
    tau = np.asarray(robot.gravity(q)) + 0.1 * np.random.default_rng(4).normal(size=q.shape)
    assert np.isinf(position_resolution(q)[0])
    with pytest.raises(NotExcitedError, match="joint_1.coulomb"):
        dynid.identify_static(robot, q, tau)
    est = dynid.identify_static(robot, q, tau, coulomb=False)
    assert not any(nm.endswith(".coulomb") for nm in est.names)


def test_held_out_blocks_never_fit_their_own_rows(sim):
    robot, q, setup, Phi, beta = sim
    for rows, block in blocked_folds(T, 5, 20):
        lo, hi = block.start, block.stop
        assert not np.any((rows >= lo - 20) & (rows < hi + 20))
    tau = Phi @ beta  # noise-free: every block predicted exactly from the others
    h = held_out_predictions(robot, q, tau, gap=20, at_rest="hold")
    np.testing.assert_allclose(h.predicted, tau, atol=1e-8)
    assert h.gap == 20 and sorted(set(h.fold)) == [0, 1, 2, 3, 4]


def test_friction_state_rules():
    thr = 1e-4
    # joint 1: +, +, dither, dither, -, then Dahl steps; joint 2 never moves
    steps = np.array([0.0, 1e-3, 1e-3, 5e-5, -5e-5, -1e-3, -1e-3])
    q = np.stack([np.cumsum(steps), np.zeros(7)], 1)
    np.testing.assert_array_equal(friction_state(q, thr)[:, 0], [0, 1, 1, 0, 0, -1, -1])
    np.testing.assert_array_equal(friction_state(q, thr, "hold")[:, 0], [0, 1, 1, 1, 1, -1, -1])
    assert not friction_state(q, thr, "hold")[:, 1].any()
    # Dahl, exact over each step: s = sign + (s_prev - sign) exp(-|dq| / x0)
    x0 = 1e-3
    s = friction_state(q, thr, "hold", presliding=x0)[:, 0]
    e = np.exp(-1.0)
    expect = [0.0, 1 - e]
    expect.append(1 + (expect[-1] - 1) * e)
    expect += [expect[-1]] * 2  # held at rest
    expect.append(-1 + (expect[-1] + 1) * e)
    expect.append(-1 + (expect[-1] + 1) * e)
    np.testing.assert_allclose(s, expect, atol=1e-12)
    with pytest.raises(ValueError, match="at_rest"):
        friction_state(q, thr, "keep")


def test_position_resolution_and_threshold():
    q = np.round(np.cumsum(np.full((50, 2), 3.3e-6), axis=0) / 1e-6) * 1e-6
    q[:, 1] = 0.0
    res = position_resolution(q)
    np.testing.assert_allclose(res[0], 3e-6, rtol=1e-6)  # steps of 3 or 4 encoder counts
    assert np.isinf(res[1])
    np.testing.assert_allclose(motion_threshold(q)[0], 100 * res[0])


def test_row_differences_exact_on_a_quadratic_and_the_inertia_column():
    """On ``q(t) = q0 + b t + c t^2`` the central differences are exact, ``v = qd dt``,
    ``a = qdd dt^2``, so the ``inertia.kappa`` column divided by ``dt^2`` is the nominal
    model's inertial and Coriolis torque ``tau(q, qd, qdd) - g(q)`` to rounding."""
    robot = dynid.models.tx90().without_friction()
    dt = 0.01
    t = np.arange(60) * dt
    rng = np.random.default_rng(5)
    b, c = rng.normal(0, 0.3, 6), rng.normal(0, 0.5, 6)
    q = 0.1 + b * t[:, None] + c * t[:, None] ** 2
    v, a = row_differences(q)
    np.testing.assert_allclose(v[1:-1], (b + 2 * c * t[1:-1, None]) * dt, atol=1e-14)
    np.testing.assert_allclose(a, np.broadcast_to(2 * c * dt**2, a.shape), atol=1e-14)
    setup = static_setup(robot, q, inertia=True, threshold=1e-9)
    k = setup.names.index("inertia.kappa")
    column = np.asarray(static_regressor(setup, q))[..., k]
    qd, qdd = b + 2 * c * t[:, None], np.broadcast_to(2 * c, q.shape)
    inertial = np.asarray(robot.inverse_dynamics(q, qd, qdd)) - np.asarray(robot.gravity(q))
    np.testing.assert_allclose((column / dt**2)[1:-1], inertial[1:-1], atol=1e-9)


def test_residual_correlation_check():
    rng = np.random.default_rng(6)
    white = rng.normal(size=(2000, 3))
    assert not residuals_correlated(white)
    ar = np.zeros_like(white)
    for t in range(1, 2000):
        ar[t] = 0.3 * ar[t - 1] + white[t]
    assert residuals_correlated(ar)


# --------------------------------------------------------------------------------------------
# Half-expanded xacro files (dynid.model.urdf)

_XACRO = 'xmlns:xacro="http://www.ros.org/wiki/xacro"'


def _urdf(mass="1.0", xyz="0 0 0.1", extra="", ns=_XACRO, joint="$(arg robot_name)_joint"):
    return f"""<?xml version="1.0"?>
<robot name="t" {ns}>
  <link name="world"/>
  <link name="l1">
    <inertial><mass value="{mass}"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="{joint}" type="revolute">
    <origin xyz="{xyz}"/><parent link="world"/><child link="l1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  {extra}
</robot>"""


def test_half_expanded_names_and_declarations_are_read():
    decl = '<xacro:property name="d1" value="0.1"/><xacro:arg name="robot_name" default="lbr"/>'
    robot = dynid.robot_from_urdf(_urdf(extra=decl))
    assert robot.joint_names == ("$(arg robot_name)_joint",)


@pytest.mark.parametrize(
    "kwargs, what",
    [
        (dict(mass="${m1}"), "<mass value='${m1}'> is an unexpanded xacro substitution"),
        (dict(xyz="0 0 ${d1}"), "<origin xyz='0 0 ${d1}'> is an unexpanded xacro"),
        (dict(extra='<xacro:include filename="arm.xacro"/>'), "unexpanded xacro elements"),
        (dict(extra='<xacro:arm prefix="a"/>', ns=""), "a xacro file rather than URDF"),
    ],
)
def test_unexpanded_xacro_is_refused_naming_it(kwargs, what):
    with pytest.raises(ValueError, match="xacro robot.urdf.xacro > robot.urdf") as err:
        dynid.robot_from_urdf(_urdf(**kwargs))
    assert what in str(err.value)
