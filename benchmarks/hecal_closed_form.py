"""Benchmark: closed-form hand-eye solvers, ours (JAX, batched) against ``cv2.calibrateHandEye``.

(a) 10,000 problems of N = 20 poses, per method. Ours: one batched call of the jitted, vmapped
    kernel on the consecutive motions ("kernel"), and end to end from absolute poses
    (``relative_motions`` + ``solve_axxb`` with its input and observability checks, "API").
    OpenCV: a Python loop of ``cv2.calibrateHandEye`` over the same problems (all N(N-1)/2 pairs,
    its only scheme), timed on the first ``--cv-calls`` problems and scaled to 10,000.
(b) One problem of N = 1000 poses: ours end to end (consecutive motions, cost linear in N)
    against one OpenCV call (499,500 pairs).

Compile time (first call minus a warm call) is printed separately and not included in the
ratios. Same process, same data, float64, CPU. The machine may be shared: the timings are the
best of ``--repeat`` runs.

    python -m benchmarks.hecal_closed_form [--problems 10000] [--cv-calls 500]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import hecal
from hecal import closed_form as _solve
from hecal import synthetic

CV_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


def _problems(n_problems: int, n_poses: int, seed: int = 0):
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
    return np.asarray(p.A), np.asarray(hecal.lie.inverse(p.B))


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


def bench_many(cv2, n_problems: int, n_poses: int, cv_calls: int, repeat: int) -> None:
    Tbg, Tct = _problems(n_problems, n_poses)
    A, B = Tbg, np.linalg.inv(Tct)  # eye in hand (hecal.eye_in_hand), batched
    Am, Bm = hecal.relative_motions(A, B)  # consecutive, numpy
    Aj, Bj, _ = _solve._as_jax(Am, Bm)
    print(f"(a) {n_problems} problems of N = {n_poses} poses ({n_poses - 1} consecutive motions)")
    print(
        f"{'method':<11} {'compile s':>9} {'kernel s':>9} {'API s':>8} {'OpenCV s':>9} "
        f"{'(scaled)':>9} {'x kernel':>9} {'x API':>7}"
    )
    for m in hecal.AXXB_METHODS:
        idx = jnp.int32(hecal.AXXB_METHODS.index(m))
        t0 = time.perf_counter()
        jax.block_until_ready(_solve._axxb_batched(Aj, Bj, idx))
        first = time.perf_counter() - t0
        kernel = _best(lambda idx=idx: _solve._axxb_batched(Aj, Bj, idx), repeat)
        api = _best(
            lambda m=m: hecal.solve_axxb(*hecal.relative_motions(Tbg, np.linalg.inv(Tct)), m),
            repeat,
        )
        compile_s = max(first - kernel, 0.0)
        if m in CV_METHODS and cv2 is not None:
            k = min(cv_calls, n_problems)
            t = time.perf_counter()
            for i in range(k):
                _cv_call(cv2, Tbg[i], Tct[i], m)
            cv = (time.perf_counter() - t) * n_problems / k
            print(
                f"{m:<11} {compile_s:>9.2f} {kernel:>9.3f} {api:>8.3f} {cv:>9.2f} "
                f"{'(' + str(k) + ')':>9} {cv / kernel:>9.0f} {cv / api:>7.0f}"
            )
        else:
            print(f"{m:<11} {compile_s:>9.2f} {kernel:>9.3f} {api:>8.3f} {'-':>9} {'':>9}")
    print(
        f"OpenCV timed on the first {min(cv_calls, n_problems)} problems and scaled to "
        f"{n_problems}.\n"
    )


def bench_large(cv2, n_poses: int, repeat: int) -> None:
    Tbg, Tct = _problems(1, n_poses, seed=1)
    Tbg, Tct = Tbg[0], Tct[0]
    print(
        f"(b) one problem of N = {n_poses} poses (ours: {n_poses - 1} consecutive motions; "
        f"OpenCV: {n_poses * (n_poses - 1) // 2} pairs)"
    )
    print(f"{'method':<11} {'compile s':>9} {'ours s':>9} {'OpenCV s':>9} {'ratio':>8}")
    for m in hecal.AXXB_METHODS:

        def ours(m=m):
            return hecal.solve_axxb(*hecal.relative_motions(Tbg, np.linalg.inv(Tct)), m)

        t0 = time.perf_counter()
        jax.block_until_ready(ours())
        first = time.perf_counter() - t0
        t_ours = _best(ours, repeat)
        if m in CV_METHODS and cv2 is not None:
            t = time.perf_counter()
            _cv_call(cv2, Tbg, Tct, m)
            t_cv = time.perf_counter() - t
            print(
                f"{m:<11} {max(first - t_ours, 0):>9.2f} {t_ours:>9.4f} {t_cv:>9.2f} "
                f"{t_cv / t_ours:>8.0f}"
            )
        else:
            print(f"{m:<11} {max(first - t_ours, 0):>9.2f} {t_ours:>9.4f} {'-':>9}")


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
