"""dynid command line: identify + validate round trip on a simulated TX90 log, error exit codes."""

import json

import numpy as np
import pytest

import dynid
from dynid.cli import main
from dynid.model.urdf import robot_to_urdf


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    robot = dynid.models.tx90()
    urdf = tmp / "tx90.urdf"
    urdf.write_text(robot_to_urdf(robot))
    rng = np.random.default_rng(0)
    n = robot.n_joints
    traj = dynid.FourierTrajectory(
        0.4 * rng.normal(size=(n, 3)), 0.4 * rng.normal(size=(n, 3)), np.zeros(n), 0.5 * np.pi
    )
    logs = []
    for k, t0 in enumerate((0.0, 2.0)):
        log = dynid.simulate_controller_log(
            robot, traj, duration=4.0, rate=500.0, noise_tau=0.05, t_start=t0
        )
        path = tmp / f"log{k}.csv"
        log.to_csv(path)
        logs.append(path)
    return tmp, urdf, logs


def test_identify_then_validate_round_trip(files, capsys):
    tmp, urdf, (log_a, log_b) = files
    out = tmp / "params.json"
    argv = ["identify", "--urdf", str(urdf), "--log", str(log_a), "--out", str(out), "--quiet"]
    assert main(argv + ["--method", "ols"]) == 0
    assert "base parameters" in capsys.readouterr().out
    d = json.loads(out.read_text())
    assert d["method"] == "ols" and len(d["base_parameters"]) == len(d["base_names"])
    assert main(["validate", "--urdf", str(urdf), "--params", str(out), "--log", str(log_b)]) == 0
    text = capsys.readouterr().out
    lines = [ln for ln in text.splitlines() if ln.startswith("joint_") or ln.startswith("all")]
    assert len(lines) == 7
    # noise 0.05 N m on torques of tens of N m: the held-out log is predicted to well under 1 %
    rel = float(lines[-1].split()[-2])
    assert rel < 1.0, text


def test_errors_exit_with_status_2(files, capsys, tmp_path):
    tmp, urdf, (log_a, _) = files
    out = str(tmp_path / "p.json")
    assert main(["identify", "--urdf", "missing.urdf", "--log", str(log_a), "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    # a log of another robot (5 joints)
    bad = tmp_path / "five.csv"
    dynid.JointLog(np.arange(50) * 0.01, np.zeros((50, 5)), np.zeros((50, 5))).to_csv(bad)
    assert main(["identify", "--urdf", str(urdf), "--log", str(bad), "--out", out]) == 2
    assert "joint-count mismatch" in capsys.readouterr().err
    # parameters file that is not ours
    junk = tmp_path / "junk.json"
    junk.write_text("{}")
    argv = ["validate", "--urdf", str(urdf), "--params", str(junk), "--log", str(log_a)]
    assert main(argv) == 2
    assert "not a dynid" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # argparse: unknown method
        main(["identify", "--urdf", str(urdf), "--log", str(log_a), "--out", out, "--method", "x"])
    assert e.value.code == 2


def test_identify_prints_the_overfitting_verdict(files, capsys):
    tmp, urdf, (log_a, _) = files
    out = tmp / "verdict.json"
    argv = ["identify", "--urdf", str(urdf), "--log", str(log_a), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    d = json.loads(out.read_text())["cross_validation"]
    line = next(ln for ln in text.splitlines() if "cross-validation" in ln)
    print(line)
    # the true model on a clean simulated log (one trajectory period, the 10 Hz filter): the
    # folds' held-out error is many times the in-sample one, as their covariances predict
    assert not d["overfit"] and line.startswith("no overfitting"), text
    assert d["mse_ratio"] <= d["ratio_limit"] and d["unstable"] == [] and not d["fits_noise"]
    assert f"{d['n_folds']} blocks" in line
    assert len(d["cv_rms"]) == len(d["in_sample_rms"]) == 6
