"""Does the covariance of the identified base parameters hold under preprocessing? The default
study's TX90 impairment sweep (``[dynid_sweep]`` of ``experiments/studies/default.toml``: noise,
query jitter, torque delay, torque quantisation, rate, one at a time) run with many trials per
cell by the sweep engine (:mod:`experiments.tasks.dynid`: simulated asynchronous controller log,
``dynid.preprocess``, Gautier's two-step WLS), scored against the simulated robot's true base
parameters.

Per cell, for the white covariance ``(Phi^T S^-1 Phi)^-1`` (before) and ``dynid.identify``'s
default HAC covariance (:mod:`robocal.hac`; after):

* coverage of the 95 % confidence region of the ``P`` base parameters: the fraction of trials
  with ``e^T C^-1 e <= chi2_P(0.95)`` (``e`` the error against the truth, ``C`` that trial's
  covariance), with its 95 % Wilson interval; the mean of ``e^T C^-1 e / P`` (1 when honest);
* MSE / predicted variance: the median over base parameters of
  ``mean(e_i^2) / mean(C_ii)`` over the trials (the report's efficiency column).

Bias check (a bias from preprocessing, e.g. filter distortion, would fail the coverage whatever
the covariance): Hotelling's test of a zero mean error over the trials, ``T^2 = N ebar^T S^-1
ebar`` with ``S`` the trials' sample covariance, ``F = (N - P) / (P (N - 1)) T^2 ~ F(P, N - P)``
under no bias (its p-value), and the median over parameters of ``ebar_i^2 / mean(e_i^2)`` (the
share of the MSE that is bias; about ``1 / N`` without bias).

Run: ``.venv/bin/python -m validation.dynid_covariance_evidence [--trials 100] [--out DIR]``
(the sweep's results go to ``DIR``, default a temporary folder; a rerun with the same ``DIR``
resumes / reuses them). About 20 minutes for 100 trials per cell on 2 cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

AIM_COVERAGE = (0.90, 0.98)
AIM_EFFICIENCY = (0.7, 1.4)


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def cell_figures(err, std, chi2, P: int) -> dict:
    """Coverage (with Wilson interval), mean chi2 / P and MSE / predicted variance of one cell's
    trials: ``err (N, P)``, ``std (N, P)``, ``chi2 (N,)``."""
    from scipy import stats

    ok = np.isfinite(chi2)
    k, n = int(np.sum(chi2[ok] <= stats.chi2.ppf(0.95, P))), int(ok.sum())
    lo, hi = wilson(k, n)
    eff = float(np.median(np.mean(err**2, axis=0) / np.mean(std**2, axis=0)))
    return {
        "coverage": k / n if n else float("nan"),
        "wilson": (lo, hi),
        "chi2_per_dof": float(np.mean(chi2[ok]) / P),
        "efficiency": eff,
    }


def bias_figures(err) -> dict:
    """Hotelling's test of zero mean error (p-value) and the median bias share of the MSE."""
    from scipy import stats

    N, P = err.shape
    mean = err.mean(axis=0)
    out = {"bias_share": float(np.median(mean**2 / np.mean(err**2, axis=0)))}
    if N > P:
        S = np.cov(err.T)
        t2 = N * mean @ np.linalg.solve(S, mean)
        F = (N - P) / (P * (N - 1)) * t2
        out["hotelling_p"] = float(stats.f.sf(F, P, N - P))
    else:
        out["hotelling_p"] = float("nan")
    return out


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from experiments.engine import run
    from experiments.spec import load_spec

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="trials per cell (default 100)")
    ap.add_argument("--out", type=Path, default=None, help="results folder (default: temporary)")
    ap.add_argument("--chunk", type=int, default=25, help="trials per compiled chunk")
    args = ap.parse_args(argv)

    root = Path(__file__).resolve().parents[1]
    study = load_spec(root / "experiments" / "studies" / "default.toml")
    spec = study.dynid_sweep_spec().replace(
        name="dynid_covariance_evidence", trials=args.trials, chunk_size=args.chunk
    )
    tmp = None
    if args.out is None:
        tmp = tempfile.TemporaryDirectory()
        out = Path(tmp.name) / "sweep"
    else:
        out = args.out
    t0 = time.perf_counter()
    ds = run(spec, out, progress=False)
    wall = time.perf_counter() - t0
    P = ds.sizes["parameter"]
    ok_all = (ds.failed.values == 0) & ds.trial_done.values
    base = spec.baseline_values
    swept = [f for f, _ in spec.sweep]
    print(
        f"TX90 impairment sweep of the default study: {ds.sizes['cell']} cells x "
        f"{ds.sizes['trial']} trials, P = {P} base parameters, seed {spec.seed} ({wall:.0f} s)"
    )
    print(
        f"aim: coverage of the 95 % region in [{AIM_COVERAGE[0]:.0%}, {AIM_COVERAGE[1]:.0%}], "
        f"MSE / predicted variance in [{AIM_EFFICIENCY[0]}, {AIM_EFFICIENCY[1]}]"
    )
    head = (
        f"{'cell':>4} {'impairment':28s} {'N':>4} | {'white: cover':>12} {'chi2/P':>7} "
        f"{'MSE/var':>7} | {'HAC: cover':>10} {'95 % Wilson':>13} {'chi2/P':>7} {'MSE/var':>7} "
        f"| {'bias p':>6} {'bias share':>10} | aim"
    )
    print(head)
    print("-" * len(head))
    misses = []
    for c in range(ds.sizes["cell"]):
        ok = ok_all[c]
        moved = [f for f in swept if not np.isclose(ds[f].values[c], float(base[f]))]
        desc = ", ".join(f"{f} = {ds[f].values[c]:.4g}" for f in moved) or "baseline"
        err = ds.base_error.values[c][ok]
        white = cell_figures(
            err, ds.base_std_white.values[c][ok], ds.base_chi2_white.values[c][ok], P
        )
        hac = cell_figures(err, ds.base_std.values[c][ok], ds.base_chi2.values[c][ok], P)
        bias = bias_figures(err)
        meets = (
            AIM_COVERAGE[0] <= hac["coverage"] <= AIM_COVERAGE[1]
            and AIM_EFFICIENCY[0] <= hac["efficiency"] <= AIM_EFFICIENCY[1]
        )
        if not meets:
            misses.append(desc)
        lo, hi = hac["wilson"]
        print(
            f"{c:4d} {desc:28s} {int(ok.sum()):4d} | {white['coverage']:12.1%} "
            f"{white['chi2_per_dof']:7.2f} {white['efficiency']:7.2f} | {hac['coverage']:10.1%} "
            f"{f'[{lo:.0%}, {hi:.0%}]':>13} {hac['chi2_per_dof']:7.2f} {hac['efficiency']:7.2f} "
            f"| {bias['hotelling_p']:6.3f} {bias['bias_share']:10.3f} | "
            f"{'met' if meets else 'MISSED'}"
        )
    failed = int(((ds.failed.values == 1) & ds.trial_done.values).sum())
    print(f"failed trials (log refused): {failed}")
    print(
        "every cell meets the aim" if not misses else f"cells missing the aim: {'; '.join(misses)}"
    )
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
