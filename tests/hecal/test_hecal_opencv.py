"""Our closed-form solvers against OpenCV (``cv2.calibrateHandEye``, ``calibrateRobotWorldHandEye``)
on the same poses.

Conventions, checked here on noise-free data first: OpenCV's ``R_gripper2base`` is our
``T_base_gripper`` (it maps gripper coordinates to base coordinates), ``R_target2cam`` is
``T_cam_target``; eye-in-hand returns ``T_gripper_cam``; for eye-to-hand OpenCV is given
``T_gripper_base`` and returns ``T_base_cam``. ``calibrateRobotWorldHandEye(T_cam_world,
T_gripper_base)`` returns ``(T_world_base, T_cam_gripper)``.

Tolerances: where the algorithm is the same (Park, Horaud, Andreff, Daniilidis, Shah, Li) we use
the same pairs (``calibrate_hand_eye`` defaults to OpenCV's all ``i < j`` pairs), so the two
results differ only by floating-point rounding in a different order of operations (normal
equations vs SVD): observed 1e-15 to 1e-12, asserted at 1e-9 (rad-scale matrix entries and m)
on noisy data, far below the noise effect (1e-3).

Differences by design (documented in ``hecal.closed_form.axxb``): ``"tsai"`` solves Tsai-Lenz's
equations in a pre-rotated frame (so X at 180 degrees works) and keeps every motion, while OpenCV >=
4.10 drops motions turning by less than 17.2 or more than 116.4 degrees; ``"tsai_plain"`` (the
unrotated form) matches OpenCV when no motion is dropped. ``"chou"`` and ``"dornaika"`` have no
OpenCV counterpart.
"""

import numpy as np
import pytest
from _hecal import arrays
from _rigid import pose as _pose
from _rigid import rot as _rot

import hecal
from hecal.closed_form import axxb
from robocal import lie

cv2 = pytest.importorskip("cv2")

CV_AXXB = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
CV_AXZB = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
N = 8  # as in tests/hecal/test_hecal_solvers.py (same compiled kernels)
SAME = 1e-9


def _noisy(rng, T, rot_std, trans_std):
    """Right perturbation ``T exp(xi)`` (hecal.data.synthetic's convention), per pose."""
    out = T.copy()
    for k in range(T.shape[0]):
        w = rng.normal(size=3) * rot_std
        out[k] = T[k] @ _pose(_rot(rng, np.linalg.norm(w), w), rng.normal(size=3) * trans_std)
    return out


def _seed_rig(seed=0, max_angle=np.deg2rad(60), noise=(1e-3, 1e-3), n=N):
    """The seed's rig (eye-to-hand): ``A = T_base_gripper``, ``B = T_cam_target = Z^-1 A X``."""
    rng = np.random.default_rng(seed)
    X = _pose(_rot(rng, rng.uniform(0, np.pi)), rng.normal(size=3) * 0.1)  # T_gripper_target
    Z = _pose(_rot(rng, rng.uniform(0, np.pi)), [1.5, 0.3, 0.4])  # T_base_cam
    nominal = _pose(np.eye(3), [0.7, 0.0, 0.5])
    A = np.stack(
        [
            nominal @ _pose(_rot(rng, rng.uniform(0, max_angle)), rng.uniform(-0.2, 0.2, 3))
            for _ in range(n)
        ]
    )
    B = np.linalg.inv(Z) @ A @ X
    if noise is not None:
        A = _noisy(rng, A, noise[0] / 10, noise[1] / 10)
        B = _noisy(rng, B, *noise)
    return A, B, X, Z


def _cv_hand_eye(T_gripper2base, T_target2cam, method):
    R, t = cv2.calibrateHandEye(
        list(T_gripper2base[:, :3, :3]),
        list(T_gripper2base[:, :3, 3:]),
        list(T_target2cam[:, :3, :3]),
        list(T_target2cam[:, :3, 3:]),
        method=CV_AXXB[method],
    )
    return _pose(R, t.ravel())


def _setup_arrays(setup, A, B, X, Z):
    """Inputs in our names and OpenCV's, and the true answer, for a setup."""
    if setup == "eye_in_hand":  # camera on the gripper: T_cam_target = B^-1, answer T_gripper_cam
        T_cam_target = np.linalg.inv(B)
        return A, T_cam_target, A, T_cam_target, X
    # eye to hand: OpenCV takes T_gripper_base, answer T_base_cam
    return A, B, np.linalg.inv(A), B, Z


def _same(T1, T2, tol=SAME):
    return float(lie.rotation_error(T1, T2)) < tol and float(lie.translation_error(T1, T2)) < tol


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("method", ["park", "horaud", "andreff", "daniilidis"])
def test_same_algorithm_matches_opencv_on_noisy_data(method, setup):
    A, B, X, Z = _seed_rig(seed=1)
    Tbg, Tct, cv_g2b, cv_t2c, truth = _setup_arrays(setup, A, B, X, Z)
    ours = np.asarray(hecal.calibrate_hand_eye(Tbg, Tct, setup=setup, method=method))
    theirs = _cv_hand_eye(cv_g2b, cv_t2c, method)
    np.testing.assert_allclose(ours, theirs, atol=SAME)
    assert 1e-5 < float(lie.rotation_error(ours, truth)) < 2e-2  # noise really matters here


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("method", list(CV_AXXB))
def test_conventions_noise_free_full_range(method, setup):
    """Every OpenCV method and ours return the same transform, the truth, on exact data."""
    if method == "tsai":  # OpenCV keeps only motions of 17-116 degrees: give it those
        A, B, X, Z = _tsai_friendly(noise=None)
    else:
        A, B, X, Z = _seed_rig(seed=2, max_angle=np.pi, noise=None)
    Tbg, Tct, cv_g2b, cv_t2c, truth = _setup_arrays(setup, A, B, X, Z)
    ours = hecal.calibrate_hand_eye(Tbg, Tct, setup=setup, method=method)
    theirs = _cv_hand_eye(cv_g2b, cv_t2c, method)
    assert _same(ours, truth), method
    assert _same(theirs, truth, 1e-7), method


def _tsai_friendly(noise=(1e-3, 1e-3)):
    """Poses whose every pair turns by 20-110 degrees (none dropped by OpenCV's Tsai)."""
    for seed in range(1000):
        A, B, X, Z = _seed_rig(seed=seed, max_angle=np.deg2rad(100), noise=noise)
        Am, _ = hecal.batch.relative_motions(A, B, "all")
        ang = np.rad2deg(np.asarray(lie.rotation_angle(Am[..., :3, :3])))
        if ang.min() > 20 and ang.max() < 110:
            return A, B, X, Z
    raise AssertionError("no suitable seed")


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_tsai_plain_matches_opencv_and_ours_differs_by_the_noise_only(setup):
    A, B, X, Z = _tsai_friendly()
    Tbg, Tct, cv_g2b, cv_t2c, truth = _setup_arrays(setup, A, B, X, Z)
    theirs = _cv_hand_eye(cv_g2b, cv_t2c, "tsai")
    # the same motions, in OpenCV's order and direction, as calibrate_hand_eye builds them
    P, Q = (
        (Tbg, np.linalg.inv(Tct))
        if setup == "eye_in_hand"
        else (np.linalg.inv(Tbg), np.linalg.inv(Tct))
    )
    Am, Bm = hecal.batch.relative_motions(P[::-1], Q[::-1], "all")
    np.testing.assert_allclose(axxb.solve(Am, Bm, "tsai_plain"), theirs, atol=SAME)
    ours = hecal.calibrate_hand_eye(Tbg, Tct, setup=setup, method="tsai")
    e_ours = float(lie.rotation_error(ours, truth))
    e_cv = float(lie.rotation_error(theirs, truth))
    # same estimator up to the frame of the Gibbs vector: the difference is a fraction of the error
    assert float(lie.rotation_error(ours, theirs)) < 0.5 * max(e_ours, e_cv)
    assert e_ours < 2 * e_cv


def test_opencv_tsai_fails_silently_with_small_rotations_ours_does_not():
    """The default study's 10-degree rotations: OpenCV drops every motion (< 17.2 deg) and returns
    the identity with only a log message; ours recovers X exactly on noise-free data."""
    A, B, X, Z = _seed_rig(seed=3, max_angle=np.deg2rad(10), noise=None)
    theirs = _cv_hand_eye(A, np.linalg.inv(B), "tsai")  # eye in hand
    ours = hecal.calibrate_hand_eye(A, np.linalg.inv(B), method="tsai")
    assert _same(ours, X)
    assert float(lie.rotation_error(theirs, X)) > 1e-2  # OpenCV's answer is not X


@pytest.mark.parametrize("method", list(CV_AXZB))
def test_solve_axzb_matches_calibrate_robot_world_hand_eye(method):
    A, B, X, Z = _seed_rig(seed=4)
    # Read A X = Z B as a camera on the gripper (T_gripper_cam = X) seeing a world target
    # (T_base_world = Z): T_base_gripper = A, T_cam_world = B^-1.
    T_base_gripper, T_cam_world = A, np.linalg.inv(B)
    T_gripper_base = np.linalg.inv(T_base_gripper)
    out = cv2.calibrateRobotWorldHandEye(
        list(T_cam_world[:, :3, :3]),
        list(T_cam_world[:, :3, 3:]),
        list(T_gripper_base[:, :3, :3]),
        list(T_gripper_base[:, :3, 3:]),
        method=CV_AXZB[method],
    )
    cv_base2world, cv_gripper2cam = _pose(out[0], out[1].ravel()), _pose(out[2], out[3].ravel())
    Xe, Ze = hecal.batch.solve_axzb(
        *arrays(hecal.robot_world(T_base_gripper, T_cam_world)), method=method
    )
    np.testing.assert_allclose(Xe, cv_base2world, atol=SAME)
    np.testing.assert_allclose(Ze, cv_gripper2cam, atol=SAME)
    # and they are what the docstring says: X = T_world_base, Z = T_cam_gripper
    assert float(lie.rotation_error(Xe, np.linalg.inv(Z))) < 2e-2
    assert float(lie.rotation_error(Ze, np.linalg.inv(X))) < 2e-2
