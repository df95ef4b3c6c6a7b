"""The batch-minor serial-chain kernels (dynid.model.robot's fast path) against the vmapped
single-sample kernels (the general path, checked against Pinocchio elsewhere), on robots the
Pinocchio tests do not cover: prismatic joints in a chain, and a tree (which takes the general
path through the same public functions)."""

import numpy as np
import pytest

import dynid
from dynid.dynamics import kernels
from dynid.model.inertia import inertial_from_com, pose_np

N_STATES = 8
TOL = 1e-10


def _random_robot(parent, types, seed=0):
    rng = np.random.default_rng(seed)
    n = len(parent)
    T = np.stack([pose_np(rng.normal(size=3) * 0.3, rng.normal(size=3)) for _ in range(n)])
    inertial = []
    for _ in range(n):
        M = rng.normal(size=(3, 3))
        Ic = M @ M.T * 0.1 + 0.05 * np.eye(3)
        inertial.append(inertial_from_com(rng.uniform(0.5, 3.0), rng.normal(size=3) * 0.1, Ic))
    joint = rng.uniform(0.1, 1.0, size=(4, n))
    return dynid.Robot.create(
        parent=parent,
        joint_types=types,
        T_parent_joint=T,
        axis=rng.normal(size=(n, 3)),
        inertial=np.array(inertial),
        armature=joint[0],
        viscous=joint[1],
        coulomb=joint[2],
        offset=joint[3],
    )


@pytest.fixture(
    scope="module",
    params=[
        ((-1, 0, 1, 2, 3), ("revolute", "prismatic", "revolute", "prismatic", "revolute"), True),
        ((-1, 0, 1, 1, 3), ("revolute", "revolute", "prismatic", "revolute", "revolute"), False),
    ],
    ids=["chain-with-prismatic", "tree"],
)
def case(request):
    parent, types, chain = request.param
    robot = _random_robot(parent, types)
    rng = np.random.default_rng(1)
    n = robot.n_joints
    q, qd, qdd = (rng.normal(size=(N_STATES, n)) for _ in range(3))
    return robot, q, qd, qdd, chain


def test_fast_path_taken_only_for_chains(case):
    assert case[0].is_chain is case[-1]


def test_inverse_dynamics_and_regressor_match_single_sample_kernels(case):
    import jax

    robot, q, qd, qdd, _ = case
    tau_ref = jax.vmap(kernels.rnea_single, in_axes=(None, 0, 0, 0, None))(
        robot, q, qd, qdd, robot.gravity_vector
    )
    W_ref = jax.vmap(kernels.regressor_single, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)
    tau = robot.inverse_dynamics(q, qd, qdd)
    W = robot.regressor(q, qd, qdd)
    np.testing.assert_allclose(tau, tau_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(W, W_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(W) @ np.asarray(robot.parameters), tau, atol=TOL)


def test_weighted_normal_equations_match_stacked_regressor(case):
    robot, q, qd, qdd, _ = case
    n = robot.n_joints
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd)) + 0.1
    w = np.arange(1.0, n + 1)
    # chunk 3: two concurrent parts (dynid.dynamics.batched.NE_PARTS_CPU), the second ending in
    # zero-weight padding
    ne = dynid.batch.regressor_normal_equations(robot, q, qd, qdd, tau, chunk=3, joint_weights=w)
    Wf = (np.asarray(robot.regressor(q, qd, qdd)) * w[None, :, None]).reshape(-1, 14 * n)
    tf = (tau * w).reshape(-1)
    scale = np.abs(Wf.T @ Wf).max()
    np.testing.assert_allclose(ne.WtW, Wf.T @ Wf, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(ne.Wty, Wf.T @ tf, rtol=0, atol=1e-12 * np.abs(Wf.T @ tf).max())
    np.testing.assert_allclose(ne.yty, tf @ tf, rtol=1e-12)
    assert float(ne.n_rows) == N_STATES * n


def test_normal_equations_in_concurrent_parts_are_those_of_one_pass(case, monkeypatch):
    """The parts run from two threads and are summed in a fixed order: the result is that of
    one sequential pass up to the rounding of a different summation order, and the same bits
    on every call."""
    from dynid.dynamics import batched as dynamics

    robot, q, qd, qdd, _ = case
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd)) + 0.1
    parts = [
        dynid.batch.regressor_normal_equations(robot, q, qd, qdd, tau, chunk=2) for _ in range(3)
    ]
    assert dynamics.normal_equation_parts(q.shape[0], 2) == dynamics.NE_PARTS_CPU > 1
    for ne in parts[1:]:
        np.testing.assert_array_equal(ne.WtW, parts[0].WtW)
        np.testing.assert_array_equal(ne.Wty, parts[0].Wty)
    monkeypatch.setattr(dynamics, "NE_PARTS_CPU", 1)
    one = dynid.batch.regressor_normal_equations(robot, q, qd, qdd, tau, chunk=2)
    eps = np.finfo(np.float64).eps * q.shape[0]  # one reordered sum over the samples
    scale = np.abs(one.WtW).max()
    np.testing.assert_allclose(parts[0].WtW, one.WtW, rtol=0, atol=8 * eps * scale)
    np.testing.assert_allclose(parts[0].Wty, one.Wty, rtol=0, atol=8 * eps * np.abs(one.Wty).max())
