"""``hecal plan`` and ``python -m experiments candidates`` end to end: a workspace file and a
prior in, planned poses out (inside the workspace, the plan's figures equal hecal.plan_poses'),
and the candidates of the TX90 through dynid's inverse kinematics passed on to
``hecal plan --candidates``."""

from __future__ import annotations

import json

import numpy as np

import hecal
import hecal.cli.commands

NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)


def _files(tmp_path, q_nominal=None):
    from experiments.tasks.planning import seed_rig

    rig = seed_rig()
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps({"X": rig["X"].tolist(), "Z": rig["Z"].tolist()}))
    ws = {"max_angle_deg": 10, "half_extent_mm": 50, "tracker": {"max_facing_deg": 60}}
    ws["n_random"] = 0
    if q_nominal is None:
        ws["T_base_nominal"] = rig["workspace"].T_base_nominal.tolist()
    else:
        ws["q_nominal"] = list(q_nominal)
    path = tmp_path / "ws.json"
    path.write_text(json.dumps(ws))
    return rig, path, prior


def _noise_args():
    return [
        "--noise-rot-A", "1e-4", "--noise-trans-A", "1e-4",
        "--noise-rot-B", "2e-3", "--noise-trans-B", "2.5e-4",
    ]  # fmt: skip


def test_plan_from_a_workspace_file(tmp_path):
    rig, ws, prior = _files(tmp_path)
    out = tmp_path / "plan.json"
    argv = ["plan", "--workspace", str(ws), "--prior", str(prior), "--n", "5", "--out", str(out)]
    assert hecal.cli.commands.main(argv + _noise_args() + ["--quiet"]) == 0
    res = json.loads(out.read_text())
    assert any("reachability NOT checked" in c for c in res["checked"])
    cand = hecal.candidate_poses(rig["workspace"], rig["view"], n_random=0)
    plan = hecal.plan_poses(cand.T_base_gripper, rig["X"], rig["Z"], hecal.NoiseModel(**NOISE), 5)
    assert res["indices"] == plan.indices.tolist()
    np.testing.assert_allclose(res["poses"], cand.T_base_gripper[plan.indices])
    assert res["std_X_rotation_deg"][0][0] is None  # one pose: unobservable, null in JSON
    np.testing.assert_allclose(res["std_X_rotation_deg"][-1], np.rad2deg(plan.std[-1, 3:6]))


def test_candidates_feed_hecal_plan(tmp_path):
    from experiments.__main__ import main as experiments_main
    from experiments.tasks.planning import Q_NOMINAL

    _, ws, prior = _files(tmp_path, q_nominal=Q_NOMINAL)
    cand, rej = tmp_path / "cand.json", tmp_path / "rejected.json"
    argv = ["candidates", "--workspace", str(ws), "--prior", str(prior), "--out", str(cand)]
    assert experiments_main(argv + ["--rejected", str(rej), "--quiet"]) == 0
    T = hecal.read_pose_json(cand)
    assert len(T) + len(json.loads(rej.read_text())) == 135
    out = tmp_path / "plan.json"
    argv = ["plan", "--candidates", str(cand), "--prior", str(prior), "--n", "4", "--out", str(out)]
    assert hecal.cli.commands.main(argv + _noise_args() + ["--quiet"]) == 0
    assert len(json.loads(out.read_text())["poses"]) == 4
    # the nominal posture as joint angles cannot be planned by hecal alone
    argv = ["plan", "--workspace", str(ws), "--prior", str(prior), "--out", str(out)]
    assert hecal.cli.commands.main(argv + _noise_args()) == 2
