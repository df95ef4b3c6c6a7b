"""Hand-eye calibration of the ethz robot-arm data (real and simulated), every AX=XB method.

Data: ``../shared/data/handeye/ethz_robot_arm_{real,sim}`` (ethz-asl/hand_eye_calibration,
BSD-3-Clause). Their README names the two files ``poses_B_H`` (hand ``H`` in the robot base ``B``)
and ``poses_W_E`` (eye / camera ``E`` in the world / target frame ``W``), ``t, x, y, z, qx, qy, qz,
qw``. So ``A_i = T_B_H``, ``B_i = T_W_E``, ``A_i X = Z B_i`` with ``X = T_H_E`` (camera in the
hand) and ``Z = T_B_W``; in OpenCV's eye-in-hand terms ``T_cam_target = T_W_E^-1``. This script
checks that empirically (only this combination of inversions gives small residuals), estimates the
clock offset two ways, then calibrates with every method and reports:

* per method: ``X`` (translation mm, rotation vector deg), residuals of ``A_ij X = X B_ij`` over
  all pose pairs (rotation deg, translation mm: median and 95th percentile), the difference to
  OpenCV's ``calibrateHandEye`` for the same method on the same poses;
* the spread between methods (largest pairwise difference);
* consistency across poses: ``X`` from disjoint time blocks, and the scatter of the per-pose
  ``Z_i = A_i X B_i^-1`` (constant if the data and ``X`` were perfect).

Run: ``.venv/bin/python -m validation.hecal_ethz [--poses 60]``
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import hecal
from experiments.data import SHARED
from experiments.data import root as data_root
from robocal.se3 import rotation_vectors

# ../shared/data, else the cache of `python -m experiments.data fetch`
DATA = (data_root() or SHARED) / "handeye"
SETS = {
    "real": ("ethz_robot_arm_real", "hand_base_link_sr300_hinge.csv", "eye_target_ir.csv"),
    "sim": ("ethz_robot_arm_sim", "hand.csv", "eye.csv"),
}
CV_FLAGS = ("tsai", "park", "horaud", "andreff", "daniilidis")


def rot_deg(R1, R2):
    R = np.swapaxes(R1, -1, -2) @ R2
    return np.degrees(np.linalg.norm(rotation_vectors(R), axis=-1))


def residuals(Am, Bm, X):
    """Rotation (deg) and translation (mm) of ``A_ij X`` vs ``X B_ij``."""
    L, R = Am @ X, X @ Bm
    return rot_deg(L[..., :3, :3], R[..., :3, :3]), 1e3 * np.linalg.norm(
        L[..., :3, 3] - R[..., :3, 3], axis=-1
    )


def all_pairs(A, B):
    i, j = np.triu_indices(A.shape[0], 1)
    return np.linalg.inv(A[i]) @ A[j], np.linalg.inv(B[i]) @ B[j]


def load(name):
    folder, hand, eye = SETS[name]
    n_hand = sum(1 for _ in open(DATA / folder / hand))
    th, H = hecal.read_pose_csv(DATA / folder / hand, sort=True)
    te, E = hecal.read_pose_csv(DATA / folder / eye, sort=True)
    print(
        f"\n=== {name}: hand {len(th)} poses ({n_hand - len(th)} exact repeats dropped), "
        f"eye {len(te)} poses, overlap [{max(th[0], te[0]):.2f}, {min(th[-1], te[-1]):.2f}] s"
    )
    return th, H, te, E


def subsample(p, n):
    idx = np.linspace(0, len(p.t) - 1, n).round().astype(int)
    return p.A[idx], p.B[idx]


def direction_check(p, n):
    A, B = subsample(p, n)
    print("direction check (Park, all pairs): residual of A_ij X = X B_ij, median")
    inv = np.linalg.inv
    for la, lb, AA, BB in (
        ("T_B_H", "T_W_E", A, B),
        ("T_B_H", "T_W_E^-1", A, inv(B)),
        ("T_B_H^-1", "T_W_E", inv(A), B),
        ("T_B_H^-1", "T_W_E^-1", inv(A), inv(B)),
    ):
        Am, Bm = all_pairs(AA, BB)
        X = np.asarray(hecal.batch.solve_axxb(Am, Bm, method="park"))
        r, t = residuals(Am, Bm, X)
        print(
            f"  A = {la:9s} B = {lb:9s}: {np.median(r):7.3f} deg {np.median(t):8.2f} mm   "
            f"|t_X| = {1e3 * np.linalg.norm(X[:3, 3]):7.1f} mm"
        )
    print(
        "  (both-inverted is the same equation for Z = T_B_W instead of X; the mixed ones are"
        " inconsistent)"
    )


def offset_check(th, H, te, E, n):
    t0 = time.perf_counter()
    est = hecal.data.pairing.estimate_time_offset(th, H, te, E, search=0.5)
    print(
        f"time offset (angular-speed correlation): {1e3 * est.offset:+.1f} ms, correlation "
        f"{est.correlation:.3f} ({time.perf_counter() - t0:.2f} s)"
    )
    grid = np.arange(-0.08, 0.0801, 0.01)
    rms = []
    for off in grid:
        Am, Bm = all_pairs(*subsample(hecal.pair_streams(th, H, te, E, time_offset=off), n))
        try:
            X = np.asarray(hecal.batch.solve_axxb(Am, Bm, method="park"))
        except ValueError as e:  # far from the right offset the pairs become inconsistent
            rms.append(np.inf)
            print(f"  offset {1e3 * off:+.0f} ms refused: {str(e)[:90]}...")
            continue
        rms.append(np.sqrt(np.mean(residuals(Am, Bm, X)[0] ** 2)))
    k = int(np.argmin(rms))
    print(
        "  independent check, Park residual RMS (deg) over offsets (ms): "
        + ", ".join(f"{1e3 * g:+.0f}: {r:.3f}" for g, r in zip(grid, rms, strict=True))
    )
    print(f"  residual minimum at {1e3 * grid[k]:+.0f} ms")
    return est.offset


def calibrate_all(A, B):
    import cv2

    from experiments.opencv import calibrate_hand_eye

    Tct = np.linalg.inv(B)  # OpenCV's target2cam
    Xs = {}
    for m in hecal.batch.AXXB_METHODS:
        Xs[m] = np.asarray(hecal.calibrate_hand_eye(A, Tct, setup="eye_in_hand", method=m))
    cv = {}
    for m in CV_FLAGS:
        try:
            R, t = calibrate_hand_eye(*hecal.to_opencv(A), *hecal.to_opencv(Tct), method=m)
            cv[m] = hecal.from_opencv([R], [t])[0]
        except cv2.error as e:
            cv[m] = str(e).split("error: ")[-1][:50]
    return Xs, cv


def report(name, A, B, Xs, cv):
    Am, Bm = all_pairs(A, B)
    print(f"calibration on {len(A)} poses ({len(Am)} pairs), X = T_H_E (camera in hand):")
    print(
        f"  {'method':11s} {'t_X (mm)':>26s} {'rotvec (deg)':>26s} {'rot med/95%':>13s}"
        f" {'trans med/95% (mm)':>19s}   vs OpenCV (deg, mm)"
    )
    for m, X in Xs.items():
        r, t = residuals(Am, Bm, X)
        rv = np.degrees(rotation_vectors(X[:3, :3]))
        if m in cv and not isinstance(cv[m], str):
            dr = rot_deg(X[:3, :3], cv[m][:3, :3])
            rc, tc = residuals(Am, Bm, cv[m])
            d = (
                f"{dr:.1e}, {1e3 * np.linalg.norm(X[:3, 3] - cv[m][:3, 3]):.1e}"
                f" (OpenCV residual {np.median(rc):.3f}/{np.median(tc):.2f})"
            )
        else:
            d = cv.get(m, "(not in OpenCV)")
        print(
            f"  {m:11s} {np.array2string(1e3 * X[:3, 3], precision=2, suppress_small=True):>26s}"
            f" {np.array2string(rv, precision=2, suppress_small=True):>26s}"
            f" {np.median(r):5.3f}/{np.percentile(r, 95):5.3f}"
            f" {np.median(t):8.2f}/{np.percentile(t, 95):7.2f}   {d}"
        )
    names = list(Xs)
    dr = max(rot_deg(Xs[a][:3, :3], Xs[b][:3, :3]) for a in names for b in names)
    dt = max(1e3 * np.linalg.norm(Xs[a][:3, 3] - Xs[b][:3, 3]) for a in names for b in names)
    print(f"  spread between methods: {dr:.3f} deg, {dt:.2f} mm (largest pairwise difference)")


def consistency(A, B, X, blocks=4):
    n = len(A) // blocks
    out = []
    for k in range(blocks):
        a, b = A[k * n : (k + 1) * n], B[k * n : (k + 1) * n]
        try:
            x = np.asarray(hecal.calibrate_hand_eye(a, np.linalg.inv(b), method="park"))
        except ValueError as e:
            out.append("refused (" + str(e).split(":")[0] + ")")
            continue
        dr = rot_deg(x[:3, :3], X[:3, :3])
        out.append(f"{dr:.2f} deg/{1e3 * np.linalg.norm(x[:3, 3] - X[:3, 3]):.1f} mm")
    diffs = ", ".join(out)
    print(
        f"consistency across poses: Park on {blocks} disjoint time blocks of {n} poses differs "
        f"from the all-pose X by {diffs}"
    )
    Zi = A @ X @ np.linalg.inv(B)  # T_B_W from each pose
    ref = Zi[0]
    # scatter about the pose-0 value, then about the median translation
    zr = rot_deg(Zi[:, :3, :3], np.broadcast_to(ref[:3, :3], Zi[:, :3, :3].shape))
    zt = Zi[:, :3, 3] - np.median(Zi[:, :3, 3], axis=0)
    zt_rms = 1e3 * np.sqrt(np.mean(np.sum(zt**2, 1)))
    print(
        f"  per-pose Z_i = A_i X B_i^-1 (target in base): rotation scatter (vs pose 0) median "
        f"{np.median(zr):.2f} deg, translation RMS about the median {zt_rms:.1f} mm"
    )


def main(argv=None):
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=60, help="poses subsampled for calibration")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"{DATA} is absent: nothing to validate.")
        return
    for name in SETS:
        th, H, te, E = load(name)
        p0 = hecal.pair_streams(th, H, te, E)
        direction_check(p0, args.poses)
        off = offset_check(th, H, te, E, args.poses)
        p = hecal.pair_streams(th, H, te, E, time_offset=off)
        print(f"paired {len(p.t)} camera instants (hand interpolated on SE(3))")
        A, B = subsample(p, args.poses)
        d = hecal.motion_diagnostics(*all_pairs(A, B))
        print("diagnostics of the calibration motions:\n  " + d.summary().replace("\n", "\n  "))
        Xs, cv = calibrate_all(A, B)
        report(name, A, B, Xs, cv)
        for blocks in (2, 4):
            consistency(A, B, Xs["park"], blocks)


if __name__ == "__main__":
    main()
