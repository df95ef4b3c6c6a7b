"""Bad input that already gets a clear error, as a table: how the input is made, the error class,
and the words its message must hold (the problem and, where there is one, the fix). Every row
is refused before anything is compiled, so the table costs seconds; the cases that need the
data's fit to be told apart (swapped files, units, quaternion order, noise in degrees) are in
``tests/hecal/test_hecal_bad_input.py``, dynid's units, non-finite values and clocks in
``tests/dynid/test_dynid_bad_input.py``, the caches in ``tests/hecal/test_hecal_programs.py`` and
the shared results folders in ``tests/experiments/test_experiments_store_safety.py``."""

import jax
import numpy as np
import pytest

import dynid
import hecal
from experiments.spec import spec_from_dict
from hecal.data import synthetic

NOISE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=1e-3, trans_B=1e-3)


@pytest.fixture(scope="module")
def poses():
    p = synthetic.sample_problem(jax.random.PRNGKey(0), 12, **NOISE)
    return np.asarray(p.A), np.asarray(p.B), hecal.NoiseModel(**NOISE)


def _log(n_joints=6, rows=100, **change):
    kw = dict(
        t=np.arange(rows) * 0.01, q=np.zeros((rows, n_joints)), tau=np.zeros((rows, n_joints))
    )
    kw.update(change)
    return dynid.JointLog(**kw)


def _bottom_row(A):
    A = A.copy()
    A[3, 3, 3] = 0.5
    return A


CASES = {
    "pose lists of different lengths": (
        lambda A, B, n: hecal.eye_to_hand(A, B[:-1], noise=n),
        ValueError, ("shape (12, 4, 4)", "(11, 4, 4)", "one to one"),
    ),
    "3x3 matrices for poses": (
        lambda A, B, n: hecal.eye_to_hand(A[:, :3, :3], B, noise=n),
        ValueError, ("(..., N, 4, 4)", "(12, 3, 3)"),
    ),
    "a pose whose bottom row is not [0 0 0 1]": (
        lambda A, B, n: hecal.eye_to_hand(_bottom_row(A), B, noise=n),
        ValueError, ("pose (3,)", "bottom row", "[0, 0, 0, 1]"),
    ),
    "too few poses": (
        lambda A, B, n: hecal.eye_to_hand(A[:1], B[:1], noise=n),
        ValueError, ("1 pose pairs", "at least 3"),
    ),
    "a negative noise": (
        lambda A, B, n: hecal.NoiseModel(rot_A=-1.0),
        ValueError, ("rot_A", ">= 0", "-1.0"),
    ),
    "a NaN noise": (
        lambda A, B, n: hecal.NoiseModel(trans_B=float("nan")),
        ValueError, ("trans_B", "NaN"),
    ),
    "an unknown closed form": (
        lambda A, B, n: hecal.calibrate(hecal.eye_to_hand(A, B, noise=n), method="nope"),
        ValueError, ("method='nope'", "shah", "park"),
    ),
    "an unknown robust loss": (
        lambda A, B, n: hecal.calibrate(hecal.eye_to_hand(A, B, noise=n), robust="nope"),
        ValueError, ("robust='nope'", "huber", "ransac"),
    ),
    "a missing pose file": (
        lambda A, B, n: hecal.read_pose_csv("/nonexistent/robot.csv"),
        FileNotFoundError, ("/nonexistent/robot.csv",),
    ),
    "an unknown quaternion order": (
        lambda A, B, n: hecal.read_pose_csv("/dev/null", quat_order="abcd"),
        ValueError, ("quat_order='abcd'", "xyzw", "wxyz"),
    ),
    "an unknown unit": (
        lambda A, B, n: hecal.read_pose_csv("/dev/null", units="km"),
        ValueError, ("units='km'", "'m'", "'mm'"),
    ),
    "a joint log whose columns have other lengths": (
        lambda A, B, n: _log(q=np.zeros((99, 6))),
        ValueError, ("q must be (T, n)", "T = 100", "(99, 6)"),
    ),
    "a joint log whose time runs backwards": (
        lambda A, B, n: _log(t=np.arange(100.0)[::-1]),
        ValueError, ("timestamps decrease at row 1", "sort the log"),
    ),
    "a log of 5 joints for a 6-joint robot": (
        lambda A, B, n: dynid.identify(dynid.models.tx90(), _log(n_joints=5)),
        ValueError, ("(100, 5)", "6 joints", "joint-count mismatch"),
    ),
    "an unknown identification method": (
        lambda A, B, n: dynid.identify(dynid.models.tx90(), _log(), method="nope"),
        ValueError, ("'ols'", "'wls'", "'physical'", "'nope'"),
    ),
    "an unknown key in a sweep specification": (
        lambda A, B, n: spec_from_dict({"name": "x", "nope": 1}),
        ValueError, ("unknown key(s) nope", "Known keys"),
    ),
    "a sweep name that is a path": (
        lambda A, B, n: spec_from_dict({"name": "../x"}),
        ValueError, ("'../x'", "path separator", "plain name"),
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_refused_with_its_problem_named(poses, case):
    make, error, words = CASES[case]
    with pytest.raises(error) as info:
        make(*poses)
    message = str(info.value)
    missing = [w for w in words if w not in message]
    assert not missing, f"{case}: {missing} not in {message!r}"
