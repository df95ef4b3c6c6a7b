"""The KUKA LBR Med 7 log without time (../shared/data/dynid/kuka_med7_static) and its URDF
(robots/kuka_med7dock.urdf): the URDF read as it is, and held-out torques of the quasi-static
identification against KUKA's own model error ``tau_ext`` on the same rows
(``validation/dynid_med7.py`` prints the tables and the sensitivity).

Held-out rows: 5 contiguous blocks, each predicted by a fit to the others less ``gap`` rows on
either side, the gap the HAC bandwidth of the ``static + inertia`` residuals (105 rows). The
claims, RMS per joint over the held-out rows (N m), ours / KUKA's:

===================== ===== ===== ===== ===== ===== ===== =====
model                  A1    A2    A3    A4    A5    A6    A7
===================== ===== ===== ===== ===== ===== ===== =====
KUKA ``tau_ext``      0.447 2.126 0.197 1.035 0.278 0.218 0.284
static                0.497 3.148 0.264 1.870 0.158 0.217 0.226
static + inertia      0.447 1.490 0.279 0.926 0.153 0.216 0.202
+ friction chosen     0.471 1.601 0.254 0.681 0.116 0.131 0.078
===================== ===== ===== ===== ===== ===== ===== =====

Each claimed joint asserts ``ours < KUKA's`` on those rows, nothing looser. A joint is claimed
where ours is below by 5 % or more; the three within 1 % are ties at this gap and not claimed
(A6 of the two static models, 0.2171 and 0.2161 against 0.2175; A1 of ``static + inertia``,
0.4472 against 0.4465, ours above), and neither are the joints where KUKA's model is better,
which the test does not assert either way:

* A1, the vertical base axis: no gravity, and the torque is mostly a vibration while the arm
  moves (0.2 N m from row to row) that KUKA's model follows (its model torque changes with the
  measured one, correlation 0.97) and positions alone cannot predict. Once both residuals are
  low-passed alike (0.04 cycles per row), ``static + inertia`` is below KUKA's (0.404 against
  0.442), claimed in the low-passed test (``+ friction chosen``, 0.433, is within 5 %: not
  claimed).
* A3 (all models), A1 of ``static`` and of ``+ friction chosen``: ours is worse (A3 0.25-0.28
  against 0.20; A1 0.497 and 0.471 against 0.447).
* A2 and A4 of the plain ``static`` model: the log is not quasi-static there (inertial torques
  of some 2 N m on the shoulder), which the ``inertia`` term models.

Both residuals low-passed alike (the third test; KUKA's ``tau_ext`` loses 1-2 % of its RMS):

===================== ===== ===== ===== ===== ===== ===== =====
model                  A1    A2    A3    A4    A5    A6    A7
===================== ===== ===== ===== ===== ===== ===== =====
KUKA ``tau_ext``      0.442 2.075 0.195 1.017 0.278 0.217 0.284
static                0.459 3.026 0.229 1.809 0.140 0.182 0.220
static + inertia      0.404 1.191 0.246 0.787 0.136 0.181 0.195
+ friction chosen     0.433 1.339 0.219 0.478 0.099 0.060 0.074
===================== ===== ===== ===== ===== ===== ===== =====
"""

import numpy as np
import pytest

import dynid
from dynid.identification.quasistatic import held_out_predictions

CANDIDATES = tuple(
    dict(at_rest=a, presliding=x) for a in ("zero", "hold") for x in (0.0, 1e-3, 3e-3, 1e-2)
)
JOINTS = ("A1", "A2", "A3", "A4", "A5", "A6", "A7")
#: per model, the joints whose held-out RMS is below KUKA's by 5 % or more (module docstring)
CLAIMED = {
    "static": ("A5", "A7"),
    "static + inertia": ("A2", "A4", "A5", "A7"),
    "+ friction chosen": ("A2", "A4", "A5", "A6", "A7"),
}
#: the same after both residuals pass the validation script's low-pass
CLAIMED_LOW_PASSED = {
    "static": ("A5", "A6", "A7"),
    "static + inertia": ("A1", "A2", "A4", "A5", "A6", "A7"),
    "+ friction chosen": ("A2", "A4", "A5", "A6", "A7"),
}


@pytest.fixture(scope="module")
def med7(shared_data):
    robot = dynid.robot_from_urdf(shared_data / "robots" / "kuka_med7dock.urdf")
    rows = np.loadtxt(
        shared_data / "dynid" / "kuka_med7_static" / "measurements.csv", delimiter=",", skiprows=1
    )
    return robot, rows[:, :7], rows[:, 7:14], rows[:, 14:]


@pytest.fixture(scope="module")
def held_out(med7):
    robot, q, tau, _ = med7
    inertia = held_out_predictions(robot, q, tau, inertia=True)
    gap = inertia.gap
    return gap, {
        "static": held_out_predictions(robot, q, tau, gap=gap),
        "static + inertia": inertia,
        "+ friction chosen": held_out_predictions(
            robot, q, tau, gap=gap, inertia=True, candidates=CANDIDATES
        ),
    }


def low_pass(x):
    """validation/dynid_med7.py's filter: zero-phase 4th-order Butterworth, 0.04 cycles/row."""
    from scipy.signal import butter, filtfilt

    b, a = butter(4, 2 * 0.04)
    return filtfilt(b, a, x, axis=0)


def _rms(x):
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=0))


def test_urdf_is_read_as_it_is(med7, shared_data):
    robot = med7[0]
    assert robot.joint_names == JOINTS
    # fixed joints: link_0 on the world (its inertia carried by the fixed base, dropped), then
    # link_ee, end_effector and link_shaft after the flange, folded into link 7
    assert robot.base_name == "world"
    assert robot.frame_names == ("link_0", "link_ee", "end_effector", "link_shaft")
    assert float(robot.inertial[-1, 0]) == pytest.approx(0.250108 + 0.250107)
    # the half-expanded `$(arg robot_name)_joint` sits in a comment: not read
    text = (shared_data / "robots" / "kuka_med7dock.urdf").read_text()
    assert "$(arg robot_name)_joint" in text
    np.testing.assert_allclose(
        np.asarray(robot.upper)[[0, 1, 6]],
        [2.9670597283903604, 2.0943951023931953, 3.0543261909900763],
    )
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromXML(text)
    data = model.createData()
    q = np.random.default_rng(0).uniform(np.asarray(robot.lower), np.asarray(robot.upper), (20, 7))
    ours = np.asarray(robot.gravity(q))
    theirs = np.stack([pin.computeGeneralizedGravity(model, data, x) for x in q])
    np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_held_out_rms_below_kukas_on_the_same_rows(med7, held_out):
    robot, q, tau, ext = med7
    gap, results = held_out
    assert gap > 50  # the residuals stay correlated over many rows (105 at this writing)
    kuka = _rms(ext)
    for name, joints in CLAIMED.items():
        ours = _rms(tau - results[name].predicted)
        for j in joints:
            k = JOINTS.index(j)
            assert ours[k] < kuka[k], (name, j, ours[k], kuka[k])


def test_low_passed_held_out_rms_below_kukas(med7, held_out):
    robot, q, tau, ext = med7
    _, results = held_out
    kuka = _rms(low_pass(ext))
    for name, joints in CLAIMED_LOW_PASSED.items():
        ours = _rms(low_pass(tau - results[name].predicted))
        for j in joints:
            k = JOINTS.index(j)
            assert ours[k] < kuka[k], (name, j, ours[k], kuka[k])


def test_inertia_term_gives_the_sample_interval_and_correlated_residuals(med7):
    """``kappa = 1 / dt^2`` of the ``static + inertia`` fit on every row: negative, as the log's
    torques are the negative of the model's (their correlation with the URDF's gravity torques
    is -0.99 on A2), and ``dt = |kappa|^-1/2`` within three standard deviations of 10 ms, a 100
    Hz log (the rate is not stated with the data: this is the hypothesis the fit supports).
    The residuals are correlated in time, so the covariance is the HAC one."""
    robot, q, tau, _ = med7
    est = dynid.identify_static(robot, q, tau, inertia=True)
    assert est.covariance_kind == "hac"
    k = est.names.index("inertia.kappa")
    kappa, sd = float(est.base_parameters[k]), float(np.sqrt(est.base_covariance[k, k]))
    assert kappa < 0
    dt, dt_sd = abs(kappa) ** -0.5, 0.5 * abs(kappa) ** -1.5 * sd
    assert abs(dt - 0.01) < 3 * dt_sd, (dt, dt_sd)
