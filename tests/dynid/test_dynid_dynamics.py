"""Dynamics of dynid.Robot against Pinocchio on the same URDFs (float64, 1e-9 N m).

Every jitted function is called with the same batch shape (N_STATES samples) so that each robot
compiles it once.
"""

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dynid
from dynid.dynamics import batched as dynamics
from dynid.model.urdf import robot_to_urdf

pin = pytest.importorskip("pinocchio")

N_STATES = 8
TOL = 1e-9


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(N_STATES, n))
    qd = rng.normal(size=(N_STATES, n)) * 2.0
    qdd = rng.normal(size=(N_STATES, n)) * 5.0
    return q, qd, qdd


@pytest.fixture(scope="module", params=["ur5_robot.urdf", "panda()", "tx90()"])
def case(request):
    """(dynid robot, pinocchio model) on the same description, none of them recorded data:
    ``ur5_robot.urdf``, a URDF written by others (example-robot-data's UR5) read as it is by
    both; ``panda()``: the Panda of example-robot-data, the shared Panda URDF's text
    (``dynid.models.panda_urdf``); ``tx90()``: the shipped model, given to Pinocchio through
    dynid's URDF export."""
    if request.param == "tx90()":
        robot = dynid.models.tx90()
        return robot, pin.buildModelFromXML(robot_to_urdf(robot))
    if request.param == "panda()":
        text = request.getfixturevalue("panda_urdf")
        return dynid.models.panda(), pin.buildModelFromXML(text)
    urdf = request.getfixturevalue("ur5_urdf_path")
    return dynid.robot_from_urdf(urdf), pin.buildModelFromUrdf(str(urdf))


def _pin_rnea(model, q, qd, qdd):
    data = model.createData()
    return np.stack([pin.rnea(model, data, q[k], qd[k], qdd[k]).copy() for k in range(len(q))])


def test_regressor_times_parameters_equals_rnea_and_pinocchio(case):
    robot, model = case
    q, qd, qdd = _states(robot.n_joints)
    W = np.asarray(robot.regressor(q, qd, qdd))
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd))
    assert W.shape == (N_STATES, robot.n_joints, 14 * robot.n_joints)
    np.testing.assert_allclose(W @ np.asarray(robot.parameters), tau, rtol=0, atol=TOL)
    # pin.rnea has no friction: URDF <dynamics damping> is our viscous term
    tau_pin = _pin_rnea(model, q, qd, qdd) + np.asarray(robot.viscous) * qd
    np.testing.assert_allclose(tau, tau_pin, rtol=0, atol=TOL)


def test_inertial_parameters_and_columns_match_pinocchio(case):
    robot, model = case
    n = robot.n_joints
    pin_params = np.concatenate(
        [model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)]
    )
    np.testing.assert_allclose(np.asarray(robot.parameters[: 10 * n]), pin_params, atol=1e-12)
    q, qd, qdd = _states(n, seed=1)
    W = np.asarray(robot.regressor(q, qd, qdd))
    data = model.createData()
    for k in range(N_STATES):
        Wp = pin.computeJointTorqueRegressor(model, data, q[k], qd[k], qdd[k])
        # same column order (Pinocchio's dynamic parameters), no reordering needed
        np.testing.assert_allclose(W[k, :, : 10 * n], Wp, rtol=0, atol=TOL)


def test_armature_and_friction_columns(case):
    """Random joint terms: W p equals inverse dynamics; armature also against pin.armature."""
    robot, model = case
    n = robot.n_joints
    rng = np.random.default_rng(2)
    joint = rng.uniform(0.1, 1.0, size=(n, 4))
    p = np.concatenate([np.asarray(robot.inertial).ravel(), joint.ravel()])
    r2 = robot.with_parameters(p)
    q, qd, qdd = _states(n, seed=3)
    tau = np.asarray(r2.inverse_dynamics(q, qd, qdd))
    np.testing.assert_allclose(np.asarray(r2.regressor(q, qd, qdd)) @ p, tau, atol=TOL)
    m2 = model.copy()
    m2.armature = joint[:, 0]
    tau_pin = _pin_rnea(m2, q, qd, qdd)
    expected = tau_pin + joint[:, 1] * qd + joint[:, 2] * np.sign(qd) + joint[:, 3]
    np.testing.assert_allclose(tau, expected, rtol=0, atol=TOL)


def test_mass_matrix_gravity_coriolis_forward_dynamics(case):
    robot, model = case
    n = robot.n_joints
    q, qd, qdd = _states(n, seed=4)
    data = model.createData()
    M = np.asarray(robot.mass_matrix(q))
    g = np.asarray(robot.gravity(q))
    c = np.asarray(robot.coriolis(q, qd))
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd))
    qdd_fd = np.asarray(robot.forward_dynamics(q, qd, tau))
    for k in range(N_STATES):
        Mp = pin.crba(model, data, q[k])
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        np.testing.assert_allclose(M[k], Mp, atol=TOL)
        np.testing.assert_allclose(g[k], pin.computeGeneralizedGravity(model, data, q[k]), atol=TOL)
        nle = pin.nonLinearEffects(model, data, q[k], qd[k])
        np.testing.assert_allclose(c[k], nle - g[k], atol=TOL)
        # pin.aba on the rigid-body torque (our tau minus the viscous term pin does not model)
        tau_rb = tau[k] - np.asarray(robot.viscous) * qd[k]
        np.testing.assert_allclose(pin.aba(model, data, q[k], qd[k], tau_rb), qdd[k], atol=1e-8)
    np.testing.assert_allclose(qdd_fd, qdd, atol=1e-8)


def test_coriolis_matrix_matches_pinocchio():
    """Christoffel-symbol C(q, qd) against pin.computeCoriolisMatrix, on a spatial 3-joint arm
    (a small model keeps the compile of the nested derivatives short) exported to URDF."""
    rng = np.random.default_rng(5)
    inertials = [
        {
            "mass": 1.0 + k,
            "com": rng.normal(size=3) * 0.1,
            "inertia_com": np.diag([0.02, 0.03, 0.04]),
        }
        for k in range(3)
    ]
    robot = dynid.robot_from_dh(
        [[0, 0.3, 0.1, np.pi / 2], [0.2, 0, 0.4, 0], [0, 0.05, 0.3, -np.pi / 2]],
        inertials=inertials,
        joint_types="RRP",
        lower=[-np.pi] * 3,  # bounded: exported as revolute (continuous would give pin nq = 2)
        upper=[np.pi] * 3,
    )
    model = pin.buildModelFromXML(robot_to_urdf(robot))
    data = model.createData()
    q, qd, _ = _states(3, seed=5)
    C = np.asarray(robot.coriolis(q, qd, matrix=True))
    for k in range(N_STATES):
        Cp = pin.computeCoriolisMatrix(model, data, q[k], qd[k])
        np.testing.assert_allclose(C[k], Cp, atol=TOL)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", C, qd), robot.coriolis(q, qd), atol=TOL)
    # Christoffel form: M_dot - 2 C is skew-symmetric (M_dot by central differences along qd)
    h = 1e-6
    Mdot = (
        np.asarray(robot.mass_matrix(q + h * qd)) - np.asarray(robot.mass_matrix(q - h * qd))
    ) / (2 * h)
    S = Mdot - 2 * C
    np.testing.assert_allclose(S, -np.swapaxes(S, 1, 2), atol=1e-6)


@pytest.fixture(scope="module")
def tx90():
    return dynid.models.tx90()


@settings(max_examples=10, deadline=None)
@given(
    q=hnp.arrays(np.float64, (N_STATES, 6), elements=st.floats(-np.pi, np.pi)),
    qd=hnp.arrays(np.float64, (N_STATES, 6), elements=st.floats(-5, 5)),
)
def test_mass_matrix_spd_and_power_balance(tx90, q, qd):
    """M symmetric positive definite; with no friction, d/dt (qd^T M qd / 2) = qd^T (tau - g)."""
    M = np.asarray(tx90.mass_matrix(q))
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M)[:, 0] > 0)
    rng = np.random.default_rng(0)
    qdd = rng.normal(size=q.shape)
    tau = np.asarray(tx90.inverse_dynamics(q, qd, qdd))
    g = np.asarray(tx90.gravity(q))
    # M_dot qd from the Coriolis vector identity: qd^T c = qd^T M_dot qd / 2 (passivity)
    c = np.asarray(tx90.coriolis(q, qd))
    h = 1e-6
    Mp = np.asarray(tx90.mass_matrix(q + h * qd))
    Mm = np.asarray(tx90.mass_matrix(q - h * qd))
    Mdot = (Mp - Mm) / (2 * h)
    lhs = np.einsum("ni,nij,nj->n", qd, M, qdd) + 0.5 * np.einsum("ni,nij,nj->n", qd, Mdot, qd)
    rhs = np.einsum("ni,ni->n", qd, tau - g)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-6, atol=1e-6 * (1 + np.abs(rhs).max()))
    np.testing.assert_allclose(
        np.einsum("ni,ni->n", qd, c),
        0.5 * np.einsum("ni,nij,nj->n", qd, Mdot, qd),
        rtol=1e-6,
        atol=1e-6 * (1 + np.abs(c).max()),
    )


def test_normal_equations_match_stacked_regressor(tx90):
    q, qd, qdd = _states(6, seed=6)
    tau = np.asarray(tx90.inverse_dynamics(q, qd, qdd))
    ne = dynid.batch.regressor_normal_equations(
        tx90, q, qd, qdd, tau, chunk=3
    )  # two concurrent parts of one chunk each (dynid.dynamics.batched.NE_PARTS_CPU)
    W = np.asarray(tx90.regressor(q, qd, qdd)).reshape(-1, 84)
    np.testing.assert_allclose(ne.WtW, W.T @ W, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ne.Wty, W.T @ tau.ravel(), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ne.yty, tau.ravel() @ tau.ravel(), rtol=1e-12)
    assert int(ne.n_rows) == tau.size


def test_jit_functions_take_the_robot_as_pytree(tx90):
    """New parameter values reuse the compiled function (no retrace)."""
    q, qd, qdd = _states(6)
    dynamics.inverse_dynamics(tx90, q, qd, qdd)
    before = dynamics.inverse_dynamics._cache_size()
    dynamics.inverse_dynamics(tx90.with_parameters(2 * tx90.parameters), q, qd, qdd)
    assert dynamics.inverse_dynamics._cache_size() == before


# SymPyBotics' golden PUMA 560 test (cdsousa/SymPyBotics, sympybotics/tests/test_results.py,
# test_puma_dh_num_geo_kin_dyn): a state and the values of Corke's Robotics Toolbox (rne,
# gravload, fkine, jacob0) for the standard-DH PUMA with Corke's link parameters and no friction
# or motor inertia.
PUMA_Q = [0.7504516826728697, 0.8395156106908136, 0.16851233582594916, 0.3849629637427072,
          0.5252993946810777, 0.6701207256444748]  # fmt: skip
PUMA_QD = [0.24721855939629367, 0.9805915670454258, 0.9895299755642817, 0.7861135739668947,
           0.273842245476577, 0.17182358900767503]  # fmt: skip
PUMA_QDD = [0.707405815485141, 0.25295715193420953, 0.9763909835998361, 0.8412822676113918,
            0.4867768296473465, 0.11480270540937143]  # fmt: skip
PUMA_TAU = [0.986185688341252, 16.1055550633721, -6.54839494827661, 0.00626452648190803,
            -0.0208972707132494, 5.59805923645945e-5]  # fmt: skip
PUMA_G = [1.0295354054077e-15, 16.8135891283022, -7.29033633567802, 0.00449992182015992,
          -0.026719893613902, 0.0]  # fmt: skip
PUMA_C = [-0.240237883763956, -1.0843848843681, 0.365583586254475, -0.000123404998742911,
          0.00359951257553373, 1.1075729558421e-5]  # fmt: skip
PUMA_M_DIAG = [2.05591694561963, 2.00048563124708, 0.361368447500762, 0.00169083802882858,
               0.00064216, 4.0e-5]  # fmt: skip
PUMA_T = [[-0.655113870655343, -0.474277925274361, -0.588120962109346, 0.0540498757911011],
          [0.524340309498464, 0.275038163391149, -0.805866768463298, -0.154761559833806],
          [0.543960528264717, -0.836310025215453, 0.0685017183295358, 0.568944734102513],
          [0.0, 0.0, 0.0, 1.0]]  # fmt: skip


@pytest.fixture(scope="module")
def puma():
    return dynid.models.puma560()


def test_puma560_matches_published_reference(puma):
    rb = puma.without_friction()  # the reference has no motor inertia and no friction
    q = np.tile(PUMA_Q, (N_STATES, 1))
    qd = np.tile(PUMA_QD, (N_STATES, 1))
    qdd = np.tile(PUMA_QDD, (N_STATES, 1))
    np.testing.assert_allclose(rb.inverse_dynamics(q, qd, qdd)[0], PUMA_TAU, atol=1e-10)
    W = np.asarray(rb.regressor(q, qd, qdd))[0]
    np.testing.assert_allclose(W @ np.asarray(rb.parameters), PUMA_TAU, atol=1e-10)
    np.testing.assert_allclose(rb.gravity(q)[0], PUMA_G, atol=1e-10)
    np.testing.assert_allclose(rb.coriolis(q, qd)[0], PUMA_C, atol=1e-10)
    np.testing.assert_allclose(np.diag(np.asarray(rb.mass_matrix(q))[0]), PUMA_M_DIAG, atol=1e-10)
    np.testing.assert_allclose(puma.frame_pose(q, "dh_6")[0], PUMA_T, atol=1e-12)


def test_puma560_with_motors_matches_pinocchio(puma):
    """Shipped PUMA (armature and friction on) against Pinocchio on the URDF we export."""
    model = pin.buildModelFromXML(robot_to_urdf(puma))
    model.armature = np.asarray(puma.armature)
    q, qd, qdd = _states(6, seed=8)
    tau = np.asarray(puma.inverse_dynamics(q, qd, qdd))
    friction = (
        np.asarray(puma.viscous) * qd
        + np.asarray(puma.coulomb) * np.sign(qd)
        + np.asarray(puma.offset)
    )
    np.testing.assert_allclose(tau, _pin_rnea(model, q, qd, qdd) + friction, atol=TOL)
    np.testing.assert_allclose(
        np.asarray(puma.regressor(q, qd, qdd)) @ puma.parameters, tau, atol=TOL
    )
    data = model.createData()
    M = np.asarray(puma.mass_matrix(q))
    for k in range(N_STATES):
        Mp = pin.crba(model, data, q[k])
        np.testing.assert_allclose(M[k], np.triu(Mp) + np.triu(Mp, 1).T, atol=TOL)


def test_smooth_friction_option(puma):
    q, qd, qdd = _states(6, seed=9)
    smooth = puma.with_friction_eps(0.01)
    tau_s = np.asarray(smooth.inverse_dynamics(q, qd, qdd))
    tau = np.asarray(puma.inverse_dynamics(q, qd, qdd))
    expected = tau + np.asarray(puma.coulomb) * (np.tanh(qd / 0.01) - np.sign(qd))
    np.testing.assert_allclose(tau_s, expected, atol=TOL)
    np.testing.assert_allclose(
        np.asarray(smooth.regressor(q, qd, qdd)) @ smooth.parameters, tau_s, atol=TOL
    )
