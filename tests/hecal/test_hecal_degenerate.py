"""Degenerate and malformed input: every checked entry point refuses it with a clear error.

Entry points: ``hecal.batch.solve_axxb`` (motions), ``hecal.batch.solve_axzb`` (absolute poses) and
``hecal.calibrate_hand_eye`` (OpenCV's inputs). Independent reference for the planar case: the
truth, against which OpenCV's ``cv2.calibrateHandEye`` is shown to return a silently wrong answer
on the same poses while ours raises and names the unobservable axis.
"""

import cv2
import numpy as np
import pytest
from _hecal import arrays
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import hecal
import robocal
from hecal.checks.diagnostics import check_observability, motion_diagnostics

N = 8  # absolute poses per problem (OpenCV needs >= 3)


def pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rotz(a):
    return Rotation.from_rotvec([0.0, 0.0, a]).as_matrix()


def truth(seed=0):
    rng = np.random.default_rng(seed)
    X = pose(Rotation.random(random_state=seed).as_matrix(), [0.05, -0.03, 0.15])  # T_gripper_cam
    Z = pose(Rotation.random(random_state=seed + 100).as_matrix(), [0.9, 0.2, 0.1])  # T_base_target
    return rng, X, Z


def planar_robot(rng, n=N):
    """SCARA-like motion: every gripper pose turns about the base z axis at a fixed height."""
    return np.stack(
        [
            pose(rotz(a), [x, y, 0.4])
            for a, x, y in zip(
                rng.uniform(-1.5, 1.5, n), *rng.uniform(-0.3, 0.3, (2, n)), strict=True
            )
        ]
    )


def eye_in_hand_data(T_base_gripper, X, Z):
    """OpenCV's eye-in-hand inputs: ``T_cam_target = X^-1 T_base_gripper^-1 Z``."""
    return np.linalg.inv(X) @ np.linalg.inv(T_base_gripper) @ Z


def general_robot(rng, n=N, max_angle=np.pi):
    rv = Rotation.random(n, random_state=rng.integers(1 << 31)).as_rotvec()
    rv *= (rng.uniform(0, max_angle, n) / np.linalg.norm(rv, axis=1))[:, None]
    return np.stack(
        [
            pose(Rotation.from_rotvec(r).as_matrix(), rng.uniform(-0.3, 0.3, 3) + [0.7, 0, 0.5])
            for r in rv
        ]
    )


def motions(A, B, pairs="consecutive"):
    """``A_i^-1 A_j`` for consecutive or all ``i < j`` (numpy: no JAX dispatch in these tests)."""
    A, B = np.asarray(A), np.asarray(B)
    n = A.shape[-3]
    i, j = (np.arange(n - 1), np.arange(1, n)) if pairs == "consecutive" else np.triu_indices(n, 1)
    return (
        np.linalg.inv(A[..., i, :, :]) @ A[..., j, :, :],
        np.linalg.inv(B[..., i, :, :]) @ B[..., j, :, :],
    )


# --- planar motion -----------------------------------------------------------------------------


def test_planar_motion_is_refused_everywhere_and_names_the_axis():
    rng, X, Z = truth()
    Tbg = planar_robot(rng)
    Tct = eye_in_hand_data(Tbg, X, Z)
    A, B = arrays(hecal.eye_in_hand(Tbg, Tct))
    Am, Bm = motions(A, B)
    # the motions of the hand turn about its z axis, the unobservable direction of t_X
    with pytest.raises(ValueError, match=r"planar motion.*n = \[ ?-?0\.?,? +-?0\.?,? +1\.?\]") as e:
        hecal.batch.solve_axxb(Am, Bm)
    assert "translation of X along n is not observable" in str(e.value)
    for method in hecal.batch.AXXB_METHODS:
        with pytest.raises(ValueError, match="planar motion"):
            hecal.batch.solve_axxb(Am, Bm, method=method)
        with pytest.raises(ValueError, match="planar motion"):
            hecal.calibrate_hand_eye(Tbg, Tct, setup="eye_in_hand", method=method)
    for method in hecal.batch.AXZB_METHODS:
        with pytest.raises(ValueError, match="planar motion"):
            hecal.batch.solve_axzb(A, B, method=method)
    d = motion_diagnostics(Am, Bm)
    assert d.axis_spread < 1e-12
    np.testing.assert_allclose(np.abs(d.principal_axis), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(np.abs(d.weakest_translation_direction), [0, 0, 1], atol=1e-9)
    assert d.translation_sv[-1] < 1e-12 and d.rotation_sv[-2] < 1e-12


def test_noisy_planar_motion_is_refused_too():
    rng, X, Z = truth(1)
    Tbg = planar_robot(rng, 12)
    Tct = eye_in_hand_data(Tbg, X, Z)
    noise = Rotation.from_rotvec(rng.normal(scale=1e-3, size=(12, 3))).as_matrix()
    Tct[:, :3, :3] = Tct[:, :3, :3] @ noise  # 0.06 deg of camera noise
    with pytest.raises(ValueError, match="planar motion.*set by the noise"):
        hecal.calibrate_hand_eye(Tbg, Tct, method="park")


def test_opencv_is_silently_wrong_on_the_same_planar_data():
    rng, X, Z = truth()
    Tbg = planar_robot(rng)
    Tct = eye_in_hand_data(Tbg, X, Z)
    Rg, tg = hecal.to_opencv(Tbg)
    Rc, tc = hecal.to_opencv(Tct)
    cv_methods = {
        "tsai": cv2.CALIB_HAND_EYE_TSAI,
        "park": cv2.CALIB_HAND_EYE_PARK,
        "horaud": cv2.CALIB_HAND_EYE_HORAUD,
        "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
        "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }
    wrong = {}
    for name, flag in cv_methods.items():
        try:
            R, t = cv2.calibrateHandEye(Rg, tg, Rc, tc, method=flag)
        except cv2.error as err:  # OpenCV 5.1's Andreff stops on a singular matrix
            wrong[name] = f"raised {str(err).split('error: ')[-1][:60]}"
            continue
        ok = np.isfinite(R).all() and np.isfinite(t).all()
        rot_err = np.degrees(Rotation.from_matrix(R.T @ X[:3, :3]).magnitude()) if ok else np.inf
        trans_err = np.linalg.norm(t.ravel() - X[:3, 3]) if ok else np.inf
        wrong[name] = (rot_err, trans_err)
        # far from the truth (or not finite): 1 degree or 1 cm at least
        assert rot_err > 1.0 or trans_err > 0.01, (name, rot_err, trans_err)
    print("OpenCV on planar data (rotation error deg, translation error m):", wrong)
    silent = [k for k, v in wrong.items() if not isinstance(v, str)]
    assert len(silent) >= 3, wrong  # most methods return a wrong answer without complaint
    for name in cv_methods:
        with pytest.raises(ValueError, match="planar motion"):
            hecal.calibrate_hand_eye(Tbg, Tct, method=name)
    # the same robot with its last pose tilted out of the plane: OpenCV and ours find the truth
    Tbg2 = Tbg.copy()
    Tbg2[-1] = Tbg[-1] @ pose(Rotation.from_rotvec([0.4, 0.3, 0]).as_matrix(), [0, 0, 0.05])
    Tct2 = eye_in_hand_data(Tbg2, X, Z)
    ours = np.asarray(hecal.calibrate_hand_eye(Tbg2, Tct2, method="park"))
    np.testing.assert_allclose(ours, X, atol=1e-9)
    R, t = cv2.calibrateHandEye(
        *hecal.to_opencv(Tbg2), *hecal.to_opencv(Tct2), method=cv2.CALIB_HAND_EYE_PARK
    )
    np.testing.assert_allclose(R, X[:3, :3], atol=1e-6)
    np.testing.assert_allclose(t.ravel(), X[:3, 3], atol=1e-6)


# --- pure translation ----------------------------------------------------------------------


def test_pure_translation_is_refused():
    rng, X, Z = truth(2)
    Tbg = np.stack([pose(np.eye(3), rng.uniform(-0.3, 0.3, 3)) for _ in range(N)])
    Tct = eye_in_hand_data(Tbg, X, Z)
    A, B = arrays(hecal.eye_in_hand(Tbg, Tct))
    Am, Bm = motions(A, B)
    for fn in (
        lambda: hecal.batch.solve_axxb(Am, Bm),
        lambda: hecal.batch.solve_axzb(A, B),
        lambda: hecal.calibrate_hand_eye(Tbg, Tct),
    ):
        with pytest.raises(
            ValueError, match="pure translation.*translation of X is not observable"
        ):
            fn()


def test_rotations_below_the_noise_are_refused():
    rng, X, Z = truth(3)
    Tbg = np.stack(
        [
            pose(
                Rotation.from_rotvec(rng.normal(scale=1e-4, size=3)).as_matrix(),
                rng.uniform(-0.3, 0.3, 3),
            )
            for _ in range(N)
        ]
    )
    Tct = eye_in_hand_data(Tbg, X, Z)
    noise = Rotation.from_rotvec(rng.normal(scale=2e-3, size=(N, 3))).as_matrix()
    Tct[:, :3, :3] = Tct[:, :3, :3] @ noise  # noise 20x larger than the rotations
    with pytest.raises(ValueError, match="too small for the noise.*set by the noise"):
        hecal.calibrate_hand_eye(Tbg, Tct)


# --- all rotation axes parallel (screw motion about one axis) ------------------------------


def test_parallel_axes_are_refused_and_the_axis_is_given():
    rng, X, _ = truth(4)
    n = Rotation.random(random_state=7).as_matrix()[:, 0]  # a generic common axis
    Am = np.stack(
        [
            pose(Rotation.from_rotvec(a * n).as_matrix(), rng.normal(size=3))
            for a in rng.uniform(0.2, 2.5, N)
        ]
    )
    Bm = np.linalg.inv(X) @ Am @ X
    with pytest.raises(ValueError, match="planar motion") as e:
        hecal.batch.solve_axxb(Am, Bm)
    msg = str(e.value)
    got = np.array([float(v) for v in msg.split("n = [")[1].split("]")[0].split(",")])
    assert abs(abs(got @ n) - 1) < 1e-4, (got, n)


def test_only_one_informative_motion_is_refused():
    rng, X, _ = truth(5)
    Am = np.stack([pose(np.eye(3), rng.normal(size=3)) for _ in range(N)])
    Am[3, :3, :3] = Rotation.from_rotvec([0.3, 0.2, 0.1]).as_matrix()
    Bm = np.linalg.inv(X) @ Am @ X
    with pytest.raises(ValueError, match="pure translation|too few informative motions"):
        hecal.batch.solve_axxb(Am, Bm)


# --- malformed input -------------------------------------------------------------------------


def test_malformed_input_is_refused_at_every_entry_point():
    rng, X, Z = truth(6)
    Tbg = general_robot(rng)
    Tct = eye_in_hand_data(Tbg, X, Z)
    A, B = arrays(hecal.eye_in_hand(Tbg, Tct))
    A, B = np.asarray(A), np.asarray(B)
    Am, Bm = motions(A, B)
    nan = Tct.copy()
    nan[2, 1, 3] = np.nan
    skew = Tct.copy()
    skew[4, :3, :3] *= 1.02
    mirror = Tct.copy()
    mirror[1, :3, 0] *= -1  # orthogonal but det = -1
    for bad, what in ((nan, "NaN"), (skew, "not orthonormal"), (mirror, "not orthonormal")):
        with pytest.raises(ValueError, match=what):
            hecal.calibrate_hand_eye(Tbg, bad)
        with pytest.raises(ValueError, match=what):
            hecal.batch.solve_axzb(A, np.linalg.inv(bad))
    with pytest.raises(ValueError, match="NaN"):
        hecal.batch.solve_axxb(np.where(np.arange(4) == 3, np.nan, Am), Bm)
    # mismatched lengths
    with pytest.raises(ValueError, match="shape"):
        hecal.batch.solve_axxb(Am, Bm[:-1])
    with pytest.raises(ValueError, match="shape"):
        hecal.batch.solve_axzb(A, B[:-1])
    with pytest.raises(ValueError, match="shape"):
        hecal.calibrate_hand_eye(Tbg, Tct[:-1])
    # too few poses / motions
    with pytest.raises(ValueError, match="at least 2"):
        hecal.batch.solve_axxb(Am[:1], Bm[:1])
    with pytest.raises(ValueError, match="at least 3"):
        hecal.batch.solve_axzb(A[:2], B[:2])
    with pytest.raises(ValueError, match="at least 3"):
        hecal.calibrate_hand_eye(Tbg[:2], Tct[:2])
    # wrong shapes
    with pytest.raises(ValueError, match=r"\(\.\.\., (N, )?4, 4\)"):
        hecal.batch.solve_axxb(Am[..., :3, :], Bm[..., :3, :])


def test_a_batch_names_the_degenerate_problem():
    rng, X, Z = truth(7)
    Tbg = np.stack([general_robot(rng) for _ in range(5)] + [planar_robot(rng)])  # batch of 6
    Tct = eye_in_hand_data(Tbg, X, Z)
    with pytest.raises(ValueError, match=r"planar motion \(problem \(5,\) of the batch\)"):
        hecal.calibrate_hand_eye(Tbg, Tct)
    with pytest.raises(ValueError, match=r"planar motion \(problem \(1, 2\) of the batch\)"):
        hecal.calibrate_hand_eye(Tbg.reshape(2, 3, N, 4, 4), Tct.reshape(2, 3, N, 4, 4))
    # the five good problems pass the check (solving batches: tests/hecal/test_hecal_solvers.py)
    check_observability(*motions(Tbg[:5], np.linalg.inv(Tct[:5]), pairs="all"))


# --- what must NOT be refused ---------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_small_real_rotations_with_tracker_noise_are_accepted(dtype):
    """Few-degree rotations, 0.25 mm / 0.02 deg of tracker noise (the seed's rig): accepted."""
    rng, X, Z = truth(8)
    for _ in range(20):
        Tbg = general_robot(rng, N, max_angle=np.deg2rad(3.0))
        Tct = eye_in_hand_data(Tbg, X, Z)
        noise = Rotation.from_rotvec(rng.normal(scale=np.deg2rad(0.02), size=(N, 3))).as_matrix()
        Tct[:, :3, :3] = Tct[:, :3, :3] @ noise
        Tct[:, :3, 3] += rng.normal(scale=2.5e-4, size=(N, 3))
        for pairs in ("consecutive", "all"):
            Am, Bm = motions(Tbg, np.linalg.inv(Tct), pairs)
            check_observability(Am.astype(dtype), Bm.astype(dtype))
    if dtype == np.float64:  # and it solves to a sensible answer (float32 solving: solver tests)
        Xh = np.asarray(hecal.calibrate_hand_eye(Tbg, Tct, method="park"))
        assert np.degrees(Rotation.from_matrix(Xh[:3, :3].T @ X[:3, :3]).magnitude()) < 2.0


def test_min_angle_lets_the_user_demand_more_rotation():
    rng, X, Z = truth(9)
    Tbg = general_robot(rng, 10, max_angle=np.deg2rad(3.0))
    Am, Bm = motions(*arrays(hecal.eye_in_hand(Tbg, eye_in_hand_data(Tbg, X, Z))))
    check_observability(Am, Bm)
    with pytest.raises(ValueError, match="pure translation"):
        check_observability(Am, Bm, min_angle=np.deg2rad(30.0))


# --- the check's building blocks -----------------------------------------------------------


def test_rotation_vectors_match_scipy_at_every_angle():
    rng = np.random.default_rng(10)
    axis = rng.normal(size=(600, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.concatenate(
        [
            10 ** rng.uniform(-12, -1, 200),
            rng.uniform(0.1, 3.0, 200),
            np.pi - 10 ** rng.uniform(-12, -1, 200),
        ]
    )
    R = Rotation.from_rotvec(axis * ang[:, None]).as_matrix()
    w = robocal.se3.rotation_vectors(R)
    np.testing.assert_allclose(Rotation.from_rotvec(w).as_matrix(), R, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), ang, atol=1e-12)
    assert w.dtype == np.float64
    assert robocal.se3.rotation_vectors(R.astype(np.float32)).dtype == np.float32


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    seed=st.integers(0, 10_000),
)
def test_property_planar_motion_about_any_axis_is_refused_with_that_axis(axis, seed):
    rng = np.random.default_rng(seed)
    n = np.array(axis) / np.linalg.norm(axis)
    X = pose(Rotation.random(random_state=seed).as_matrix(), rng.normal(size=3) * 0.1)
    Am = np.stack(
        [
            pose(Rotation.from_rotvec(a * n).as_matrix(), rng.normal(size=3))
            for a in rng.uniform(0.1, 3.0, 6)
        ]
    )
    Bm = np.linalg.inv(X) @ Am @ X
    with pytest.raises(ValueError, match="planar motion") as e:
        check_observability(Am, Bm)
    side = str(e.value).split("in the frame of ")[1][0]
    got = np.array([float(v) for v in str(e.value).split("n = [")[1].split("]")[0].split(",")])
    expected = n if side == "A" else X[:3, :3].T @ n  # the axis of B_k = X^-1 A_k X is R_X^T n
    assert abs(abs(got @ expected) - 1) < 1e-3
    # one motion about another axis makes X observable: the same stacks then pass
    tilt = pose(
        Rotation.from_rotvec(0.3 * np.cross(n, rng.normal(size=3))).as_matrix(), [0, 0, 0.1]
    )
    Am[2] = Am[2] @ tilt
    Bm[2] = np.linalg.inv(X) @ Am[2] @ X
    check_observability(Am, Bm)
