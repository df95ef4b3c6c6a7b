"""Evidence for the screw-axis solver (``hecal.closed_form.screw``): efficiency against the bound,
speed, consistency checks, printed as tables.

Run: ``.venv/bin/python -u -m validation.hecal_screw_evidence [--trials 200]``

1. Efficiency (MSE / trace of the Cramér-Rao bound, per block of X: rotation, translation) at
   the default study's baseline (``experiments/studies/default.toml``: TX90 + Polaris noise,
   rot_A = 1e-4 rad, trans_A = 0.1 mm, rot_B = 2e-3 rad, trans_B = 0.25 mm; 20 poses, rotations
   up to 10 deg, a 10 cm cube), every closed form on the same draws: ``screw`` weighted by the
   noise model on all pairs of poses (what ``hecal.calibrate(problem, method="screw")`` uses),
   ``screw`` unweighted on consecutive motions (what the sweep calls,
   ``hecal.closed_form.axxb.solve``),
   each classic AX=XB method on consecutive motions (the sweep's scheme) and on all pairs
   (``hecal.calibrate``'s), and the AX=ZB methods.
2. The same across the default study's rotation-range sweep (2-90 deg).
3. Time per problem (vmapped batch, compiled, CPU), screw against Park, and the ablation of the
   Gauss-Newton step (``steps=0`` is the weighted Procrustes + moments alone).
4. ``hecal.screw_consistency`` on an injected outlier and on a mis-paired stream.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import hecal
import robocal
from hecal.closed_form import axxb, axzb, screw
from hecal.data import synthetic
from hecal.ml.bound import crlb_arrays
from robocal import lie

BASE_NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)
CLASSIC = ("tsai", "park", "horaud", "andreff", "daniilidis", "chou")
AXZB = ("shah", "li", "dornaika")


def _labels():
    return (
        ["screw (weighted, all pairs)", "screw (unit, consecutive)"]
        + [f"{m} (consecutive)" for m in CLASSIC]
        + [f"{m} (all pairs)" for m in CLASSIC]
        + list(AXZB)
    )


def _trial_fn(n: int):
    noise = hecal.NoiseModel(**BASE_NOISE)

    def trial(key, rot_range):
        p = synthetic.sample_problem(key, n, rot_range=rot_range, trans_range=0.05, **BASE_NOISE)
        cA, cB = noise.covariances(n, p.A.dtype)
        Ac, Bc = hecal.batch.relative_motions(p.A, p.B, "consecutive")
        Aa, Ba = hecal.batch.relative_motions(p.A, p.B, "all")
        Xs = [screw.solve_axzb(p.A, p.B, cA, cB)[0], screw.solve(Ac, Bc)]
        Xs += [axxb.solve(Ac, Bc, m) for m in CLASSIC]
        Xs += [axxb.solve(Aa, Ba, m) for m in CLASSIC]
        Xs += [axzb.solve(p.A, p.B, m)[0] for m in AXZB]
        err = jnp.stack(
            [jnp.stack([lie.rotation_error(X, p.X), lie.translation_error(X, p.X)]) for X in Xs]
        )
        d = jnp.diagonal(crlb_arrays(p.A_true, p.B_true, p.X, p.Z, noise).covariance)
        return err**2, jnp.stack([d[3:6].sum(), d[:3].sum()])

    return jax.jit(jax.vmap(trial, in_axes=(0, None)))


def _efficiency(f, trials: int, rot_range: float, seed: int = 20261213):
    keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    e2, bound = (np.asarray(v) for v in f(keys, rot_range))
    return e2.mean(0) / bound.mean(0)[None, :]  # (methods, 2)


def efficiency_section(trials: int, n: int = 20):
    print(f"\n1. Efficiency at the default study's baseline: N = {n}, 10 deg, {trials} trials")
    print("   MSE / trace(CRLB) of X (1 = the bound)")
    f = _trial_fn(n)
    t0 = time.time()
    eff = _efficiency(f, trials, 0.1745)
    print(f"   ({time.time() - t0:.0f} s with compilation)")
    print(f"   {'method':32s} {'rotation':>10s} {'translation':>12s}")
    for name, (r, t) in zip(_labels(), eff, strict=True):
        print(f"   {name:32s} {r:10.2f} {t:12.2f}")
    return f


def sweep_section(f, trials: int):
    print(f"\n2. Across the rotation-range sweep ({trials} trials per cell), MSE / trace(CRLB)")
    labels = _labels()
    show = [0, 1, labels.index("park (consecutive)"), labels.index("park (all pairs)")]
    show += [labels.index("daniilidis (all pairs)"), labels.index("shah")]
    head = " ".join(f"{labels[k][:22]:>24s}" for k in show)
    print(f"   {'deg':>5s} {'':5s} {head}")
    for deg in (2, 5, 10, 20, 45, 90):
        eff = _efficiency(f, trials, float(np.deg2rad(deg)))
        for col, what in ((0, "rot"), (1, "trans")):
            row = " ".join(f"{eff[k, col]:24.2f}" for k in show)
            print(f"   {deg:5d} {what:5s} {row}")


def _time(fn, *args, repeat: int = 5) -> float:
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def timing_section(batch: int = 256, n: int = 20, trials: int = 200):
    print(f"\n3. Time per problem (N = {n} poses, batch of {batch}, compiled, best of 5, CPU)")
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    probs = jax.vmap(
        lambda k: synthetic.sample_problem(k, n, rot_range=0.1745, trans_range=0.05, **BASE_NOISE)
    )(keys)
    noise = hecal.NoiseModel(**BASE_NOISE)
    cA, cB = noise.covariances(n, probs.A.dtype)

    def screw_all(A, B, steps):
        return screw.solve_axzb(A, B, cA, cB, steps=steps)[0]

    def park(A, B, pairs):
        return axxb.solve(*hecal.batch.relative_motions(A, B, pairs), "park")

    def screw_cons(A, B):
        return screw.solve(*hecal.batch.relative_motions(A, B, "consecutive"))

    cases = [
        ("park, consecutive motions", jax.jit(jax.vmap(lambda A, B: park(A, B, "consecutive")))),
        ("park, all pairs", jax.jit(jax.vmap(lambda A, B: park(A, B, "all")))),
        ("screw unit, consecutive", jax.jit(jax.vmap(screw_cons))),
        ("screw weighted, all pairs, steps=0", jax.jit(jax.vmap(lambda A, B: screw_all(A, B, 0)))),
        ("screw weighted, all pairs, steps=1", jax.jit(jax.vmap(lambda A, B: screw_all(A, B, 1)))),
        ("screw weighted, all pairs, steps=2", jax.jit(jax.vmap(lambda A, B: screw_all(A, B, 2)))),
    ]
    for name, fn in cases:
        dt = _time(fn, probs.A, probs.B)
        print(f"   {name:38s} {1e6 * dt / batch:10.1f} us / problem")
    print(f"\n   Gauss-Newton steps of the registration at the baseline ({trials} trials):")
    nm = noise

    def trial(key, steps):
        p = synthetic.sample_problem(key, n, rot_range=0.1745, trans_range=0.05, **BASE_NOISE)
        d = jnp.diagonal(crlb_arrays(p.A_true, p.B_true, p.X, p.Z, nm).covariance)
        X = screw.solve_axzb(p.A, p.B, cA, cB, steps=steps)[0]
        e = jnp.stack([lie.rotation_error(X, p.X), lie.translation_error(X, p.X)])
        return e**2, jnp.stack([d[3:6].sum(), d[:3].sum()])

    keys = jax.random.split(jax.random.PRNGKey(20261213), trials)
    for steps in (0, 1, 2):
        e2, b = (np.asarray(v) for v in jax.jit(jax.vmap(lambda k, s=steps: trial(k, s)))(keys))
        r, t = e2.mean(0) / b.mean(0)
        print(f"   steps={steps}: efficiency rotation {r:6.2f}, translation {t:6.2f}")


def consistency_section(n: int = 20):
    print(f"\n4. hecal.screw_consistency, N = {n}, the baseline's noise, 20 deg rotations")
    p = synthetic.sample_problem(
        jax.random.PRNGKey(5), n, rot_range=0.349, trans_range=0.05, **BASE_NOISE
    )
    A, B = np.asarray(p.A), np.asarray(p.B)
    noise = hecal.NoiseModel(**BASE_NOISE)
    print("   clean data:")
    print("     " + str(hecal.screw_consistency(hecal.eye_to_hand(A, B, noise=noise))))
    Bo = B.copy()
    Bo[14] = Bo[14] @ np.asarray(robocal.se3.exp(jnp.array([0.0, 0.0, 0.002, 0.0, 0.05, 0.0])))
    print("   pose 14's tracker pose turned by a further 2.9 deg and moved 2 mm:")
    c = hecal.screw_consistency(hecal.eye_to_hand(A, Bo, noise=noise))
    print("     " + "\n     ".join(c.messages))
    print("     worst pairs:\n       " + c.table(4).replace("\n", "\n       "))
    print("   the tracker stream one sample ahead (robot pose i with tracker pose i + 1):")
    c = hecal.screw_consistency(hecal.eye_to_hand(A[:-1], B[1:], noise=noise))
    print("     " + "\n     ".join(c.messages))


def main(argv=None):
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--sweep-trials", type=int, default=100)
    ap.add_argument("--skip", default="", help="comma list of sections to skip: 1,2,3,4")
    a = ap.parse_args(argv)
    skip = set(a.skip.split(","))
    t0 = time.time()
    f = None
    if "1" not in skip or "2" not in skip:
        f = efficiency_section(a.trials) if "1" not in skip else _trial_fn(20)
        print(f"    ({time.time() - t0:.0f} s so far)")
    if "2" not in skip:
        sweep_section(f, a.sweep_trials)
        print(f"    ({time.time() - t0:.0f} s so far)")
    if "3" not in skip:
        timing_section(trials=a.trials)
        print(f"    ({time.time() - t0:.0f} s so far)")
    if "4" not in skip:
        consistency_section()
    print(f"\ntotal {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
