"""hecal.planning.workspace: the generated poses lie in the cone and the box, and every pose the
visibility model or a reachability filter refuses says why, on poses placed by hand."""

from __future__ import annotations

import numpy as np
import pytest

import hecal
import robocal


def _pose(R=None, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if R is None else R
    T[:3, 3] = t
    return T


def _rot(axis, deg):
    return np.asarray(robocal.lie.so3_exp(np.deg2rad(deg) * np.asarray(axis, float)))


def test_candidates_lie_in_the_cone_and_the_box():
    nominal = _pose(_rot([0, 1, 0], 90), (0.6, 0.05, 0.6))
    ws = hecal.Workspace(nominal, np.deg2rad(10.0), (0.05, 0.03, 0.02))
    cand = hecal.candidate_poses(ws, n_random=50, seed=1)
    T = cand.T_base_gripper
    assert len(T) == 135 + 50 and cand.accepted.all() and not any(cand.reasons)
    angle = np.asarray(
        robocal.lie.rotation_angle(np.swapaxes(nominal[:3, :3], 0, 1) @ T[:, :3, :3])
    )
    assert angle.max() <= np.deg2rad(10.0) * (1 + 1e-12)
    assert np.isclose(angle.max(), np.deg2rad(10.0))  # the vertices sit on the cone
    dt = np.abs(T[:, :3, 3] - nominal[:3, 3])
    assert np.all(dt <= np.array([0.05, 0.03, 0.02]) * (1 + 1e-12))


def test_each_refused_pose_says_why():
    # tracker at the origin looking along +z, marker at the gripper's origin, normal +z (so a
    # marker facing the tracker has its normal along -z: the gripper turned 180 deg about x)
    view = hecal.TrackerView(
        np.eye(4),
        np.eye(4),
        near=1.0,
        far=2.0,
        half_angle=np.deg2rad(25),
        max_facing=np.deg2rad(60),
    )
    facing = _rot([1, 0, 0], 180)
    poses = np.stack(
        [
            _pose(facing, (0, 0, 1.5)),  # visible
            _pose(facing, (0, 0, 2.5)),  # beyond far
            _pose(facing, (1.0, 0, 1.5)),  # 33.7 deg off the axis
            _pose(_rot([1, 0, 0], 110), (0, 0, 1.5)),  # normal 70 deg from the line of sight
        ]
    )
    why = view.reasons(poses)
    assert why[0] == ""
    assert why[1] == "not visible: the marker is 2.500 m along the tracker's axis, outside [1, 2] m"
    assert why[2] == "not visible: the marker is 33.7 deg off the tracker's axis (> 25 deg)"
    assert why[3] == "not visible: the marker faces 70.0 deg away from the tracker (> 60 deg)"

    def beyond_x(T):  # a reachability filter: nothing beyond x = 0.05 m
        return ["unreachable: beyond x" if t > 0.05 else "" for t in T[:, 0, 3]]

    ws = hecal.Workspace(_pose(facing, (0, 0, 1.5)), np.deg2rad(5), 0.1)
    cand = hecal.candidate_poses(ws, view, beyond_x, n_random=20)
    for T, ok, r in zip(cand.generated, cand.accepted, cand.reasons, strict=True):
        assert ok == (r == "")
        assert ("unreachable: beyond x" in r) == (T[0, 3] > 0.05)
    assert "rejected:" in cand.summary()
    with pytest.raises(ValueError, match="one string per pose"):
        hecal.candidate_poses(ws, view, lambda T: [""], n_random=0)


def test_bad_workspaces_name_the_fix():
    with pytest.raises(ValueError, match="np.deg2rad"):
        hecal.Workspace(np.eye(4), 10.0, 0.05)
    with pytest.raises(ValueError, match="given in mm"):
        hecal.Workspace(np.eye(4), 0.1, 50.0)
    with pytest.raises(ValueError, match="near < far"):
        hecal.TrackerView(np.eye(4), np.eye(4), 2.0, 1.0, 0.4, 1.0)
