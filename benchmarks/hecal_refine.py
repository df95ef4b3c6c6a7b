"""Benchmark: closed form + ML refinement, batched, against OpenCV's closed-form loop.

Same process, same poses: ``--n`` eye-in-hand problems of ``--poses`` poses (OpenCV's test
protocol generator of ``validation.hecal_refine_evidence``: tracker noise 2 mrad /
5 mm, robot noise 1 mrad / 1 mm).

* ours: ``jit(vmap(closed form (Shah, A X = Z B) + Levenberg-Marquardt refinement with the
  Laplace covariance))`` over all problems at once (float64), with the generating per-pose
  noise covariances; and the same with ``hecal.ml.refine.refine_fast`` (the batched solver of the
  same ML problem) and the Laplace covariance at its optimum;
* OpenCV: a Python loop over ``cv2.calibrateHandEye`` (Park, closed form only, no covariance),
  timed on ``--loop-samples`` problems and scaled to ``--n`` (said in the output).

Compile time is reported apart from run time (best of ``--repeat`` after compiling).

Run: ``.venv/bin/python -m benchmarks.hecal_refine [--n 10000]``
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import hecal
from hecal.closed_form import axzb
from hecal.ml import losses
from hecal.ml.bound import laplace_covariance
from hecal.ml.noise import NoiseModel, inverted
from hecal.ml.refine import refine_arrays, refine_fast
from robocal import lie
from validation.hecal_refine_evidence import opencv_trial


def _pipeline(A, B, cov_A, cov_B):
    X0, Z0 = axzb.solve(A, B, "shah")
    est = refine_arrays(A, B, X0, Z0, NoiseModel(cov_A=cov_A, cov_B=cov_B))
    return est.X, est.Z, est.covariance, est.converged


def _pipeline_fast(A, B, cov_A, cov_B):
    X0, Z0 = axzb.solve(A, B, "shah")
    noise = NoiseModel(cov_A=cov_A, cov_B=cov_B)
    est = refine_fast(A, B, X0, Z0, noise)
    # the same Laplace covariance as refine_arrays: J of the whitened residuals at the optimum
    J = jax.jacfwd(lambda d: losses.whitened_residuals(d, est.X, est.Z, A, B, noise))(
        jnp.zeros(12, A.dtype)
    )
    return est.X, est.Z, laplace_covariance(J).covariance, est.converged


batched = jax.jit(jax.vmap(_pipeline))
batched_fast = jax.jit(jax.vmap(_pipeline_fast))


def main(argv=None) -> dict:
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    from experiments.opencv import calibrate_hand_eye

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--loop-samples", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    n_unique = min(a.n, 1000)  # the generator is a Python loop; tile its problems up to n
    data = [opencv_trial(rng, robot_noise=True, n=a.poses) for _ in range(n_unique)]
    reps = -(-a.n // n_unique)
    Xt = np.tile(np.stack([d[0] for d in data]), (reps, 1, 1))[: a.n]
    G = np.tile(np.stack([d[1] for d in data]), (reps, 1, 1, 1))[: a.n]
    C = np.tile(np.stack([d[2] for d in data]), (reps, 1, 1, 1))[: a.n]
    problem = hecal.eye_in_hand(G, C)  # B = T_cam_target^-1
    A, B = problem.A, problem.B
    # The generating noise (as in the validation script): per-pose covariances, B inverted.
    cA = jnp.asarray(np.tile(np.stack([d[3] for d in data]), (reps, 1, 1, 1))[: a.n])
    cB = np.tile(np.stack([d[4] for d in data]), (reps, 1, 1, 1))[: a.n]
    cB = inverted(jnp.asarray(cB).reshape(-1, 6, 6), jnp.asarray(C).reshape(-1, 4, 4))
    cB = cB.reshape(a.n, a.poses, 6, 6)

    def timed(fn):
        t = time.perf_counter()
        compiled = fn.lower(A, B, cA, cB).compile()
        t_compile = time.perf_counter() - t
        times = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            out = jax.block_until_ready(compiled(A, B, cA, cB))
            times.append(time.perf_counter() - t)
        return min(times), t_compile, out

    t_ours, t_compile, (X, Z, cov, ok) = timed(batched)
    t_fast, t_compile_fast, (Xf, Zf, covf, okf) = timed(batched_fast)
    d_fast = float(jnp.max(lie.rotation_error(Xf, X))), float(jnp.max(lie.translation_error(Xf, X)))
    d_cov = float(jnp.max(jnp.abs(covf - cov) / jnp.abs(cov).max(axis=(-1, -2), keepdims=True)))

    m = min(a.loop_samples, a.n)
    t = time.perf_counter()
    X_cv = []
    for i in range(m):
        R, tt = calibrate_hand_eye(
            G[i, :, :3, :3], G[i, :, :3, 3], C[i, :, :3, :3], C[i, :, :3, 3], "park"
        )
        Xe = np.eye(4)
        Xe[:3, :3], Xe[:3, 3] = R, tt.ravel()
        X_cv.append(Xe)
    t_cv = (time.perf_counter() - t) * a.n / m

    def err(Xe):
        Xe, Xr = jnp.asarray(Xe), jnp.asarray(Xt[:m])
        rot = np.rad2deg(np.median(np.asarray(lie.rotation_error(Xe, Xr))))
        return rot, 1e3 * np.median(np.asarray(lie.translation_error(Xe, Xr)))

    e_ours, e_cv = err(np.asarray(X)[:m]), err(np.stack(X_cv))
    print(f"{a.n} problems x {a.poses} poses, float64, CPU ({jax.device_count()} device)")
    print(
        f"  hecal closed form + ML refinement + covariance, jit(vmap): {t_ours:8.3f} s "
        f"({1e6 * t_ours / a.n:7.1f} us/problem), compile {t_compile:.1f} s (apart), "
        f"converged {int(np.sum(ok))}/{a.n}"
    )
    print(
        f"  hecal closed form + refine_fast + covariance, jit(vmap):  {t_fast:8.3f} s "
        f"({1e6 * t_fast / a.n:7.1f} us/problem), compile {t_compile_fast:.1f} s (apart), "
        f"converged {int(np.sum(okf))}/{a.n}; vs LM: X within {d_fast[0]:.1e} rad / "
        f"{d_fast[1]:.1e} m, covariance within {d_cov:.1e} (relative)"
    )
    print(
        f"  OpenCV calibrateHandEye (Park) loop, {m} timed, scaled: {t_cv:8.3f} s "
        f"({1e6 * t_cv / a.n:7.1f} us/problem)"
    )
    print(f"  ratio OpenCV / hecal (LM): {t_cv / t_ours:.2f}x; (refine_fast): {t_cv / t_fast:.2f}x")
    print(
        f"  median X error on the {m} timed problems: hecal {e_ours[0]:.4f} deg "
        f"{e_ours[1]:.3f} mm; OpenCV Park {e_cv[0]:.4f} deg {e_cv[1]:.3f} mm"
    )
    return dict(
        t_ours=t_ours, t_fast=t_fast, t_compile=t_compile, t_cv=t_cv, ratio=t_cv / t_ours,
        ratio_fast=t_cv / t_fast,
    )  # fmt: skip


if __name__ == "__main__":
    main()
