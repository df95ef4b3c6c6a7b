"""Evidence for pose planning (``hecal.plan_poses``) and online calibration on the seed's rig.

Run: ``.venv/bin/python -u -m validation.hecal_planning_evidence [--trials 200] [--n 12]
[--draws 20000] [--restarts 20]``

The rig (``experiments.tasks.planning.seed_rig``): the TX90 at a nominal posture, rotations
within 10 deg of it, translations within +-5 cm, a Polaris-like tracker 1.6 m from the marker,
the default study's noise (rot_A = 1e-4 rad, trans_A = 0.1 mm, rot_B = 2e-3 rad, trans_B =
0.25 mm); candidates seen by the tracker and reached by the TX90 within its joint limits.

1. Predicted trace of X's rotation (deg^2) and translation (mm^2) covariance with ``n`` planned
   poses (D-optimal greedy + exchange, and each other criterion; ``"balanced"`` also with
   ``balance=(1.1, 1)``, translation first), against the median of ``--draws`` random draws of
   ``n`` candidates (the median of 20, the default study's, varies by about 5 % from seed to
   seed; of 20000, by 0.2 %) and the 17-pose star; and the best translation trace that
   ``"translation"`` + exchange finds from ``--restarts`` random starts, what the candidates
   allow at all (X's translation is determined through the spread of the rotations, so the 10
   deg cone bounds it: ``hecal.planning.design``'s docstring).
2. Realised MSE / predicted over ``--trials`` Monte Carlo draws of the planned poses (Shah's
   closed form, then ML by ``hecal.ml.refine.refine_batch``), with the whitened statistic's
   chi-square interval (99 %).
3. Online against batch: ``hecal.OnlineCalibration`` on the planned sequence, measured with
   noise; after each pose the largest ``|delta| / std`` between it and ``hecal.calibrate`` on
   the same poses.
4. Poses needed to reach 0.1 deg / 0.5 mm (X's worst direction): planned (``target_std``),
   random (median of 20 random orders), the star repeated; and the realised error at the planned
   count.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import hecal
from experiments.tasks import planning as pp
from robocal.se3 import numpy_exp, numpy_log


def _traces(F):
    C = np.linalg.inv(F)
    return np.trace(C[3:6, 3:6]) * np.rad2deg(1) ** 2, np.trace(C[:3, :3]) * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--draws", type=int, default=20000, help="random subsets for the median")
    ap.add_argument("--restarts", type=int, default=20, help="random starts of the exchange")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # here, not at import (tests import the scripts)
    t0 = time.perf_counter()
    rig = pp.seed_rig()
    cand = pp.seed_candidates(rig, n_random=400)
    T = cand.T_base_gripper
    X, Z, nz = rig["X"], rig["Z"], rig["noise"]
    print(f"candidates: {cand.summary()}  ({time.perf_counter() - t0:.0f} s)")
    W = np.asarray(hecal.planning.design.candidate_information(T, X, Z, nz))
    G = np.einsum("mki,mkj->mij", W, W)

    print(
        f"\n1. predicted trace of X's covariance with {args.n} poses "
        "(rotation deg^2, translation mm^2)"
    )
    rng = np.random.default_rng(0)
    rand = np.array(
        [_traces(G[rng.choice(len(T), args.n, replace=False)].sum(0)) for _ in range(args.draws)]
    )
    med = np.median(rand, axis=0)
    med20 = np.median(rand[:20], axis=0)
    star = pp.star_poses(rig["workspace"])
    star_why = [r for r in rig["view"].reasons(star) if r] + [
        r for r in rig["reachable"](star) if r
    ]
    Ws = np.asarray(hecal.planning.design.candidate_information(star, X, Z, nz))
    F_star = np.einsum("mki,mkj->ij", Ws, Ws)
    st = _traces(F_star)
    print(
        f"   random median of {args.draws} draws: {med[0]:.4g} deg^2, {med[1]:.4g} mm^2 "
        f"(of its first 20: {med20[0]:.4g} deg^2, {med20[1]:.4g} mm^2)"
    )
    print(
        f"   17-pose star: {st[0]:.4g} deg^2, {st[1]:.4g} mm^2 "
        f"(refused by the rig: {star_why or 'none'})"
    )
    runs = [(crit, crit, {}) for crit in hecal.planning.design.CRITERIA]
    runs.append(("balanced (1.1, 1)", "balanced", dict(balance=(1.1, 1.0))))
    runs.append(
        (f"translation, {args.restarts} restarts", "translation", dict(restarts=args.restarts))
    )
    plans = {}
    for name, crit, kw in runs:
        t1 = time.perf_counter()
        plan = hecal.plan_poses(T, X, Z, nz, args.n, criterion=crit, exchange=True, **kw)
        plans[name] = plan
        tr = _traces(plan.information)
        print(
            f"   planned '{name}' + exchange: {tr[0]:.4g} deg^2 ({tr[0] / med[0]:.3f} of random), "
            f"{tr[1]:.4g} mm^2 ({tr[1] / med[1]:.3f} of random)  [{time.perf_counter() - t1:.1f} s]"
        )
    plan = plans["d"]
    print(f"   D plan: {plan.message}")

    print(f"\n2. realised MSE / predicted over {args.trials} trials of the D plan's {args.n} poses")
    mc = pp.monte_carlo_ratio(T[plan.indices], rig, trials=args.trials)
    from scipy.stats import chi2

    lo, hi = chi2.ppf([0.005, 0.995], mc["dof"]) / mc["dof"]
    print(
        f"   rotation {mc['rotation_ratio']:.3f}, translation {mc['translation_ratio']:.3f}; "
        f"whitened chi2 / dof {mc['whitened'] / mc['dof']:.3f} (99 % interval if efficient: "
        f"[{lo:.3f}, {hi:.3f}])"
    )

    print("\n3. online against batch after each pose (max |delta| / batch std over X and Z)")
    rng = np.random.default_rng(1)
    A_true = T[plan.indices]
    B_true = np.asarray(hecal.planning.design.expected_sensor_poses("eye_to_hand", A_true, X, Z))

    def noisy(P, s_t, s_r):
        return P @ numpy_exp(rng.normal(size=(len(P), 6)) * np.r_[[s_t] * 3, [s_r] * 3])

    A = noisy(A_true, 1e-4, 1e-4)
    B = noisy(B_true, 2.5e-4, 2e-3)
    online = hecal.OnlineCalibration("eye_to_hand", nz)
    rows = []
    for k in range(len(A)):
        t1 = time.perf_counter()
        est = online.add(A[k], B[k])
        dt = time.perf_counter() - t1
        if est is None:
            rows.append(f"{k + 1}: not yet determined")
            continue
        batch = hecal.calibrate(hecal.eye_to_hand(A[: k + 1], B[: k + 1], noise=nz))
        d = np.concatenate(
            [numpy_log(np.linalg.inv(batch.X) @ est.X), numpy_log(np.linalg.inv(batch.Z) @ est.Z)]
        )
        rows.append(f"{k + 1}: {np.max(np.abs(d) / batch.std):.2e} ({dt:.2f} s)")
    print("   " + "; ".join(rows))

    print("\n4. poses needed to reach 0.1 deg / 0.5 mm (X's worst direction)")
    tp = hecal.plan_poses(T, X, Z, nz, min(len(T), 200), target_std=pp.TARGET_STD)
    need_r = [pp.random_poses_needed(G, np.random.default_rng(100 + k)) for k in range(20)]
    need_r = [np.inf if k is None else k for k in need_r]
    print(f"   planned: {tp.n if tp.reached else 'not reached'} ({tp.message})")
    print(
        f"   random: median {np.median(need_r):.0f} "
        f"(range {min(need_r):.0f}-{max(need_r):.0f}, 20 orders)"
    )
    print(f"   star repeated: {pp.star_poses_needed(F_star, len(star))}")
    if tp.reached:
        mc2 = pp.monte_carlo_ratio(T[tp.indices], rig, trials=args.trials, seed=1)
        C = tp.covariance
        rms_rot = np.rad2deg(np.sqrt(mc2["rotation_ratio"] * np.trace(C[3:6, 3:6]) / 3))
        rms_tr = 1e3 * np.sqrt(mc2["translation_ratio"] * np.trace(C[:3, :3]) / 3)
        print(
            f"   realised at the planned count: RMS per axis {rms_rot:.3g} deg, {rms_tr:.3g} mm; "
            f"MSE / predicted {mc2['rotation_ratio']:.3f} (rotation), "
            f"{mc2['translation_ratio']:.3f} (translation)"
        )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
