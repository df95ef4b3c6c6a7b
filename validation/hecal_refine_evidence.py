"""Evidence for the refinement ( CRLB, Laplace coverage, robustness), printed as tables.

Run: ``.venv/bin/python -u -m validation.hecal_refine_evidence [--trials 500]``

1. OpenCV's own test protocol (opencv modules/calib3d/test/test_calibration_hand_eye.cpp,
   ``simulateData``): 10 poses; X = cam2gripper with angle 10-50 deg (times the norm of an
   un-normalised axis drawn in [-1, 1]^3, as OpenCV does), translations 0.05-0.5 m with random
   signs; target2base 5-85 deg, 0.5-3.5 m; gripper2base 5-45 deg, 0.5-1.5 m. Tracker noise: the
   Rodrigues vector of target2cam + N(0, 0.002 rad) per component, its translation + N(0, 5 mm).
   Robot noise N(0, 0.001 rad) / N(0, 1 mm): in OpenCV's code it is added to a local copy that is
   never stored, so the robot poses reach calibrateHandEye noise-free. We run both variants:
   ``as coded`` (tracker noise only) and ``as described`` (robot noise applied too). Every
   OpenCV method and our ML refinement see the same draws. Our noise model is the generating one:
   additive Rodrigues noise is a right perturbation with covariance ``s^2 J_r(r) J_r(r)^T``
   (``J_r`` the right Jacobian of SO(3)), the additive translation noise is ``s^2 I`` in the
   measured frame, and the eye-in-hand setup inverts the camera poses (``hecal.ml.noise.inverted``).
2. Efficiency: the seed's rig (``hecal.data.synthetic``), N = 15 poses, several noise levels, fixed
   true poses per level; MSE of the ML estimate vs the trace of the CRLB per block.
3. Coverage of the 95 % Laplace ellipsoid (X alone, 6 dof; and X with Z, 12 dof), same trials.
4. 20 % gross outliers on the tracker poses, N = 20: RANSAC (consensus + ML on the inliers) vs
   ML on the same data without outliers, vs the plain closed form and Cauchy from it.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import chi2

import hecal
from hecal.closed_form import axzb
from hecal.data import synthetic
from hecal.ml.noise import NoiseModel, inverted
from hecal.ml.refine import refine_arrays
from robocal import lie

# ------------------------------------------------------------------------------------------
# 1. OpenCV's protocol
# ------------------------------------------------------------------------------------------


def _rodrigues(r):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(r).as_matrix()


def _pose(rng, th_lo, th_hi, t_lo, t_hi):
    """OpenCV generatePose with random_sign=True (axis not normalised, as in OpenCV)."""
    axis = rng.uniform(-1.0, 1.0, 3)
    theta = rng.uniform(th_lo, th_hi) * np.sign(rng.uniform(-1.0, 1.0))
    t = rng.uniform(t_lo, t_hi, 3) * np.sign(rng.uniform(-1.0, 1.0, 3))
    T = np.eye(4)
    T[:3, :3] = _rodrigues(theta * axis)
    T[:3, 3] = t
    return T


def _so3_log_np(R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _right_jacobian(r):
    th = np.linalg.norm(r)
    W = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
    if th < 1e-8:
        return np.eye(3) - 0.5 * W
    return np.eye(3) - (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * W @ W


def opencv_trial(rng, robot_noise: bool, n=10):
    X = _pose(rng, np.deg2rad(10), np.deg2rad(50), 0.05, 0.5)  # cam2gripper = T_gripper_cam
    T_t2b = _pose(rng, np.deg2rad(5), np.deg2rad(85), 0.5, 3.5)  # target2base
    Ag, Bc, covA, covB = [], [], [], []
    for _ in range(n):
        G = _pose(rng, np.deg2rad(5), np.deg2rad(45), 0.5, 1.5)  # gripper2base
        C = np.linalg.inv(X) @ np.linalg.inv(G) @ T_t2b  # target2cam
        r = _so3_log_np(C[:3, :3]) + rng.normal(0, 0.002, 3)
        C = C.copy()
        C[:3, :3] = _rodrigues(r)
        C[:3, 3] += rng.normal(0, 0.005, 3)
        Jr = _right_jacobian(r)
        cB = np.zeros((6, 6))
        cB[:3, :3] = 0.005**2 * np.eye(3)
        cB[3:, 3:] = 0.002**2 * Jr @ Jr.T
        rg = _so3_log_np(G[:3, :3]) + rng.normal(0, 0.001, 3)  # drawn in both variants
        tg = rng.normal(0, 0.001, 3)
        cA = np.zeros((6, 6))
        if robot_noise:
            G = G.copy()
            G[:3, :3] = _rodrigues(rg)
            G[:3, 3] += tg
            Jg = _right_jacobian(rg)
            cA[:3, :3] = 0.001**2 * np.eye(3)
            cA[3:, 3:] = 0.001**2 * Jg @ Jg.T
        Ag.append(G)
        Bc.append(C)
        covA.append(cA)
        covB.append(cB)
    return X, np.stack(Ag), np.stack(Bc), np.stack(covA), np.stack(covB)


def opencv_section(trials: int, robot_noise: bool, seed: int = 0):
    from experiments.opencv import calibrate_hand_eye

    methods = {name: name.lower() for name in ("Tsai", "Park", "Horaud", "Andreff", "Daniilidis")}
    rng = np.random.default_rng(seed)
    data = [opencv_trial(rng, robot_noise) for _ in range(trials)]
    Xt = np.stack([d[0] for d in data])
    G = np.stack([d[1] for d in data])
    C = np.stack([d[2] for d in data])
    errs = {}
    for name, m in methods.items():
        e = []
        for i in range(trials):
            R, t = calibrate_hand_eye(
                G[i, :, :3, :3], G[i, :, :3, 3], C[i, :, :3, :3], C[i, :, :3, 3], m
            )
            Xe = np.eye(4)
            Xe[:3, :3], Xe[:3, 3] = R, t.ravel()
            e.append(Xe)
        errs["OpenCV " + name] = np.stack(e)
    # Ours: eye-in-hand as A X = Z B with B = target2cam^-1; ML with the generating noise.
    A, B = jnp.asarray(G), jnp.asarray(np.linalg.inv(C))  # eye in hand: B = T_cam_target^-1
    covB = inverted(
        jnp.asarray(np.stack([d[4] for d in data])).reshape(-1, 6, 6),
        jnp.asarray(C).reshape(-1, 4, 4),
    ).reshape(trials, -1, 6, 6)
    covA = jnp.asarray(np.stack([d[3] for d in data]))
    if not robot_noise:
        covA = jnp.zeros_like(covA)

    def ours(a, b, ca, cb):
        X0, Z0 = axzb.solve(a, b, "shah")
        est = refine_arrays(a, b, X0, Z0, NoiseModel(cov_A=ca, cov_B=cb))
        return X0, est.X, est.converged

    X0, Xr, ok = jax.jit(jax.vmap(ours))(A, B, covA, covB)
    errs["hecal Shah (closed form, init)"] = np.asarray(X0)
    errs["hecal ML, per-pose covariances"] = np.asarray(Xr)
    # As a user calls it: the noise stated on the poses as measured (2 mrad, 5 mm on
    # T_cam_target; 1 mrad, 1 mm on T_base_gripper when applied), the builder carries it
    # through the inversion eye-in-hand takes.
    stated = NoiseModel(
        rot_A=1e-3 if robot_noise else 0.0,
        trans_A=1e-3 if robot_noise else 0.0,
        rot_B=2e-3,
        trans_B=5e-3,
    )
    Xu = []
    for i in range(trials):
        Xu.append(np.asarray(hecal.calibrate(hecal.eye_in_hand(G[i], C[i], noise=stated)).X))
    errs["hecal.calibrate(eye_in_hand(G, C, noise))"] = np.stack(Xu)
    rows = []
    for name, Xe in errs.items():
        rot = np.rad2deg(np.asarray(lie.rotation_error(jnp.asarray(Xe), jnp.asarray(Xt))))
        tra = 1e3 * np.asarray(lie.translation_error(jnp.asarray(Xe), jnp.asarray(Xt)))
        rows.append((name, np.median(rot), np.median(tra), np.mean(rot), np.mean(tra)))
    title = "as described (robot noise applied)" if robot_noise else "as coded (tracker noise only)"
    print(f"\n[1] OpenCV protocol, {title}: {trials} trials x 10 poses, same draws")
    print(
        f"    {'method':34s} {'median deg':>10s} {'median mm':>10s} "
        f"{'mean deg':>9s} {'mean mm':>8s}"
    )
    for r in rows:
        print(f"    {r[0]:34s} {r[1]:10.4f} {r[2]:10.3f} {r[3]:9.4f} {r[4]:8.3f}")
    print(f"    refinement converged in {int(np.sum(ok))}/{trials} trials")
    best = min((r for r in rows if r[0].startswith("OpenCV")), key=lambda r: r[1])
    ours_r = rows[-1]
    print(
        f"    best OpenCV (rotation): {best[0]}; ours/best median rotation "
        f"{ours_r[1] / best[1]:.3f}, translation {ours_r[2] / best[2]:.3f}"
    )
    return rows


# ------------------------------------------------------------------------------------------
# 2-3. Efficiency and coverage
# ------------------------------------------------------------------------------------------

BASE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=5e-3)


def efficiency_section(trials: int, levels=(0.5, 1.0, 2.0, 4.0), n=15, seed=1):
    print(
        f"\n[2-3] Efficiency and Laplace coverage: seed's rig, N = {n}, {trials} trials per level"
    )
    print("    level  block  MSE/trace(CRLB)      coverage 95% (X: 6 dof, X+Z: 12 dof)")
    q6, q12 = chi2.ppf(0.95, 6), chi2.ppf(0.95, 12)
    out = []
    for li, lev in enumerate(levels):
        nz = {k: v * lev for k, v in BASE.items()}
        noise = NoiseModel(**nz)
        p = synthetic.sample_problem(jax.random.PRNGKey(seed + li), n)
        keys = jax.random.split(jax.random.PRNGKey(100 + li), trials)

        def one(key, p=p, nz=nz, noise=noise):
            kA, kB = jax.random.split(key)
            A = synthetic.perturb(kA, p.A_true, nz["rot_A"], nz["trans_A"])
            B = synthetic.perturb(kB, p.B_true, nz["rot_B"], nz["trans_B"])
            X0, Z0 = axzb.solve(A, B, "shah")
            est = refine_arrays(A, B, X0, Z0, noise)
            d = jnp.concatenate(
                [lie.log(lie.inverse(est.X) @ p.X), lie.log(lie.inverse(est.Z) @ p.Z)]
            )
            m6 = d[:6] @ jnp.linalg.solve(est.covariance[:6, :6], d[:6])
            m12 = d @ jnp.linalg.solve(est.covariance, d)
            return d, m6, m12, est.converged

        d, m6, m12, ok = jax.jit(jax.vmap(one))(keys)
        bound = np.asarray(hecal.crlb(p.A_true, p.B_true, p.X, p.Z, noise=noise))
        d = np.asarray(d)
        blocks = {"X.t": slice(0, 3), "X.r": slice(3, 6), "Z.t": slice(6, 9), "Z.r": slice(9, 12)}
        cov6 = float(np.mean(np.asarray(m6) <= q6))
        cov12 = float(np.mean(np.asarray(m12) <= q12))
        for bi, (bn, sl) in enumerate(blocks.items()):
            ratio = np.mean(np.sum(d[:, sl] ** 2, 1)) / np.trace(bound[sl, sl])
            tail = f"X {cov6:.3f}  X+Z {cov12:.3f}  converged {int(np.sum(ok))}" if bi == 0 else ""
            print(f"    x{lev:<5g} {bn:5s}  {ratio:8.3f}             {tail}")
            out.append((lev, bn, ratio))
        out.append((lev, "coverage", cov6, cov12))
    return out


# ------------------------------------------------------------------------------------------
# 4. Outliers
# ------------------------------------------------------------------------------------------


def outlier_section(trials: int, n=20, seed=2):
    noise = NoiseModel(**BASE)
    res = {
        "ML, outlier-free data": [],
        "RANSAC + ML, 20 % outliers": [],
        "Cauchy from closed form, 20 % outliers": [],
        "closed form (Shah), 20 % outliers": [],
        "ML (no robust loss), 20 % outliers": [],
    }
    found = 0
    rng = np.random.default_rng(seed)
    for t in range(trials):
        p = synthetic.sample_problem(
            jax.random.PRNGKey(1000 + t), n, rot_range=np.deg2rad(40), **BASE
        )
        bad = rng.choice(n, n // 5, replace=False)
        gross = np.concatenate(
            [
                rng.uniform(0.05, 0.3, (len(bad), 3)) * rng.choice([-1, 1], (len(bad), 3)),
                rng.uniform(0.2, 0.6, (len(bad), 3)) * rng.choice([-1, 1], (len(bad), 3)),
            ],
            1,
        )
        B = np.asarray(p.B).copy()
        B[bad] = B[bad] @ np.asarray(lie.exp(jnp.asarray(gross)))
        clean = hecal.calibrate(hecal.eye_to_hand(p.A, p.B, noise=noise))
        rob = hecal.calibrate(
            hecal.eye_to_hand(p.A, B, noise=noise), robust="ransac", key=jax.random.PRNGKey(t)
        )
        found += set(np.flatnonzero(~np.asarray(rob.inliers))) == set(bad.tolist())
        Xc, Zc = axzb.solve(jnp.asarray(p.A), jnp.asarray(B), "shah")  # solve_axzb refuses
        cau = refine_arrays(jnp.asarray(p.A), jnp.asarray(B), Xc, Zc, noise, robust="cauchy")
        plain = refine_arrays(jnp.asarray(p.A), jnp.asarray(B), Xc, Zc, noise)
        for k, X in zip(res, (clean.X, rob.X, cau.X, Xc, plain.X), strict=True):
            res[k].append((float(lie.rotation_error(X, p.X)), float(lie.translation_error(X, p.X))))
    print(f"\n[4] 20 % gross outliers on B, N = {n}, {trials} trials (RMS and median of X error)")
    base = np.sqrt(np.mean(np.square(res["ML, outlier-free data"]), 0))
    for k, v in res.items():
        v = np.asarray(v)
        rms = np.sqrt(np.mean(v**2, 0))
        med = np.median(v, 0)
        print(
            f"    {k:42s} RMS {np.rad2deg(rms[0]):8.4f} deg {1e3 * rms[1]:8.3f} mm  "
            f"median {np.rad2deg(med[0]):7.4f} deg {1e3 * med[1]:7.3f} mm  "
            f"ratio to outlier-free {rms[0] / base[0]:6.2f} / {rms[1] / base[1]:6.2f}"
        )
    print(f"    RANSAC found exactly the outliers in {found}/{trials} trials")
    return res


def main(argv=None):
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--outlier-trials", type=int, default=40)
    ap.add_argument("--skip", default="", help="comma list of sections to skip: 1,2,4")
    a = ap.parse_args(argv)
    skip = set(a.skip.split(","))
    t0 = time.time()
    if "2" not in skip:
        efficiency_section(a.trials)
        print(f"    ({time.time() - t0:.0f} s so far)")
    if "1" not in skip:
        opencv_section(a.trials, robot_noise=False)
        opencv_section(a.trials, robot_noise=True)
        print(f"    ({time.time() - t0:.0f} s so far)")
    if "4" not in skip:
        outlier_section(a.outlier_trials)
    print(f"\ntotal {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
