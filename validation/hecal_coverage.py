"""Are hecal's error bars true? Coverage of the 95 % Laplace ellipsoid and the 95 % emcee region.

For each trial of the default study's rig (``experiments/studies/default.toml`` baseline: N = 20
poses, 10 deg rotation range, 10 cm cube, robot noise 0.1 mrad / 0.1 mm, Polaris-like tracker
noise 2 mrad / 0.25 mm; times a noise scale), with a fresh truth and fresh noise:

1. closed form (``hecal.closed_form.axzb.solve``, Shah) and ML refinement of ``A_k X = Z B_k``
   (``hecal.calibrate`` per trial, the true noise model);
2. Laplace: ``delta_true = (log(X_est^-1 X_true), log(Z_est^-1 Z_true))`` is inside the 95 %
   ellipsoid iff ``delta^T C^-1 delta <= chi2_12(0.95)`` (and for X alone with its 6x6 block and
   ``chi2_6``);
3. posterior: ``hecal.posterior`` (emcee, vectorised log-prob, walkers from the Laplace
   covariance, short chains) and ``Posterior.contains``: the truth's Mahalanobis distance
   (centre and covariance from the first half of the chain) below the 95 % quantile of the
   second half's distances (sample splitting, see its docstring).

With ``T`` trials the coverage has a binomial standard error ``sqrt(0.95 * 0.05 / T)`` (1 % at
T = 500); the Wilson 95 % interval is printed with it. The target is 93 % to 97 %.

Then, at low noise (the smallest scale), the first few problems with long chains: the posterior
covariance against the Laplace covariance, per diagonal entry (target: within 10 %).

Run (9 minutes on 2 cores shared with other jobs: 500 x 2 refinements, 500 posteriors of
32 walkers x 160 steps at 0.64 s each, 3 long chains):
    .venv/bin/python -m validation.hecal_coverage --trials 500
"""

from __future__ import annotations

import argparse
import time
import warnings
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

import hecal
from hecal.closed_form import axzb
from hecal.data import synthetic
from hecal.ml.bayes import Posterior, posterior
from hecal.ml.noise import NoiseModel
from robocal.lie import inverse, log
from robocal.mcmc import ChainTooShortWarning

BASE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)
RIG = dict(rot_range=np.deg2rad(10.0), trans_range=0.05)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


@partial(jax.jit, static_argnums=2)
def _draw_chunk(keys, stds, n_poses: int):
    """One chunk of problems and their closed forms, vmapped; one compile for every scale."""
    kw = dict(rot_A=stds[0], trans_A=stds[1], rot_B=stds[2], trans_B=stds[3])
    prob = jax.vmap(lambda k: synthetic.sample_problem(k, n_poses, **RIG, **kw))(keys)
    X0, Z0 = jax.vmap(lambda a, b: axzb.solve(a, b, "shah"))(prob.A, prob.B)
    return prob, X0, Z0


class _Batch:
    """Per-trial ``hecal.calibrate`` estimates stacked like a vmapped ``Estimate``."""

    def __init__(self, ests):
        self.X = np.stack([np.asarray(e.X) for e in ests])
        self.Z = np.stack([np.asarray(e.Z) for e in ests])
        self.covariance = np.stack([np.asarray(e.covariance) for e in ests])
        self.converged = np.array([bool(e.converged) for e in ests])


def draw_and_refine(key, trials: int, n_poses: int, scale: float, chunk: int = 50):
    """``trials`` problems (vmapped draws and closed forms) and their ML estimates.

    The refinement runs per trial through ``hecal.calibrate`` (compiled once): the same program
    vmapped over 50 trials intermittently deadlocked the XLA CPU runtime here (jax 0.10, all
    worker threads idle, main thread in block_until_ready), which the per-trial call never did.
    """
    noise_kw = {k: scale * v for k, v in BASE.items()}
    noise = NoiseModel(**noise_kw)
    stds = jnp.array([noise_kw[k] for k in ("rot_A", "trans_A", "rot_B", "trans_B")])
    n_chunks = -(-trials // chunk)
    keys = jax.random.split(key, n_chunks * chunk).reshape(n_chunks, chunk, -1)
    parts = []
    for k in keys:
        out = jax.block_until_ready(_draw_chunk(k, stds, n_poses))
        parts.append(jax.tree.map(np.asarray, out))
    prob, X0, Z0 = jax.tree.map(lambda *xs: np.concatenate(xs)[:trials], *parts)
    ests = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(trials):
            problem = hecal.eye_to_hand(prob.A[i], prob.B[i], noise=noise)
            ests.append(hecal.calibrate(problem, start=(X0[i], Z0[i])))
    est = _Batch(ests)
    d = np.stack(
        [
            np.concatenate(
                [
                    np.asarray(log(inverse(jnp.asarray(est.X[i])) @ prob.X[i])),
                    np.asarray(log(inverse(jnp.asarray(est.Z[i])) @ prob.Z[i])),
                ]
            )
            for i in range(trials)
        ]
    )
    return noise, prob, est, d


def laplace_coverage(est, d) -> dict:
    C = np.asarray(est.covariance)
    m2 = np.einsum("ti,tij,tj->t", d, np.linalg.inv(C), d)
    m2X = np.einsum("ti,tij,tj->t", d[:, :6], np.linalg.inv(C[:, :6, :6]), d[:, :6])
    return {
        "joint": m2 <= stats.chi2.ppf(0.95, 12),
        "X": m2X <= stats.chi2.ppf(0.95, 6),
        "converged": np.asarray(est.converged),
    }


class _Est:
    """The fields ``posterior`` reads from an estimate, for one trial of a vmapped batch."""

    def __init__(self, est, i):
        self.X = np.asarray(est.X[i])
        self.Z = np.asarray(est.Z[i])
        self.covariance = np.asarray(est.covariance[i])
        self.converged = bool(est.converged[i])


def posterior_coverage(noise, prob, est, trials, steps, burn, seed, walkers):
    inside, taus, accs = [], [], []
    t0 = time.perf_counter()
    for i in range(trials):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ChainTooShortWarning)
            post: Posterior = posterior(
                _Est(est, i), np.asarray(prob.A[i]), np.asarray(prob.B[i]), noise=noise,
                n_samples=walkers * steps, n_walkers=walkers, burn=burn, seed=seed + i,
            )  # fmt: skip
        inside.append(post.contains(np.asarray(prob.X[i]), np.asarray(prob.Z[i]), 0.95))
        taus.append(np.nanmax(post.autocorr_time))
        accs.append(post.acceptance_fraction)
        if (i + 1) % 100 == 0:
            print(f"    posterior {i + 1}/{trials} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return np.array(inside), np.array(taus), np.array(accs), time.perf_counter() - t0


def agreement(noise, prob, est, n: int, steps: int, seed: int):
    ratios = []
    for i in range(n):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ChainTooShortWarning)
            post = posterior(
                _Est(est, i), np.asarray(prob.A[i]), np.asarray(prob.B[i]), noise=noise,
                n_samples=96 * steps, n_walkers=96, burn=300, seed=seed + i,
            )  # fmt: skip
        C = np.asarray(est.covariance[i])
        ratios.append(np.diag(post.covariance) / np.diag(C))
        print(
            f"    problem {i}: posterior/Laplace variance ratio min {ratios[-1].min():.3f} max "
            f"{ratios[-1].max():.3f}, chain {steps} steps = {steps / post.autocorr_time.max():.0f}"
            f" tau, acceptance {post.acceptance_fraction:.2f}"
        )
    return np.array(ratios)


def main(argv=None):
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--n-poses", type=int, default=20)
    ap.add_argument("--scales", type=float, nargs="+", default=[0.25, 1.0])
    ap.add_argument("--post-steps", type=int, default=120, help="kept steps per posterior chain")
    ap.add_argument("--post-burn", type=int, default=40)
    ap.add_argument("--post-walkers", type=int, default=32)
    ap.add_argument(
        "--post-scales",
        type=float,
        nargs="*",
        default=[1.0],
        help="noise scales at which the (slow) posterior coverage is run",
    )
    ap.add_argument("--agree-problems", type=int, default=4)
    ap.add_argument("--agree-steps", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=20261213)
    args = ap.parse_args(argv)
    key = jax.random.PRNGKey(args.seed)
    print(
        f"rig: N = {args.n_poses}, rotation range 10 deg, 10 cm cube; base noise (rad, m) "
        f"{BASE}; {args.trials} trials per noise scale; target 93-97 %"
    )
    low = None
    for j, scale in enumerate(args.scales):
        t0 = time.perf_counter()
        noise, prob, est, d = draw_and_refine(jax.random.fold_in(key, j), args.trials,
                                              args.n_poses, scale)  # fmt: skip
        if scale == min(args.scales):
            low = (noise, prob, est)
        lap = laplace_coverage(est, d)
        t_ref = time.perf_counter() - t0
        n = args.trials
        print(f"\nnoise scale {scale}: draws + closed form + refinement {t_ref:.1f} s "
              f"(incl. compile); converged {lap['converged'].mean():.1%}")  # fmt: skip
        for name in ("joint", "X"):
            k = int(lap[name].sum())
            lo, hi = wilson(k, n)
            what = "(X, Z) 12-d" if name == "joint" else "X alone 6-d"
            print(f"  Laplace 95 % ellipsoid, {what}: {k / n:.1%} contain the truth "
                  f"(Wilson 95 % CI {lo:.1%} - {hi:.1%})")  # fmt: skip
        if scale not in args.post_scales:
            continue
        inside, taus, accs, t_post = posterior_coverage(
            noise, prob, est, n, args.post_steps, args.post_burn, args.seed, args.post_walkers
        )
        k = int(inside.sum())
        lo, hi = wilson(k, n)
        print(
            f"  posterior 95 % region (emcee, {args.post_walkers} walkers, {args.post_burn} burn "
            f"+ {args.post_steps} steps): {k / n:.1%} contain the truth (Wilson 95 % CI "
            f"{lo:.1%} - {hi:.1%}); tau median {np.median(taus):.1f} steps, acceptance median "
            f"{np.median(accs):.2f}; {t_post:.0f} s ({1e3 * t_post / n:.0f} ms per trial)"
        )
        print(
            f"  Laplace and posterior agree on {np.mean(inside == lap['joint']):.1%} of trials "
            f"(both inside {(inside & lap['joint']).mean():.1%})"
        )
    if args.agree_problems and low is not None:
        print(
            f"\nLaplace vs posterior covariance at low noise (scale {min(args.scales)}), the first "
            f"{args.agree_problems} problems, 96 walkers x {args.agree_steps} steps:",
            flush=True,
        )
        r = agreement(*low, args.agree_problems, args.agree_steps, args.seed)
        print(
            f"  all {r.size} variance ratios: min {r.min():.3f}, max {r.max():.3f}, mean "
            f"{r.mean():.3f}; largest |ratio - 1| = {np.abs(r - 1).max():.1%} (target 10 %)"
        )


if __name__ == "__main__":
    main()
