"""Benchmark: dynid's batched, jitted regressor and inverse dynamics against Pinocchio.

Same process, same robot (the shipped Staubli TX90; Pinocchio reads the URDF that
``dynid.model.urdf.robot_to_urdf`` writes for it, and the script first checks that both give the
same torques), same 100,000 random states, float64:

* ``robot.regressor`` (N x 6 x 84) vs a Python loop over ``pin.computeJointTorqueRegressor``
  (inertial columns only: Pinocchio's regressor has no armature or friction columns). Writing
  the 0.4 GB of 100,000 stacked regressors is itself a large part of the time, so a plain fill
  of an array of the same shape is timed too (the memory-bandwidth floor of this machine);
* ``robot.inverse_dynamics`` vs a Python loop over ``pin.rnea`` and vs ``pin.rneaInParallel``
  (Pinocchio's own batched call, ``ModelPool``, 2 threads);
* what identification needs: the normal equations ``W^T W``, ``W^T tau`` accumulated chunk by
  chunk (``dynid.batch.regressor_normal_equations``, all ``14 n`` columns), vs the Pinocchio
  pipeline a user would write for the same ``14 n`` columns: ``pin.computeJointTorqueRegressor``
  into a preallocated chunk ``[W | tau]`` of ``--pin-chunk`` samples, the armature and friction
  columns ``[qdd, qd, sgn qd, 1]`` and the torques filled for the whole chunk at once, one BLAS
  ``W^T W`` per chunk (its BLAS on as many threads as OpenBLAS is given). Ours runs a long log
  as ``dynid.dynamics.batched.NE_PARTS_CPU`` (2) concurrent parts, one core each; its time on one
  core (one part) is shown beside. The per-sample loop ``A += W_i^T W_i`` (inertial columns only) is
  shown too.

The Python loops are timed on a subset (``--loop-samples``) and scaled to N (said in the output).
Compile time is reported apart from run time (best of ``--repeat`` runs after compiling).

Run: ``.venv/bin/python -m benchmarks.dynid_regressor [--n 100000]``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import dynid
from dynid.dynamics import batched as R
from dynid.model.urdf import robot_to_urdf


def _best(f, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = jax.block_until_ready(f())
        times.append(time.perf_counter() - t)
    return min(times), out


def _compile_time(jitted, *args, **kw):
    t = time.perf_counter()
    jitted.lower(*args, **kw).compile()
    return time.perf_counter() - t


def _pin_chunked_normal_equations(pin, model, data, q, qd, qdd, tau, n_samples, chunk):
    """``[W | tau]^T [W | tau]`` over the first ``n_samples`` states with Pinocchio: each chunk's
    regressors written into one preallocated ``(chunk, n, 14 n + 1)`` buffer (inertial columns
    from ``computeJointTorqueRegressor``, the joint's ``[qdd, qd, sgn qd, 1]`` and ``tau`` filled
    for the chunk at once), then one BLAS product of the ``(chunk n, 14 n + 1)`` matrix."""
    n = q.shape[1]
    P = 14 * n
    buf = np.zeros((chunk, n, P + 1))
    G = np.zeros((P + 1, P + 1))
    rows = np.arange(n)
    for start in range(0, n_samples, chunk):
        m = min(chunk, n_samples - start)
        sl = slice(start, start + m)
        for k in range(m):
            i = start + k
            buf[k, :, : 10 * n] = pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i])
        for c, x in enumerate((qdd[sl], qd[sl], np.sign(qd[sl]), np.ones((m, n)))):
            buf[:m, rows, 10 * n + 4 * rows + c] = x
        buf[:m, :, P] = tau[sl]
        Wf = buf[:m].reshape(m * n, P + 1)
        G += Wf.T @ Wf
    return G


def main(argv=None) -> dict:
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="number of samples")
    ap.add_argument("--loop-samples", type=int, default=5_000, help="subset for Python loops")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--chunk", type=int, default=None, help="dynid's normal-equation chunk (default: its own)"
    )
    ap.add_argument("--pin-chunk", type=int, default=4096, help="Pinocchio pipeline's chunk")
    ap.add_argument("--threads", type=int, default=2, help="rneaInParallel threads")
    args = ap.parse_args(argv)

    import pinocchio as pin

    robot = dynid.models.tx90()
    model = pin.buildModelFromXML(robot_to_urdf(robot))
    data = model.createData()
    N, n, n_loop = args.n, robot.n_joints, min(args.loop_samples, args.n)
    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), size=(N, n))
    qd = rng.normal(size=(N, n))
    qdd = rng.normal(size=(N, n))
    qj, qdj, qddj = (jax.device_put(x) for x in (q, qd, qdd))
    print(f"device: {jax.devices()[0].device_kind}, {os.cpu_count()} CPUs; robot {robot.name}, "
          f"N = {N}, float64")  # fmt: skip

    # --- correctness on a few states before timing
    k = slice(0, 16)
    tau_ref = np.stack([pin.rnea(model, data, q[i], qd[i], qdd[i]) for i in range(16)])
    Wp = np.stack(
        [pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i]) for i in range(16)]
    )
    err_tau = np.abs(np.asarray(robot.inverse_dynamics(q[k], qd[k], qdd[k])) - tau_ref).max()
    err_W = np.abs(np.asarray(robot.regressor(q[k], qd[k], qdd[k]))[..., : 10 * n] - Wp).max()
    print(f"check vs Pinocchio on 16 states: |tau| {err_tau:.1e} N m, |W| {err_W:.1e}")

    res: dict[str, float] = {}
    # --- regressor
    res["W_compile_s"] = _compile_time(R.regressor, robot, qj, qdj, qddj)
    res["W_jax_s"], W = _best(lambda: R.regressor(robot, qj, qdj, qddj), args.repeat)
    del W
    fill = jax.jit(lambda x: jnp.broadcast_to(x[:, :1, None], (N, n, 14 * n)) * 2.0)
    jax.block_until_ready(fill(qj))
    res["W_fill_s"], W = _best(lambda: fill(qj), args.repeat)
    del W
    t = time.perf_counter()
    for i in range(n_loop):
        pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i])
    res["W_pin_loop_s"] = (time.perf_counter() - t) * N / n_loop

    # --- inverse dynamics
    res["id_compile_s"] = _compile_time(R.inverse_dynamics, robot, qj, qdj, qddj)
    res["id_jax_s"], tau = _best(lambda: R.inverse_dynamics(robot, qj, qdj, qddj), args.repeat)
    t = time.perf_counter()
    for i in range(n_loop):
        pin.rnea(model, data, q[i], qd[i], qdd[i])
    res["id_pin_loop_s"] = (time.perf_counter() - t) * N / n_loop
    pool = pin.ModelPool(model, args.threads)
    qT, qdT, qddT = (np.asfortranarray(x.T) for x in (q, qd, qdd))
    tau_par = np.zeros((n, N), order="F")
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        pin.rneaInParallel(args.threads, pool, qT, qdT, qddT, tau_par)
        times.append(time.perf_counter() - t)
    res["id_pin_parallel_s"] = min(times)
    err_par = np.abs(tau_par.T - np.asarray(tau)).max()

    # --- normal equations (what identification needs)
    taun = np.asarray(tau)
    w1 = jnp.ones(n, qj.dtype)
    chunk = args.chunk or (R.NE_CHUNK_CPU if jax.default_backend() == "cpu" else R.NE_CHUNK_OTHER)
    pin_chunk = args.pin_chunk
    res["ne_compile_s"] = _compile_time(
        R.chunked_normal_equations,
        robot,
        qj,
        qdj,
        qddj,
        jnp.asarray(taun),
        w1,
        None,
        chunk=chunk,
    )
    ne = dynid.batch.regressor_normal_equations(robot, q, qd, qdd, taun, chunk=chunk)  # warm up
    res["ne_jax_s"], ne = _best(
        lambda: dynid.batch.regressor_normal_equations(robot, qj, qdj, qddj, taun, chunk=chunk),
        args.repeat,
    )
    # the same on one core: one part (the default runs R.NE_PARTS_CPU parts at once)
    parts, R.NE_PARTS_CPU = R.NE_PARTS_CPU, 1
    try:
        res["ne_jax_one_s"], _ = _best(
            lambda: dynid.batch.regressor_normal_equations(robot, qj, qdj, qddj, taun, chunk=chunk),
            args.repeat,
        )
    finally:
        R.NE_PARTS_CPU = parts
    P = 14 * n
    A = np.zeros((10 * n, 10 * n))
    b = np.zeros(10 * n)
    t = time.perf_counter()
    for i in range(n_loop):
        Wi = pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i])
        A += Wi.T @ Wi
        b += Wi.T @ taun[i]
    res["ne_pin_loop_s"] = (time.perf_counter() - t) * N / n_loop
    G_pin = _pin_chunked_normal_equations(pin, model, data, q, qd, qdd, taun, n_loop, pin_chunk)
    t = time.perf_counter()
    _pin_chunked_normal_equations(pin, model, data, q, qd, qdd, taun, n_loop, pin_chunk)
    res["ne_pin_chunked_s"] = (time.perf_counter() - t) * N / n_loop
    W_sub = np.asarray(robot.regressor(q[:n_loop], qd[:n_loop], qdd[:n_loop]))[..., : 10 * n]
    W_sub = W_sub.reshape(-1, 10 * n)
    err_ne = np.abs(A - W_sub.T @ W_sub).max() / np.abs(A).max()
    ne_full = dynid.batch.regressor_normal_equations(
        robot, q[:n_loop], qd[:n_loop], qdd[:n_loop], taun[:n_loop], chunk=chunk
    )
    err_ne2 = np.abs(np.asarray(ne_full.WtW)[: 10 * n, : 10 * n] - A).max() / np.abs(A).max()
    err_ne3 = max(
        np.abs(np.asarray(ne_full.WtW) - G_pin[:P, :P]).max() / np.abs(G_pin[:P, :P]).max(),
        np.abs(np.asarray(ne_full.Wty) - G_pin[:P, P]).max() / np.abs(G_pin[:P, P]).max(),
    )

    us = 1e6 / N
    print(f"\n{'':38s}{'total s':>10s}{'us/sample':>11s}")
    rows = [
        ("regressor, dynid (jit)", res["W_jax_s"]),
        (f"regressor, pin loop (x{N // n_loop} of {n_loop})", res["W_pin_loop_s"]),
        ("  (writing an array that size)", res["W_fill_s"]),
        ("inverse dyn., dynid (jit)", res["id_jax_s"]),
        ("inverse dyn., pin.rnea loop (scaled)", res["id_pin_loop_s"]),
        (f"inverse dyn., pin.rneaInParallel({args.threads})", res["id_pin_parallel_s"]),
        (f"normal eq., dynid (chunk {chunk}, {parts} parts)", res["ne_jax_s"]),
        ("normal eq., dynid on one core (1 part)", res["ne_jax_one_s"]),
        (f"normal eq., pin chunk {pin_chunk} + BLAS (scaled)", res["ne_pin_chunked_s"]),
        ("normal eq., pin loop + numpy (scaled)", res["ne_pin_loop_s"]),
    ]
    for name, s in rows:
        print(f"{name:38s}{s:10.3f}{s * us:11.2f}")
    print(f"\ncompile: regressor {res['W_compile_s']:.1f} s, inverse dynamics "
          f"{res['id_compile_s']:.1f} s, normal equations {res['ne_compile_s']:.1f} s "
          "(apart from the run times above)")  # fmt: skip
    print("ratios (> 1: dynid faster)")
    print(f"  regressor vs pin loop:            {res['W_pin_loop_s'] / res['W_jax_s']:7.1f}x"
          f"   (the write alone: {res['W_pin_loop_s'] / res['W_fill_s']:.1f}x)")  # fmt: skip
    print(f"  inverse dyn. vs pin.rnea loop:    {res['id_pin_loop_s'] / res['id_jax_s']:7.1f}x")
    print(f"  inverse dyn. vs rneaInParallel:   {res['id_pin_parallel_s'] / res['id_jax_s']:7.2f}x")
    print(f"  normal eq. vs pin chunk + BLAS:   {res['ne_pin_chunked_s'] / res['ne_jax_s']:7.1f}x")
    print(f"  normal eq. vs pin loop + numpy:   {res['ne_pin_loop_s'] / res['ne_jax_s']:7.1f}x")
    print(f"  normal eq. on one core vs pin chunk + BLAS: "
          f"{res['ne_pin_chunked_s'] / res['ne_jax_one_s']:.1f}x")  # fmt: skip
    print(f"normal-equation throughput: {N / res['ne_jax_s']:.3g} samples/s "
          f"({N * n / res['ne_jax_s']:.3g} rows/s, {P} parameters)")  # fmt: skip
    print(f"checks: rneaInParallel vs dynid {err_par:.1e} N m; normal equations vs pin loop "
          f"{err_ne:.1e} (stacked) {err_ne2:.1e} (chunked), vs pin chunk + BLAS {err_ne3:.1e} "
          "(all columns), relative")  # fmt: skip
    return res


if __name__ == "__main__":
    main()
