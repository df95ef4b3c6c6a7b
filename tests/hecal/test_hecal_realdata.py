"""Hand-eye calibration on data nobody here generated: the ethz robot-arm recordings.

``shared/data/handeye/ethz_robot_arm_{real,sim}`` (ethz-asl/hand_eye_calibration). Their README
names the files ``poses_B_H`` (hand in robot base) and ``poses_W_E`` (camera / eye in the target
world frame), so ``A_i = T_B_H``, ``B_i = T_W_E``, ``A_i X = Z B_i`` with ``X = T_H_E``; in
OpenCV's eye-in-hand terms ``T_cam_target = T_W_E^-1``. The tests establish that direction
empirically, pair the streams (SE(3) interpolation + estimated clock offset), calibrate with every
method on small subsets of poses (8 poses = 28 pairs, the shape the solver tests compile) and
check the agreement between methods, with OpenCV on the same poses, and across subsets. The full
numbers (60 poses) come from ``python -m experiments.validation.hecal_ethz``.
"""

import cv2
import numpy as np
import pytest

import hecal
from robocal.se3 import rotation_vectors

N = 8


def rot_deg(R1, R2):
    return np.degrees(np.linalg.norm(rotation_vectors(np.swapaxes(R1, -1, -2) @ R2), axis=-1))


def all_pairs(A, B):
    i, j = np.triu_indices(len(A), 1)
    return np.linalg.inv(A[i]) @ A[j], np.linalg.inv(B[i]) @ B[j]


def residuals(A, B, X):
    Am, Bm = all_pairs(A, B)
    L, R = Am @ X, X @ Bm
    return rot_deg(L[:, :3, :3], R[:, :3, :3]), 1e3 * np.linalg.norm(
        L[:, :3, 3] - R[:, :3, 3], axis=1
    )


@pytest.fixture(scope="module")
def streams(shared_data):
    root = shared_data / "handeye"
    real = (
        *hecal.read_pose_csv(root / "ethz_robot_arm_real" / "hand_base_link_sr300_hinge.csv"),
        *hecal.read_pose_csv(root / "ethz_robot_arm_real" / "eye_target_ir.csv"),
    )
    with pytest.raises(ValueError, match="does not increase strictly"):
        hecal.read_pose_csv(root / "ethz_robot_arm_sim" / "hand.csv")
    sim = (
        *hecal.read_pose_csv(root / "ethz_robot_arm_sim" / "hand.csv", sort=True),
        *hecal.read_pose_csv(root / "ethz_robot_arm_sim" / "eye.csv", sort=True),
    )
    return {"real": real, "sim": sim}


@pytest.fixture(scope="module")
def paired(streams):
    out = {}
    for name, (th, H, te, E) in streams.items():
        est = hecal.data.pairing.estimate_time_offset(th, H, te, E, search=0.5)
        out[name] = (est, hecal.pair_streams(th, H, te, E, time_offset=est.offset))
    return out


def subsets(p, k=3):
    """``k`` disjoint sets of ``N`` poses, each spread over the whole recording."""
    n = len(p.t)
    base = np.linspace(0, n - 1 - 3 * k, N).round().astype(int)
    return [(p.A[base + s], p.B[base + s]) for s in range(0, k * 3, 3)]


def test_files_are_read_as_documented(streams):
    th, H, te, E = streams["real"]
    assert (len(th), len(te)) == (2817, 1703)  # the row counts given in shared/data/README.md
    th, H, te, E = streams["sim"]
    assert (len(th), len(te)) == (3488 - 1364, 1067 - 2)  # exact repeats dropped by sort=True
    for _, T, _, T2 in streams.values():
        assert np.abs(T[:, 3, :3]).max() == 0 and np.isfinite(T2).all()


@pytest.mark.parametrize("name", ["real", "sim"])
def test_pose_directions_are_established_empirically(paired, name):
    """Only A = T_B_H, B = T_W_E (or both inverted, which solves for Z) gives small residuals."""
    _, p = paired[name]
    A, B = subsets(p)[0]
    inv = np.linalg.inv
    med = {}
    for key, AA, BB in (("as read", A, B), ("B inverted", A, inv(B)), ("A inverted", inv(A), B)):
        X = np.asarray(hecal.batch.solve_axxb(*all_pairs(AA, BB), method="park"))
        med[key] = np.median(residuals(AA, BB, X)[1])  # translation residual (mm)
    assert med["as read"] < med["B inverted"] / 5 and med["as read"] < med["A inverted"] / 5, med


def test_time_offset_is_small_and_improves_the_pairing(streams, paired):
    est, p = paired["real"]
    assert abs(est.offset) < 0.05 and est.correlation > 0.8, est
    est_sim, _ = paired["sim"]
    assert abs(est_sim.offset) < 0.005 and est_sim.correlation > 0.99, est_sim
    # the estimate pairs better than no offset: the angles of A_ij and B_ij agree more closely
    th, H, te, E = streams["real"]
    p0 = hecal.pair_streams(th, H, te, E, time_offset=0.0)

    def mismatch(q):  # motions between camera instants 0.33 s apart, over the whole recording
        Am = np.linalg.inv(q.A[:-10]) @ q.A[10:]
        Bm = np.linalg.inv(q.B[:-10]) @ q.B[10:]
        return float(hecal.motion_diagnostics(Am, Bm).angle_mismatch_deg)

    assert mismatch(p) < mismatch(p0)


def test_real_data_every_method_is_consistent(paired):
    _, p = paired["real"]
    X_all = []
    for A, B in subsets(p):
        Tct = np.linalg.inv(B)
        Xs = {
            m: np.asarray(hecal.calibrate_hand_eye(A, Tct, method=m))
            for m in hecal.batch.AXXB_METHODS
        }
        for m, X in Xs.items():
            r, t = residuals(A, B, X)
            # residuals at the noise level of this camera (~0.5 deg angle mismatch)
            assert np.median(r) < 1.2 and np.median(t) < 20.0, (m, np.median(r), np.median(t))
            assert np.linalg.norm(X[:3, 3]) < 0.1  # the IR camera sits a few cm from the hinge
        # methods agree within the statistical uncertainty of 8 poses of this camera (t_X to
        # 1-3 cm; the 60-pose spread is 0.17 deg / 9 mm); a wrong convention is off by ~0.7 m
        Xp = Xs["park"]
        for m, X in Xs.items():
            assert rot_deg(X[:3, :3], Xp[:3, :3]) < 0.5, m
            assert 1e3 * np.linalg.norm(X[:3, 3] - Xp[:3, 3]) < 30.0, m
        # OpenCV on the same poses: same algorithm, same answer (Tsai differs by design: see
        # hecal.closed_form.axxb, the pre-rotation that makes Tsai work for a 180-degree X)
        for m in ("park", "horaud", "andreff", "daniilidis", "tsai"):
            flag = getattr(cv2, f"CALIB_HAND_EYE_{m.upper()}")
            R, t = cv2.calibrateHandEye(*hecal.to_opencv(A), *hecal.to_opencv(Tct), method=flag)
            tol_r, tol_t = (0.5, 5.0) if m == "tsai" else (1e-6, 1e-6)
            assert rot_deg(Xs[m][:3, :3], R) < tol_r, m
            assert 1e3 * np.linalg.norm(Xs[m][:3, 3] - t.ravel()) < tol_t, m
        X_all.append(Xp)
    # across disjoint subsets of poses
    for X in X_all[1:]:
        assert rot_deg(X[:3, :3], X_all[0][:3, :3]) < 2.0
        assert 1e3 * np.linalg.norm(X[:3, 3] - X_all[0][:3, 3]) < 40.0


def test_sim_data_weak_direction_is_the_one_diagnostics_name(paired):
    """The simulated arm turns mostly about one hand axis: the diagnostics say t_X is weakly
    determined along it, and the calibrations from disjoint subsets indeed scatter along it."""
    _, p = paired["sim"]
    ts, weak = [], []
    for A, B in subsets(p):
        d = hecal.motion_diagnostics(*all_pairs(A, B))
        assert d.condition > 10  # nearly planar, yet observable
        weak.append(d.weakest_translation_direction)
        for m in hecal.batch.AXXB_METHODS:
            X = np.asarray(hecal.calibrate_hand_eye(A, np.linalg.inv(B), method=m))
            r, t = residuals(A, B, X)
            assert np.median(r) < 0.6 and np.median(t) < 15.0, (m, np.median(r), np.median(t))
            ts.append(X[:3, 3])
    ts = np.array(ts)
    scatter_dir = np.linalg.svd(ts - ts.mean(0))[2][0]
    for w in weak:
        assert abs(w @ scatter_dir) > 0.9, (w, scatter_dir)
    # across that direction the estimates agree to a few millimetres
    across = ts - np.outer((ts - ts.mean(0)) @ scatter_dir, scatter_dir)
    assert 1e3 * np.abs(across - across.mean(0)).max() < 10.0


def test_the_convention_guard_finds_the_reading_by_itself(paired):
    """On the real recording, given the files' poses in the wrong setup (camera poses taken for
    OpenCV's T_cam_target, i.e. ``eye_in_hand``), ``calibrate`` refuses and names the reading
    the test above established by hand: the sensor poses as read in ``eye_to_hand`` (within
    ``eye_in_hand``, "sensor poses inverted"; "robot poses inverted" is the same equation with
    both sides inverted, ``A^-1 Z = X B^-1``, and fits equally: either may be named first, and
    the message names ``hecal.eye_to_hand``). ``diagnose`` ranks that pair first, and the right
    setup calibrates without complaint."""
    same = {"sensor poses inverted", "robot poses inverted"}
    _, p = paired["real"]
    A, B = subsets(p)[0]
    with pytest.raises(hecal.InconsistentDataError) as e:
        hecal.calibrate(hecal.eye_in_hand(A, B))
    assert e.value.reading in same and "hecal.eye_to_hand" in str(e.value), str(e.value)
    table = hecal.diagnose(A, B, setup="eye_in_hand")
    assert {r.name for r in table.readings[:2]} == same and table.inverted_fits()
    assert table.readings[1].chi2_dof < 1e-2 * table.given().chi2_dof
    right = hecal.diagnose(A, B, setup="eye_to_hand")
    assert right.best.name in ("as given", "both inverted") and not right.inverted_fits()
    est = hecal.calibrate(hecal.eye_to_hand(A, B))
    assert bool(est.converged) and bool(est.identifiable)
