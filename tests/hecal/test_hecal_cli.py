"""``hecal calibrate`` end to end: synthetic pose files with a known truth, bad files, real data."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from scipy.stats import chi2

from hecal.cli.commands import main
from hecal.data import synthetic
from hecal.data.io import write_pose_csv, write_pose_json
from robocal.lie import rotation_error, translation_error

# The same N as the real-data run below (60 pairs): every jitted function compiles once.
N_POSES = 60
NOISE = dict(rot_A=5e-4, trans_A=5e-4, rot_B=1e-3, trans_B=3e-4)
NOISE_ARGS = [
    "--noise-rot-A", "5e-4", "--noise-trans-A", "5e-4",
    "--noise-rot-B", "1e-3", "--noise-trans-B", "3e-4",
]  # fmt: skip


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The seed's rig (eye-to-hand): robot T_r_h and tracker T_c_e files."""
    d = tmp_path_factory.mktemp("rig")
    prob = synthetic.sample_problem(jax.random.PRNGKey(5), N_POSES, **NOISE)
    t = np.arange(N_POSES) * 0.5
    A, B = np.asarray(prob.A), np.asarray(prob.B)
    write_pose_csv(d / "robot.csv", t, A)
    write_pose_csv(d / "tracker.csv", t, B)
    # The same poses in mm with scalar-first quaternions: the CLI options must undo both.
    write_pose_csv(d / "robot_mm_wxyz.csv", t, A, quat_order="wxyz", units="mm")
    write_pose_csv(d / "tracker_mm_wxyz.csv", t, B, quat_order="wxyz", units="mm")
    return d, prob


def _truth_inside(entry, T_true):
    """The truth inside the estimate's Laplace region, per translation and rotation block.

    With ``delta = log(T_est^-1 T_true)`` (right perturbation, docs/conventions.md) and the
    block's marginal std ``s_i`` per axis, ``|delta|^2 = sum s_i^2 z_i^2 <= max(s_i)^2 chi2(3)``
    for any correlation: refused above ``max(s) sqrt(chi2_3(1 - 1e-6))`` (5.5 max std), a
    false refusal of probability below 1e-6 per block. (The block's norm of the three stds,
    the former threshold, was about seven standard deviations for the isotropic case.)
    """
    T = np.asarray(entry["matrix"])
    k = np.sqrt(chi2.ppf(1 - 1e-6, 3))
    dt = 1e3 * float(translation_error(T, T_true))
    dr = np.rad2deg(float(rotation_error(T, T_true)))
    st, sr = np.max(entry["std_translation_mm"]), np.max(entry["std_rotation_deg"])
    return dt < k * st and dr < k * sr


def test_calibrate_writes_estimates_with_uncertainty_and_report(rig, tmp_path):
    d, prob = rig
    out, report = tmp_path / "result.json", tmp_path / "report.html"
    argv = [
        "calibrate", "--robot", str(d / "robot.csv"), "--tracker", str(d / "tracker.csv"),
        "--setup", "eye_to_hand", *NOISE_ARGS,
        "--posterior", "2400", "--out", str(out), "--report", str(report), "--quiet",
    ]  # fmt: skip
    with pytest.warns(UserWarning, match="chain too short"):
        assert main(argv) == 0
    res = json.loads(out.read_text())
    X, Z = res["transforms"]["X"], res["transforms"]["Z"]
    assert X["frame"] == "T_gripper_target" and Z["frame"] == "T_base_cam"
    assert res["converged"] and res["n_pairs"] == N_POSES
    # The truth (independent of our code: the generator's X and Z) lies within the error bars.
    assert _truth_inside(X, np.asarray(prob.X)) and _truth_inside(Z, np.asarray(prob.Z))
    for e in (X, Z):
        assert len(e["std_translation_mm"]) == 3 and len(e["std_rotation_deg"]) == 3
        assert all(0 < s < 5 for s in e["std_translation_mm"] + e["std_rotation_deg"])
        assert len(e["posterior"]["ci95_rotation_deg"]) == 2
    cov = np.asarray(res["covariance"])
    assert cov.shape == (12, 12)
    np.testing.assert_allclose(1e3 * np.sqrt(cov[0, 0]), X["std_translation_mm"][0])
    post = res["posterior"]
    assert post["n_samples"] >= 2400 and 0 < post["acceptance_fraction"] < 1
    assert post["chain_too_short"] is True
    html = report.read_text()
    assert html.count("data:image/png;base64,") >= 3  # std bars + two corner plots
    assert "Corner plot of X" in html and "T_gripper_target" in html


def test_units_and_quaternion_order_options_are_applied(rig, tmp_path):
    d, prob = rig
    out = tmp_path / "r.json"
    argv = [
        "calibrate", "--robot", str(d / "robot_mm_wxyz.csv"),
        "--tracker", str(d / "tracker_mm_wxyz.csv"), "--quat-order", "wxyz", "--units", "mm",
        *NOISE_ARGS, "--out", str(out), "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    X = json.loads(out.read_text())["transforms"]["X"]
    assert _truth_inside(X, np.asarray(prob.X))


def test_json_input_and_axxb_method(rig, tmp_path):
    d, prob = rig
    write_pose_json(tmp_path / "a.json", np.asarray(prob.A))
    write_pose_json(tmp_path / "b.json", np.asarray(prob.B))
    out = tmp_path / "r.json"
    argv = [
        "calibrate", "--robot", str(tmp_path / "a.json"), "--tracker", str(tmp_path / "b.json"),
        "--method", "park", *NOISE_ARGS, "--out", str(out), "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res["method"] == "park"
    assert _truth_inside(res["transforms"]["X"], np.asarray(prob.X))


def test_the_json_is_the_estimates_own_account_of_the_problem(rig, tmp_path):
    """``hecal calibrate``'s body is ``Estimate.to_dict`` of the same problem: the command line
    is parsing and I/O. The residual RMS is checked against scipy's rotation angles of
    ``(Z B_k)^-1 A_k X``, computed here without our code."""
    from scipy.spatial.transform import Rotation

    import hecal

    d, prob = rig
    A, B = np.asarray(prob.A), np.asarray(prob.B)
    write_pose_json(tmp_path / "a.json", A)
    write_pose_json(tmp_path / "b.json", B)
    out = tmp_path / "r.json"
    argv = ["calibrate", "--robot", str(tmp_path / "a.json"), "--tracker", str(tmp_path / "b.json")]
    assert main([*argv, *NOISE_ARGS, "--out", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    problem = hecal.eye_to_hand(A, B, noise=hecal.NoiseModel(**NOISE))
    est = hecal.calibrate(problem)
    own = json.loads(est.to_json(problem))
    assert own["format"] == "hecal.Estimate/1" and own["setup"] == "eye_to_hand"
    for key in ("converged", "identifiable", "rank", "dof", "covariance_layout"):
        assert res[key] == own[key], key
    for name in ("X", "Z"):
        for k, v in own["transforms"][name].items():
            if k == "frame":
                assert res["transforms"][name][k] == v
            else:
                np.testing.assert_allclose(res["transforms"][name][k], v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res["covariance"], own["covariance"], rtol=1e-9, atol=1e-20)
    X, Z = np.asarray(est.X), np.asarray(est.Z)
    E = np.linalg.inv(Z @ B) @ A @ X
    angles = np.rad2deg(Rotation.from_matrix(E[:, :3, :3]).magnitude())
    rms = own["residuals"]["rms_rotation_deg"]
    np.testing.assert_allclose(rms, np.sqrt(np.mean(angles**2)), rtol=1e-9)
    np.testing.assert_allclose(own["residuals"]["max_rotation_deg"], angles.max(), rtol=1e-9)


def test_bad_input_exits_2_with_a_message(rig, tmp_path, capsys):
    d, _ = rig
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,0,0,0,0,0,1\n1,0,0,0,0,0,0\n")  # second row has 7 columns
    out = tmp_path / "r.json"
    base = [
        "calibrate",
        "--robot",
        str(bad),
        "--tracker",
        str(d / "tracker.csv"),
        "--out",
        str(out),
    ]
    assert main(base) == 2
    err = capsys.readouterr().err
    assert err.startswith("hecal: error:") and "bad.csv" in err and "Traceback" not in err
    assert not out.exists()
    assert main([*base[:2], str(tmp_path / "missing.csv"), *base[3:]]) == 2
    assert "no such file" in capsys.readouterr().err
    q = ["calibrate", "--robot", str(d / "robot.csv"), "--tracker", str(d / "tracker.csv")]
    assert main([*q, "--method", "nope", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "method='nope'" in err and "use one of shah" in err and "Traceback" not in err
    assert main([*q, "--posterior", "100", "--out", str(out), "--quiet"]) == 2
    assert "needs the sensor noise" in capsys.readouterr().err


def test_python_dash_m_hecal_runs(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hecal", "calibrate", "--help"], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and "--posterior" in r.stdout


def test_ethz_real_data_end_to_end(shared_data, tmp_path):
    # validation/hecal_ethz.py established the directions: the hand file holds
    # T_base_hand, the eye file T_target_cam; the camera is on the hand (eye-in-hand).
    folder = shared_data / "handeye" / "ethz_robot_arm_real"
    out = tmp_path / "ethz.json"
    argv = [
        "calibrate", "--robot", str(folder / "hand_base_link_sr300_hinge.csv"),
        "--tracker", str(folder / "eye_target_ir.csv"), "--invert-tracker",
        "--setup", "eye_in_hand", "--time-offset", "auto", "--max-pairs", "60",
        "--noise-rot-A", "1e-3", "--noise-trans-A", "1e-3",
        "--noise-rot-B", "5e-3", "--noise-trans-B", "5e-3",
        "--out", str(out), "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(out.read_text())
    X = res["transforms"]["X"]
    assert X["frame"] == "T_gripper_cam" and res["n_pairs"] == 60
    # Independent check: OpenCV's Park on the same paired poses agrees with our X within a few
    # of our standard deviations (the camera is ~10 cm from the hinge).
    import cv2

    from hecal.data import io as hio
    from hecal.data.pairing import pair_streams

    th, H = hio.read_pose_csv(folder / "hand_base_link_sr300_hinge.csv")
    te, E = hio.read_pose_csv(folder / "eye_target_ir.csv")
    p = pair_streams(th, H, te, E, time_offset=res["pairing"]["time_offset_s"])
    idx = np.linspace(0, len(p.t) - 1, 60).round().astype(int)
    A, Tct = p.A[idx], np.linalg.inv(p.B[idx])
    R, t = cv2.calibrateHandEye(
        A[:, :3, :3], A[:, :3, 3], Tct[:, :3, :3], Tct[:, :3, 3], method=cv2.CALIB_HAND_EYE_PARK
    )
    Xcv = np.eye(4)
    Xcv[:3, :3], Xcv[:3, 3] = R, t.ravel()
    Xh = np.asarray(X["matrix"])
    assert np.rad2deg(float(rotation_error(Xh, Xcv))) < 1.0
    assert 1e3 * float(translation_error(Xh, Xcv)) < 20.0
    assert 0 < np.linalg.norm(X["std_translation_mm"]) < 20
    assert res["residuals"]["rms_rotation_deg"] < 2.0


def test_stdin_and_stdout_give_the_files_result_with_a_format_version(
    rig, tmp_path, monkeypatch, capsys
):
    """``--tracker -`` reads the poses from stdin (with ``--format``), ``--out -`` writes the
    JSON alone to stdout: the same estimate as the files, to the last digit."""
    import io

    d, _ = rig
    files = tmp_path / "files.json"
    argv = ["calibrate", "--robot", str(d / "robot.csv"), *NOISE_ARGS, "--quiet"]
    assert main([*argv, "--tracker", str(d / "tracker.csv"), "--out", str(files)]) == 0
    capsys.readouterr()
    stdin = io.TextIOWrapper(io.BytesIO((d / "tracker.csv").read_bytes()))
    monkeypatch.setattr(sys, "stdin", stdin)
    assert main([*argv, "--tracker", "-", "--format", "csv", "--out", "-"]) == 0
    piped = json.loads(capsys.readouterr().out)
    expected = json.loads(files.read_text())
    assert piped["format"] == expected["format"] == "hecal.calibrate/1"
    assert piped["transforms"] == expected["transforms"]
    # stdin without a format, or twice, is refused with the fix
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"")))
    assert main([*argv, "--tracker", "-", "--out", "-"]) == 2
    assert "--format" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["file", "others_can_write"])
def test_an_unusable_cache_path_is_one_line_then_no_cache(rig, tmp_path, monkeypatch, case):
    """``ROBOCAL_JAX_CACHE`` naming a file, or a folder others can write: one warning, printed
    on one line, that says why, and the calibration runs (exit 0) without any cache."""
    import warnings

    from robocal.programs import CacheFolderWarning

    d, prob = rig
    cache = tmp_path / "cache"
    if case == "file":
        cache.write_text("")
    else:
        cache.mkdir()
        cache.chmod(0o777)
    monkeypatch.setenv("ROBOCAL_JAX_CACHE", str(cache))
    monkeypatch.setattr(warnings, "formatwarning", warnings.formatwarning)
    out = tmp_path / "r.json"
    argv = ["calibrate", "--robot", str(d / "robot.csv"), "--tracker", str(d / "tracker.csv"),
            *NOISE_ARGS, "--out", str(out), "--quiet"]  # fmt: skip
    with pytest.warns(CacheFolderWarning) as seen:
        assert main(argv) == 0
    seen = [w for w in seen if issubclass(w.category, CacheFolderWarning)]
    assert len(seen) == 1
    line = warnings.formatwarning(seen[0].message, seen[0].category, "x.py", 1)
    assert (
        line.startswith("hecal: warning: not using the compilation cache") and line.count("\n") == 1
    ), line
    assert ("is a file" if case == "file" else "writable by others") in line
    assert (case == "file") == cache.is_file() and not list(tmp_path.rglob("*.hlo"))
    assert _truth_inside(json.loads(out.read_text())["transforms"]["X"], np.asarray(prob.X))
