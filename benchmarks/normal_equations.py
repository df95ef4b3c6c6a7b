"""Benchmark: dynid's normal equations (``W^T W``, ``W^T tau`` chunk by chunk) on TX90 samples,
ours alone (no peer, so it runs where Pinocchio is not installed, e.g. a GPU machine).

``benchmarks.dynid_regressor`` compares the same builder with Pinocchio's pipeline; this one
reports the throughput on whatever device JAX runs on (``JAX_PLATFORMS``), compile time apart.

Run: ``.venv/bin/python -m benchmarks.normal_equations [--n 100000] [--chunk C]`` (default: the
builder's own chunk for the device, ``dynid.dynamics.batched.NE_CHUNK_CPU`` or ``NE_CHUNK_OTHER``)
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np


def main(argv=None) -> dict:
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="number of samples")
    ap.add_argument("--chunk", type=int, default=None, help="samples per chunk")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    import dynid
    from dynid.dynamics import batched as D

    if args.chunk is None:
        args.chunk = D.NE_CHUNK_CPU if jax.default_backend() == "cpu" else D.NE_CHUNK_OTHER
    robot = dynid.models.tx90()
    N, n = args.n, robot.n_joints
    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), size=(N, n))
    qd, qdd = rng.normal(size=(N, n)), rng.normal(size=(N, n))
    tau = rng.normal(size=(N, n))
    q, qd, qdd, tau = (jax.device_put(x) for x in (q, qd, qdd, tau))
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind}; robot {robot.name}, N = {N}, float64")

    def build():
        ne = dynid.batch.regressor_normal_equations(robot, q, qd, qdd, tau, chunk=args.chunk)
        return jax.block_until_ready(ne.WtW)

    t = time.perf_counter()
    build()
    first = time.perf_counter() - t
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        build()
        times.append(time.perf_counter() - t)
    best = min(times)
    rate = N / best
    print(
        f"normal equations (chunk {args.chunk}): {best:.3f} s for {N} samples, "
        f"{1e6 * best / N:.2f} us/sample, {rate:.3g} samples/s; first call {first:.1f} s "
        "(compile included)"
    )
    return {"ne_s": best, "samples_per_s": rate, "first_call_s": first, "n": N}


if __name__ == "__main__":
    main()
