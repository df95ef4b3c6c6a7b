"""Bad input is refused or flagged by name, never calibrated silently.

One synthetic rig (the README's noise, the marker cluster 0.3 m from the flange) and a table of
the ways its poses reach ``hecal.calibrate`` wrong: each case says how the input is spoiled,
the error or warning class it must raise and the words its message must contain (the cause and
the fix). The swapped-files, units and overflow cases run through ``hecal calibrate`` too, and
a control shows that the right input passes without a word.

Every decision under test is a chi-square statement about the whitened residuals ``r``
(``chi2 = |r|^2`` on ``dof = 6 N - 12`` degrees of freedom under the stated noise): the data
are far off when the upper-tail probability of their ``chi2`` is below ``P_FAR = 1e-6``, a
reading fits when its ``chi2`` is below ``chi2.ppf(0.999, dof)``, and the noise is overstated
when ``chi2 < chi2.ppf(1e-3, dof)``. The tests take those levels from ``hecal.calibration`` and
pick none of their own.
"""

import json
import warnings

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import hecal
from hecal.calibration import P_FAR, P_LOW
from hecal.cli.commands import EXIT_BAD_INPUT, EXIT_INCONSISTENT, main
from hecal.data import synthetic
from hecal.data.io import matrix_to_quat, poses_from_quaternions, write_pose_csv
from hecal.errors import NoiseOverstatedWarning
from robocal.se3 import numpy_exp, numpy_inverse, numpy_log

N = 60  # pose pairs: every problem pads to the same size bucket (256), one compile for all
NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)  # rad, m
NOISE_ARGS = [
    "--noise-rot-A", "1e-4", "--noise-trans-A", "1e-4",
    "--noise-rot-B", "2e-3", "--noise-trans-B", "2.5e-4",
]  # fmt: skip
# X = T_gripper_target with the cluster 0.3 m out: the tracker's rotation noise reaches the
# translation residual through this lever arm, which is what tells the robot's stack from the
# tracker's when the two are swapped (the equations of both readings are the same)
X_LONG = numpy_exp(np.array([0.0, 0.0, 0.0, 0.4, -0.3, 1.0]))
X_LONG[:3, 3] = [0.05, -0.1, 0.3]
HECAL_WARNINGS = (hecal.ModelMismatchWarning, NoiseOverstatedWarning, hecal.NotIdentifiableWarning)


@pytest.fixture(scope="module")
def rig():
    """``(T_base_gripper, T_cam_target, truth)`` of the eye-to-hand rig, noisy."""
    p = synthetic.sample_problem(
        jax.random.PRNGKey(3), N, rot_range=np.deg2rad(30), X=jax.numpy.asarray(X_LONG), **NOISE
    )
    return np.asarray(p.A), np.asarray(p.B), p


def _calibrate(A, B, noise=NOISE, setup="eye_to_hand", **kw):
    build = getattr(hecal, setup)  # hecal.eye_to_hand, eye_in_hand or robot_world
    model = None if noise is None else hecal.NoiseModel(**noise)
    return hecal.calibrate(build(A, B, noise=model), **kw)


def _mm(T, scale=1e3):
    """The poses with their translations in mm, as a file in mm read as metres gives them."""
    T = np.array(T)
    T[:, :3, 3] *= scale
    return T


def _misread(T, order):
    """The poses of a file whose quaternions are in ``order`` read in the other order."""
    other = "xyzw" if order == "wxyz" else "wxyz"
    return poses_from_quaternions(T[:, :3, 3], matrix_to_quat(T[:, :3, :3], order), other)


def _spoil(T, k, value, entry=(0, 3)):
    T = np.array(T)
    T[(k, *entry)] = value
    return T


def _single_axis(seed=10, n=N, max_angle=0.5, shift=0.05):
    """The robot turning about one base axis (a turntable, joint 1 alone) with a few cm of
    translation, noise on both stacks. On this draw the closed forms, free along the
    unobservable direction, fit the robot-inverted reading 390 times better than the data as
    given: what the guard used to report as robot poses given as T_gripper_base."""
    p = synthetic.sample_problem(jax.random.PRNGKey(seed), n, rot_range=np.deg2rad(30))
    X, Z, A0 = np.asarray(p.X), np.asarray(p.Z), np.asarray(p.A)[0]
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = Rotation.from_rotvec(
        np.outer(rng.uniform(-max_angle, max_angle, n), axis)
    ).as_matrix()
    M[:, :3, 3] = rng.uniform(-shift, shift, (n, 3))
    A = M @ A0
    B = numpy_inverse(Z) @ A @ X
    std = lambda t, r: np.r_[[t] * 3, [r] * 3]  # noqa: E731
    A = A @ numpy_exp(rng.normal(size=(n, 6)) * std(NOISE["trans_A"], NOISE["rot_A"]))
    B = B @ numpy_exp(rng.normal(size=(n, 6)) * std(NOISE["trans_B"], NOISE["rot_B"]))
    return A, B


# Python floats, as NOISE has them: the same compiled programs serve both models
DEGREES = {**NOISE, **{k: float(np.rad2deg(NOISE[k])) for k in ("rot_A", "rot_B")}}

# (id, the call on the rig's (A, B), the class it raises or warns, words of its message)
CASES = [
    (
        "robot and sensor stacks swapped",
        lambda A, B: _calibrate(B, A),
        hecal.InconsistentDataError,
        ["swapped", "T_base_gripper (robot) first", "--robot and --tracker"],
    ),
    (
        "rotation noise typed in degrees",
        lambda A, B: _calibrate(A, B, noise=DEGREES),
        NoiseOverstatedWarning,
        ["far below", "quantile", "too large", "rot_A", "rot_B", "degrees", "57.3"],
    ),
    (
        "sensor translations in mm read as m",
        lambda A, B: _calibrate(A, _mm(B)),
        hecal.InconsistentDataError,
        ["sensor translations in mm", "T_cam_target", "millimetres", "units='mm'"],
    ),
    (
        "both files in mm read as m",
        lambda A, B: _calibrate(_mm(A), _mm(B)),
        hecal.InconsistentDataError,
        ["both translations in mm", "millimetres", "--units mm"],
    ),
    (
        "sensor translations in mm, unknown noise",
        lambda A, B: _calibrate(A, _mm(B), noise=None),
        hecal.InconsistentDataError,
        ["sensor translations in mm", "units='mm'"],
    ),
    (
        "robot file in m read as mm",
        lambda A, B: _calibrate(_mm(A, 1e-3), B),
        hecal.InconsistentDataError,
        ["robot translations in m, read as mm", "metres read as millimetres"],
    ),
    (
        "sensor quaternions wxyz read as xyzw",
        lambda A, B: _calibrate(A, _misread(B, "wxyz")),
        hecal.InconsistentDataError,
        ["sensor quaternions wxyz", "quat_order='wxyz'", "--quat-order wxyz"],
    ),
    (
        "robot quaternions xyzw read as wxyz",
        lambda A, B: _calibrate(_misread(A, "xyzw"), B),
        hecal.InconsistentDataError,
        ["robot quaternions xyzw", "quat_order='xyzw'"],
    ),
    (
        "an absurd fit with the guard off names the likely causes",
        lambda A, B: _calibrate(A, _mm(B), check_conventions=False),
        hecal.ModelMismatchWarning,
        ["far outside", "millimetres", "units='mm'", "quat_order", "swapped", "outliers"],
    ),
    (
        "NaN in a robot pose",
        lambda A, B: _calibrate(_spoil(A, 3, np.nan), B),
        ValueError,
        ["T_base_gripper", "pose (3,)", "NaN"],
    ),
    (
        "infinity in a camera pose, eye in hand",
        lambda A, B: _calibrate(A, _spoil(numpy_inverse(B), 5, np.inf), setup="eye_in_hand"),
        ValueError,
        ["T_cam_target", "pose (5,)", "infinity"],
    ),
    (
        "1e308 in a robot translation, robot-world",
        lambda A, B: _calibrate(_spoil(A, 2, 1e308), B, setup="robot_world"),
        ValueError,
        ["T_base_gripper", "pose (2,)", "1e+308", "beyond 1e+08 m"],
    ),
    (
        "1e308 in a motion",
        lambda A, B: hecal.from_motions(_spoil(A[1:], 4, 1e308), B[1:]),
        ValueError,
        ["A (robot motions)", "pose (4,)", "beyond 1e+08 m"],
    ),
    (
        "rotation about a single axis",
        lambda A, B: _calibrate(*_single_axis()),
        hecal.DegenerateMotionError,
        ["planar motion", "single axis", "n = [", "at least two non-parallel axes"],
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_named(rig, case):
    _, run, expected, words = case
    A, B, _ = rig
    if issubclass(expected, Warning):
        with pytest.warns(expected) as record:
            run(A, B)
        message = " ".join(str(w.message) for w in record if issubclass(w.category, expected))
    else:
        with pytest.raises(expected) as err:
            run(A, B)
        message = str(err.value)
    missing = [w for w in words if w not in message]
    assert not missing, (missing, message)


def test_single_axis_was_the_misread_case():
    """The single-axis case of the table is one the guard's table misreads: a one-side-inverted
    reading fits 100 times better than the data as given, yet every reading of single-axis
    motion is degenerate (inversion and swapping keep the rotation angles and the parallel
    axes), so calibrate names the degenerate motion, not a convention."""
    A, B = _single_axis()
    table = hecal.diagnose(A, B, noise=hecal.NoiseModel(**NOISE))
    alt = table.alternative()
    assert alt is not None and alt.robot_inverted != alt.sensor_inverted, str(table)


def test_swapped_stacks_are_told_by_the_noise_alone(rig):
    """Swapped, ``A X = Z B`` becomes ``B X^-1 = Z^-1 A``: the geometry fits exactly, and the
    refusal rests on the two maximum-likelihood fits, the data as given far above their
    chi-square distribution (p < P_FAR) and the swapped reading within it."""
    from scipy.special import chdtrc

    A, B, _ = rig
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hecal.ModelMismatchWarning)
        wrong = _calibrate(B, A, check_conventions=False)
    assert chdtrc(int(wrong.dof), float(wrong.chi2)) < P_FAR
    with pytest.raises(hecal.InconsistentDataError) as err:
        _calibrate(B, A)
    assert err.value.reading == "robot and sensor swapped"


def test_correct_input_passes_without_a_word(rig):
    """The control: the right input calibrates with no hecal warning, its chi2 between the
    lower quantile P_LOW and the upper tail P_FAR of its distribution, the truth inside the
    Laplace region (5.5 max std per block: chi2_3's 1 - 1e-6 quantile, as tests/
    test_hecal_cli.py derives)."""
    from scipy.special import chdtr, chdtri

    A, B, p = rig
    with warnings.catch_warnings():
        warnings.simplefilter("error", HECAL_WARNINGS)
        est = _calibrate(A, B)
    dof, chi2 = int(est.dof), float(est.chi2)
    assert chdtr(dof, chi2) >= P_LOW and chdtr(dof, chi2) <= 1 - P_FAR
    k = np.sqrt(chdtri(3, 1e-6))
    for T_est, T_true, sd in ((est.X, p.X, est.std[:6]), (est.Z, p.Z, est.std[6:])):
        d = numpy_log(numpy_inverse(np.asarray(T_true)) @ np.asarray(T_est))
        assert np.linalg.norm(d[:3]) < k * sd[:3].max() and np.linalg.norm(d[3:]) < k * sd[3:].max()


def test_float32_inputs_calibrate_as_float64(rig):
    """float32 poses and noise (x64 on) are promoted at the builder and calibrate. Rounding a
    pose to float32 moves each entry by at most ``u = eps32 / 2 * max|T|``, its tangent by at
    most ``sqrt(12) u < 4 u``, so each whitened residual row by at most ``8 u / sigma_min``
    (two sides). To first order the ML estimate moves by ``(J^T J)^-1 J^T dr``, whose
    Mahalanobis norm under the covariance ``(J^T J)^-1`` is at most ``|dr| <= sqrt(N) 8 u /
    sigma_min``; the rounded noise model rescales the whitened residuals by ``1 + eps32``,
    moving it by at most ``eps32 sqrt(chi2)`` more."""
    A, B, _ = rig
    e64 = _calibrate(A, B)
    f32 = {k: np.float32(v) for k, v in NOISE.items()}
    e32 = hecal.calibrate(
        hecal.eye_to_hand(A.astype(np.float32), B.astype(np.float32), noise=hecal.NoiseModel(**f32))
    )
    assert e32.X.dtype == np.float64 and bool(e32.identifiable)
    delta = np.concatenate(
        [
            numpy_log(numpy_inverse(np.asarray(e64.X)) @ np.asarray(e32.X)),
            numpy_log(numpy_inverse(np.asarray(e64.Z)) @ np.asarray(e32.Z)),
        ]
    )
    m = np.sqrt(delta @ np.linalg.solve(np.asarray(e64.covariance), delta))
    eps = np.finfo(np.float32).eps
    u = 0.5 * eps * max(np.abs(A).max(), np.abs(B).max())
    bound = np.sqrt(N) * 8 * u / min(NOISE.values()) + eps * np.sqrt(float(e64.chi2))
    assert m < bound, (m, bound)


# --- the command line ---------------------------------------------------------------------------


def _finite_json(obj) -> bool:
    if isinstance(obj, float):
        return bool(np.isfinite(obj))
    if isinstance(obj, dict):
        return all(_finite_json(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite_json(v) for v in obj)
    return True


def _write(d, name, T, kind="csv", **kw):
    path = d / f"{name}.{kind}"
    if kind == "npy":
        np.save(path, T.astype(np.float32))
    else:
        write_pose_csv(path, np.arange(len(T)) * 0.5, T, **kw)
    return path


# (id, files written from the rig's (A, B) as (robot, tracker), exit code, words on stderr)
CLI_CASES = [
    ("right files", lambda d, A, B: (_write(d, "r", A), _write(d, "t", B)), 0, []),
    (
        "robot and tracker files swapped",
        lambda d, A, B: (_write(d, "t", B), _write(d, "r", A)),
        EXIT_INCONSISTENT,
        ["swapped", "--robot and --tracker"],
    ),
    (
        "tracker file in mm",
        lambda d, A, B: (_write(d, "r", A), _write(d, "t", B, units="mm")),
        EXIT_INCONSISTENT,
        ["millimetres", "--units mm"],
    ),
    (
        "1e308 in the robot file",
        lambda d, A, B: (_write(d, "r", _spoil(A, 2, 1e308)), _write(d, "t", B)),
        EXIT_BAD_INPUT,
        ["pose (2,)", "beyond 1e+08 m"],
    ),
    (
        "float32 .npy files",
        lambda d, A, B: (_write(d, "r", A, "npy"), _write(d, "t", B, "npy")),
        0,
        [],
    ),
]


@pytest.mark.parametrize("case", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_cli_refuses_and_names_bad_files(rig, case, tmp_path, capsys):
    _, files, code, words = case
    A, B, _ = rig
    robot, tracker = files(tmp_path, A, B)
    out = tmp_path / "result.json"
    argv = ["calibrate", "--robot", str(robot), "--tracker", str(tracker), *NOISE_ARGS]
    with warnings.catch_warnings():
        warnings.simplefilter("error", HECAL_WARNINGS)
        assert main([*argv, "--out", str(out), "--quiet"]) == code
    err = capsys.readouterr().err
    missing = [w for w in words if w not in err]
    assert not missing, (missing, err)
    if code == 0:
        res = json.loads(out.read_text())
        assert res["identifiable"] and _finite_json(res), res
    else:
        assert not out.exists()
