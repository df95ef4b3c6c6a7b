"""Benchmark: closed-form hand-eye solvers, ours (JAX, batched) against ``cv2.calibrateHandEye``.

Like for like: both on the same poses and the same motion pairs, all ``N (N - 1) / 2`` of them
(OpenCV's only scheme). Ours is called as a user calls it, checks included:
``hecal.calibrate_hand_eye(T_base_gripper, T_cam_target, method=m, pairs="all")``, the same inputs
and output as OpenCV's call. Beside it, labelled, our linear-cost scheme (``pairs="consecutive"``,
N - 1 motions) with its accuracy: the median rotation / translation error of X against the truth
for both schemes, so the speed of the cheaper scheme is never read as free.

(a) 10,000 problems of N = 20 poses, per method; OpenCV in a Python loop over the same problems,
    timed on the first ``--cv-calls`` and scaled to 10,000.
(b) One problem of N = 1000 poses (499,500 pairs for both).

Compile time (first call minus a warm call) is printed separately and not included in the
ratios. Same process, same data, float64, CPU. The machine may be shared: the timings are the
best of ``--repeat`` runs.

    python -m benchmarks.hecal_closed_form [--problems 10000] [--cv-calls 500] [--large 1000]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import hecal
import robocal
from hecal.data import synthetic

CV_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


def _problems(n_problems: int, n_poses: int, seed: int = 0):
    """Eye-in-hand poses ``(T_base_gripper, T_cam_target)`` and the true ``T_gripper_cam``."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n_problems)
    draw = jax.jit(
        jax.vmap(
            lambda k: synthetic.sample_problem(
                k,
                n_poses,
                rot_range=jnp.deg2rad(60.0),
                rot_A=1e-4,
                trans_A=5e-5,
                rot_B=1e-3,
                trans_B=2.5e-4,
            )
        )
    )
    p = draw(keys)
    # eye-in-hand reading of A X = Z B: T_base_gripper = A, T_cam_target = B^-1
    return np.asarray(p.A), np.asarray(robocal.lie.inverse(p.B)), np.asarray(p.X)


def _errors(X, X_true) -> str:
    """Median rotation (deg) / translation (mm) error of X over the problems."""
    r = np.rad2deg(np.median(np.asarray(robocal.lie.rotation_error(X, X_true))))
    t = 1e3 * np.median(np.asarray(robocal.lie.translation_error(X, X_true)))
    return f"{r:.4f}/{t:.3f}"


def _best(f, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t)
    return min(times)


def _cv_call(cv2, Tbg, Tct, method):
    from experiments.opencv import calibrate_hand_eye

    return calibrate_hand_eye(
        Tbg[:, :3, :3], Tbg[:, :3, 3:], Tct[:, :3, :3], Tct[:, :3, 3:], method
    )


def _row(cv2, m, Tbg, Tct, X_true, cv_calls, repeat):
    def ours(pairs):
        return hecal.calibrate_hand_eye(Tbg, Tct, method=m, pairs=pairs)

    t0 = time.perf_counter()
    jax.block_until_ready(ours("all"))
    first = time.perf_counter() - t0
    t_all = _best(lambda: ours("all"), repeat)
    t_con = _best(lambda: ours("consecutive"), repeat)
    err_all, err_con = _errors(ours("all"), X_true), _errors(ours("consecutive"), X_true)
    cells = f"{m:<11} {max(first - t_all, 0.0):>9.2f} {t_all:>9.4f} {t_con:>9.4f}"
    if m in CV_METHODS and cv2 is not None:
        batch = Tbg.ndim == 4
        k = min(cv_calls, len(Tbg)) if batch else 1
        t = time.perf_counter()
        if batch:
            for i in range(k):
                _cv_call(cv2, Tbg[i], Tct[i], m)
            cv = (time.perf_counter() - t) * len(Tbg) / k
        else:
            _cv_call(cv2, Tbg, Tct, m)
            cv = time.perf_counter() - t
        cells += f" {cv:>9.2f} {cv / t_all:>8.0f}"
    else:
        cells += f" {'-':>9} {'-':>8}"
    print(f"{cells} {err_all:>16} {err_con:>16}", flush=True)


def _header():
    print(
        f"{'method':<11} {'compile s':>9} {'all s':>9} {'consec s':>9} {'OpenCV s':>9} "
        f"{'x (all)':>8} {'err all deg/mm':>16} {'err con deg/mm':>16}"
    )


def bench_many(cv2, n_problems: int, n_poses: int, cv_calls: int, repeat: int) -> None:
    Tbg, Tct, X_true = _problems(n_problems, n_poses)
    k = n_poses * (n_poses - 1) // 2
    print(
        f"(a) {n_problems} problems of N = {n_poses} poses: all {k} pairs for ours and OpenCV "
        f"(ratio on these); ours on {n_poses - 1} consecutive motions beside"
    )
    _header()
    for m in hecal.batch.AXXB_METHODS:
        _row(cv2, m, Tbg, Tct, X_true, cv_calls, repeat)
    print(
        f"OpenCV timed on the first {min(cv_calls, n_problems)} problems and scaled to "
        f"{n_problems}.\n"
    )


def bench_large(cv2, n_poses: int, repeat: int) -> None:
    Tbg, Tct, X_true = _problems(1, n_poses, seed=1)
    k = n_poses * (n_poses - 1) // 2
    print(f"(b) one problem of N = {n_poses} poses: all {k} pairs for both")
    _header()
    for m in hecal.batch.AXXB_METHODS:
        _row(cv2, m, Tbg[0], Tct[0], X_true[0], 1, repeat)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--problems", type=int, default=10_000)
    parser.add_argument("--poses", type=int, default=20)
    parser.add_argument("--cv-calls", type=int, default=500)
    parser.add_argument("--large", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    try:
        import cv2
    except ImportError:
        cv2 = None
        print("OpenCV is not installed: timing ours only")
    bench_many(cv2, args.problems, args.poses, args.cv_calls, args.repeat)
    bench_large(cv2, args.large, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
