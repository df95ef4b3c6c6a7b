"""dynid.dynamics.ik on the shipped TX90: targets from the forward kinematics are reached (the
joint angles reproduce the target pose), a target out of reach and one past a joint limit are
refused with the reason, as hecal.planning.workspace.candidate_poses reports them."""

from __future__ import annotations

import numpy as np
import pytest

import dynid
from dynid.dynamics.ik import Reachability, inverse_kinematics

Q0 = np.array([0.0, 0.4, 1.6, 0.0, 1.1, 0.0])


@pytest.fixture(scope="module")
def robot():
    return dynid.models.tx90()


def test_reaches_forward_kinematics_targets_and_refuses_the_rest(robot):
    rng = np.random.default_rng(0)
    q_true = Q0 + rng.uniform(-0.15, 0.15, (6, 6))
    q_true[4, 4] = 2.55  # joint_5 past its upper limit (2.443 rad)
    T = np.array(robot.frame_pose(q_true, "flange"))
    T[5, :3, 3] += (2.0, 0.0, 0.0)  # 2 m further out: beyond the TX90's reach
    res = inverse_kinematics(robot, T, Q0)
    T_ik = np.asarray(robot.frame_pose(res.q, "flange"))
    for k in range(4):
        assert res.reached[k] and res.within_limits[k]
        np.testing.assert_allclose(T_ik[k], T[k], atol=1e-9)
    reach = Reachability(robot, Q0)
    why = reach(T)
    assert why[:4] == [""] * 4
    assert why[5].startswith("unreachable: inverse kinematics from the nominal posture leaves")
    # the pose past joint_5's limit, solved from next to it (no other branch in between)
    why_limit = Reachability(robot, q_true[4] - 0.05)(T[4:5])[0]
    assert why_limit == "joint limit: joint_5 at 2.550 rad, above its limit 2.443 rad"
