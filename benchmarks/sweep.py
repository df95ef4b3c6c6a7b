"""Benchmark: 100,000 hand-eye trials at N = 20 through the sweep engine, against OpenCV.

Ours: the full engine path (draw, Park-Martin closed form, maximum-likelihood refinement of (X, Z)
by ``hecal.ml.refine.refine_fast``, errors, chunked jit + vmap, zarr writes with completion records)
on one cell of the default rig.
Peer: ``cv2.calibrateHandEye`` (Park, closed form only) looped over the measured poses of the same
trials, timed on a subset (``--subset``, default 2,000 trials) and scaled to the full count (printed
as such). Compile time of the chunk function is reported apart.

    python -m benchmarks.sweep [--trials 100000] [--subset 2000] [--chunk 2000]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=100_000)
    p.add_argument("--subset", type=int, default=2_000)
    # Large chunks amortise the per-chunk host work (zarr writes, completion records).
    p.add_argument("--chunk", type=int, default=2000)
    p.add_argument("--n-poses", type=int, default=20)
    p.add_argument("--no-peer", action="store_true", help="skip the OpenCV loop (ours alone)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from experiments.engine import make_plan, run
    from experiments.spec import spec_from_dict
    from experiments.tasks.handeye import HandEyeTask, draw, opencv_estimate

    spec = spec_from_dict(dict(
        name="bench_sweep", seed=1, trials=args.trials, chunk_size=args.chunk,
        methods=["park"], opencv=[], refine=[True], bound=False,
        baseline=dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4,
                      n_poses=args.n_poses, rot_range=0.35, trans_range=0.1),
    ))  # fmt: skip
    task = HandEyeTask(spec)
    plan = make_plan(spec)
    C = args.chunk
    first = (plan.slot_cell[:C], plan.slot_trial[:C], plan.table[plan.slot_cell[:C]], args.n_poses)
    dev = jax.devices()[0]  # the engine commits chunks to a device: compile that variant
    t0 = time.perf_counter()
    jax.block_until_ready(task.launch(*first, device=dev))  # compiles the engine's chunk function
    t1 = time.perf_counter()
    jax.block_until_ready(task.launch(*first, device=dev))
    t2 = time.perf_counter()
    compile_s = (t1 - t0) - (t2 - t1)
    print(
        f"compile of the chunk function ({C} trials, N = {args.n_poses}): {compile_s:.1f} s "
        "(first call minus second call; excluded from the timing below)"
    )

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ds = run(spec, f"{tmp}/bench", progress=False)
        ours_s = time.perf_counter() - t0
    conv = ds.converged.sel(stage="refined").values
    err_cf = np.rad2deg(np.median(ds.rot_err_X.sel(stage="closed_form").values))
    err_ml = np.rad2deg(np.median(ds.rot_err_X.sel(stage="refined").values))
    print(
        f"ours: {args.trials} trials (Park + ML refinement, errors, zarr) in {ours_s:.1f} s "
        f"({1e6 * ours_s / args.trials:.0f} us/trial); converged {conv.mean():.4f}; median "
        f"rotation error of X {err_cf:.4f} deg closed form, {err_ml:.4f} deg refined"
    )

    out = {"ours_s": ours_s, "compile_s": compile_s, "trials": args.trials}
    if args.no_peer:
        return out
    # OpenCV on the same draws (same keys, same cell values), a subset, scaled.
    m = min(args.subset, args.trials)
    cells = jnp.asarray(plan.slot_cell[:m], jnp.int32)
    trials = jnp.asarray(plan.slot_trial[:m], jnp.int32)
    vals = jnp.asarray(plan.table[plan.slot_cell[:m]])
    seed_key = jax.random.PRNGKey(spec.seed)

    @jax.jit
    def draws(cells, trials, vals):
        def one(c, t, v):
            k = jax.random.fold_in(jax.random.fold_in(seed_key, c), t)
            prob, _ = draw(k, v, args.n_poses)
            return prob.A, prob.B, prob.X

        return jax.vmap(one)(cells, trials, vals)

    A, B, X = (np.asarray(a) for a in draws(cells, trials, vals))
    t0 = time.perf_counter()
    err = []
    for i in range(m):
        Xc, _ = opencv_estimate(A[i], B[i], "park")
        err.append(np.linalg.norm(Xc[:3, 3] - X[i][:3, 3]))
    cv_subset = time.perf_counter() - t0
    cv_s = cv_subset * args.trials / m
    print(
        f"OpenCV calibrateHandEye (Park, closed form only): {m} trials timed in "
        f"{cv_subset:.2f} s ({1e3 * cv_subset / m:.2f} ms/call), scaled to {args.trials}: "
        f"{cv_s:.1f} s"
    )
    ratio = cv_s / ours_s
    print(f"ratio OpenCV loop / engine: {ratio:.1f}x (aim >= 20x)")
    return {**out, "opencv_s": cv_s, "ratio": ratio}


if __name__ == "__main__":
    main()
