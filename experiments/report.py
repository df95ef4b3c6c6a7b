"""The uncertainty report: one self-contained HTML file, every number read from the results on disk.

Sections (each present when its results are):

* sweep (``RESULTS/sweep`` or ``RESULTS`` itself): for every swept factor, the RMS error of X and
  Z (rotation, translation) against the factor for every solver, closed form and refined, OpenCV
  on the same draws, with the Cramer-Rao bound ``sqrt(mean trace CRLB)`` drawn in, all other
  factors at their baseline; tables of the median and 95th percentile errors at the baseline
  cell; the efficiency ``MSE / mean trace(CRLB)`` (1 = attains the bound) per solver and cell;
* posterior (``RESULTS/posterior.zarr``): corner plot of the posterior of X for the typical case
  with the truth marked, and its standard deviations next to Laplace's and the bound's;
* dynid (``RESULTS/dynid.zarr``): the identified TX90 base parameters with relative standard
  deviations (and the true values), measured against predicted torques on a held-out log;
* dynid impairment sweep (``RESULTS/dynid_sweep``, or ``RESULTS`` itself for a ``kind = "dynid"``
  sweep): for every swept impairment, the median over trials of the relative error of the base
  parameters, of the predicted torques against the noise-free truth and against the held-out log
  (:mod:`experiments.tasks.dynid`), all other impairments at their baseline; a table of every
  cell with those medians, the failed trials, the efficiency of the estimate against its own
  covariance (median over parameters of ``mean(error^2) / mean(predicted variance)``) and the
  coverage of its 95 % confidence region of the base parameters (``base_chi2``);
* clock sweep (``RESULTS/timing_sweep``): per cell the RMS errors of the time offset and the
  clock drift estimated with X and Z against their Cramer-Rao bound and the tracker's period,
  the coverage of their 95 % intervals, the cross-correlation start's error, and X's rotation
  error against its bound with the clocks estimated and known (:func:`timing_summary`).

Figures are matplotlib (Agg) PNGs embedded as base64.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from experiments.spec import FACTORS, spec_from_dict  # noqa: E402
from experiments.store import SPEC_FILE, open_results  # noqa: E402

__all__ = [
    "write_report",
    "build_report",
    "error_summary",
    "efficiency",
    "dynid_summary",
    "timing_summary",
]

QUANTITIES = {  # variable -> (CRLB variable, label, unit scale, unit)
    "rot_err_X": ("crlb_rot_X", "rotation error of X", np.rad2deg(1.0), "deg"),
    "trans_err_X": ("crlb_trans_X", "translation error of X", 1e3, "mm"),
    "rot_err_Z": ("crlb_rot_Z", "rotation error of Z", np.rad2deg(1.0), "deg"),
    "trans_err_Z": ("crlb_trans_Z", "translation error of Z", 1e3, "mm"),
}
FACTOR_LABELS = {
    "rot_range": ("rotation range", np.rad2deg(1.0), "deg"),
    "noise_scale": ("noise (multiple of the baseline)", 1.0, ""),
    "n_poses": ("number of poses", 1.0, ""),
    "rot_A": ("robot rotation noise", np.rad2deg(1.0), "deg"),
    "trans_A": ("robot translation noise", 1e3, "mm"),
    "rot_B": ("tracker rotation noise", np.rad2deg(1.0), "deg"),
    "trans_B": ("tracker translation noise", 1e3, "mm"),
    "trans_range": ("translation range", 1e3, "mm"),
    "outlier_fraction": ("outlier fraction", 1.0, ""),
}


DYNID_LABELS = {  # dynid factor -> (label, display scale, unit)
    "duration": ("log duration", 1.0, "s"),
    "rate": ("query rate", 1.0, "Hz"),
    "jitter": ("query jitter (std)", 1e3, "ms"),
    "latency": ("position latency", 1e3, "ms"),
    "torque_delay": ("torque delay", 1e3, "ms"),
    "torque_jitter": ("torque jitter (std)", 1e3, "ms"),
    "repeat_prob": ("repeated rows (probability)", 1.0, ""),
    "quantization_q": ("position quantisation step", 1e6, "urad"),
    "quantization_tau": ("torque quantisation step", 1.0, "N m"),
    "noise_q": ("position noise (std)", 1e6, "urad"),
    "noise_tau": ("torque noise (std)", 1.0, "N m"),
}
DYNID_ERRORS = {  # variable -> label
    "param_error": "base parameters |b_hat - b| / |b|",
    "model_error": "torques vs noise-free truth",
    "torque_error": "torques vs held-out log",
}


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _figure(fid: str, title: str, fig, caption: str = "") -> str:
    return (
        f'<figure id="{fid}"><figcaption><b>{html.escape(title)}</b> {html.escape(caption)}'
        f'</figcaption><img alt="{html.escape(title)}" src="data:image/png;base64,{_png(fig)}">'
        "</figure>\n"
    )


def _table(tid: str, title: str, header: list[str], rows: list[list], note: str = "") -> str:
    def cell(v):
        if isinstance(v, float | np.floating):
            return "nan" if not np.isfinite(v) else f"{v:.4g}"
        return html.escape(str(v))

    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return (
        f'<h3>{html.escape(title)}</h3><table id="{tid}"><thead><tr>{h}</tr></thead>'
        f"<tbody>{body}</tbody></table><p class='note'>{html.escape(note)}</p>\n"
    )


def _label(solver: str, stage: str) -> str:
    return solver if stage == "closed_form" else f"{solver} + ML"


def _series(ds: xr.Dataset):
    """``(solver, stage)`` pairs that hold numbers (OpenCV has no refined stage)."""
    out = []
    for s in ds.solver.values:
        for g in ds.stage.values:
            v = ds["rot_err_X"].sel(solver=s, stage=g)
            if bool(np.isfinite(v.values).any()):
                out.append((str(s), str(g)))
    return out


def _cell_descriptions(ds: xr.Dataset, spec) -> list[str]:
    """Per cell, its swept factors that are off the baseline (``"f = v, ..."``) or
    ``"baseline"``."""
    base = spec.baseline_values
    swept = [f for f, _ in spec.sweep]
    out = []
    for c in range(ds.sizes["cell"]):
        moved = [f for f in swept if not np.isclose(ds[f].values[c], float(base[f]))]
        out.append(", ".join(f"{f} = {ds[f].values[c]:.4g}" for f in moved) or "baseline")
    return out


def _baseline_cells(ds: xr.Dataset, spec) -> dict[str, np.ndarray]:
    """For each swept factor, the cells where every other factor is at its baseline, sorted."""
    base = spec.baseline_values
    out = {}
    for f, _ in spec.sweep:
        keep = np.ones(ds.sizes["cell"], bool)
        for g in spec.factors:
            if g != f:
                keep &= np.isclose(ds[g].values, float(base[g]))
        idx = np.flatnonzero(keep)
        out[f] = idx[np.argsort(ds[f].values[idx])]
    return out


def _baseline_cell(ds: xr.Dataset, spec) -> int:
    base = spec.baseline_values
    keep = np.ones(ds.sizes["cell"], bool)
    for g in spec.factors:
        keep &= np.isclose(ds[g].values, float(base[g]))
    return int(np.flatnonzero(keep)[0])


def error_summary(ds: xr.Dataset, cell: int) -> dict:
    """``{(quantity, solver, stage): (median, p95, rms)}`` in report units at ``cell``."""
    out = {}
    for q, (_, _, scale, _) in QUANTITIES.items():
        for s, g in _series(ds):
            v = ds[q].sel(solver=s, stage=g).isel(cell=cell).values * scale
            v = v[np.isfinite(v)]
            if v.size:
                out[(q, s, g)] = (
                    float(np.median(v)),
                    float(np.percentile(v, 95)),
                    float(np.sqrt(np.mean(v**2))),
                )
    return out


def efficiency(ds: xr.Dataset, q: str, solver: str, stage: str) -> np.ndarray:
    """``mean(err^2) / mean(trace CRLB block)`` per cell (1: the bound is attained)."""
    b = QUANTITIES[q][0]
    e = ds[q].sel(solver=solver, stage=stage)
    return ((e**2).mean("trial") / ds[b].mean("trial")).values


def _sweep_section(ds: xr.Dataset, spec) -> str:
    parts = ["<h2>Monte Carlo sweep</h2>"]
    n_trials = int(ds.trial_done.sum())
    parts.append(
        f"<p>{ds.sizes['cell']} cells, {ds.sizes['trial']} trials per cell ({n_trials} trials), "
        f"seed {spec.seed}, design {html.escape(spec.design)}, solvers "
        f"{html.escape(', '.join(map(str, ds.solver.values)))}. Errors are geodesic rotation "
        "and Euclidean translation distances to the truth; the bound is "
        "sqrt(mean over trials of the trace of the CRLB block).</p>"
    )
    has_bound = "crlb_rot_X" in ds
    series = _series(ds)
    cmap = plt.get_cmap("tab10")
    solvers = list(dict.fromkeys(s for s, _ in series))
    colour = {s: cmap(i % 10) for i, s in enumerate(solvers)}
    for f, cells in _baseline_cells(ds, spec).items():
        if len(cells) < 2:
            continue
        name, fscale, funit = FACTOR_LABELS[f]
        x = ds[f].values[cells] * fscale
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        for ax, (q, (b, qlabel, scale, unit)) in zip(axes.ravel(), QUANTITIES.items(), strict=True):
            for s, g in series:
                e = ds[q].sel(solver=s, stage=g).isel(cell=cells).values * scale
                if not np.isfinite(e).any():
                    continue
                rms = np.sqrt(np.nanmean(e**2, axis=1))
                style = "-" if g == "closed_form" else "--"
                style = ":" if s.startswith("opencv_") else style
                ax.plot(x, rms, style, marker="o", ms=3, color=colour[s], label=_label(s, g))
            if has_bound:
                bound = np.sqrt(ds[b].isel(cell=cells).mean("trial").values) * scale
                ax.plot(x, bound, "k-", lw=2.5, label="Cramer-Rao bound")
            ax.set_xlabel(f"{name} ({funit})" if funit else name)
            ax.set_ylabel(f"RMS {qlabel} ({unit})")
            ax.set_yscale("log")
            if f in ("n_poses", "noise_scale", "rot_range"):
                ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.3)
        axes[0, 0].legend(fontsize=6, ncol=2)
        fig.suptitle(f"Error against {name}, other factors at baseline")
        parts.append(
            _figure(
                f"fig-{f}",
                f"Error against {name}",
                fig,
                f"({len(cells)} cells; solid: closed form, dashed: + ML "
                "refinement, dotted: OpenCV, black: bound)",
            )
        )
    c0 = _baseline_cell(ds, spec)
    summ = error_summary(ds, c0)
    rows = []
    for s, g in series:
        row = [_label(s, g)]
        for q in QUANTITIES:
            med, p95, _ = summ.get((q, s, g), (np.nan, np.nan, np.nan))
            row += [med, p95]
        rows.append(row)
    header = ["solver"]
    for _q, (_, lab, _, unit) in QUANTITIES.items():
        header += [f"median {lab} ({unit})", f"p95 {lab} ({unit})"]
    base = spec.baseline_values
    desc = ", ".join(f"{k} = {base[k]:g}" for k in FACTORS)
    parts.append(
        _table(
            "table-errors",
            "Median and 95th percentile errors, baseline cell",
            header,
            rows,
            f"Baseline cell {c0}: {desc}.",
        )
    )
    if has_bound:
        bound_row = ["Cramer-Rao bound (sqrt trace)"]
        for _q, (b, _, scale, _) in QUANTITIES.items():
            bound_row += [float(np.sqrt(ds[b].isel(cell=c0).mean()) * scale), np.nan]
        rows_b = [bound_row]
        parts.append(
            _table(
                "table-bound",
                "Bound at the baseline cell",
                header,
                rows_b,
                "RMS error floor of any unbiased estimator (p95 column empty).",
            )
        )
        rows = []
        for s, g in series:
            rows.append([_label(s, g)] + [float(efficiency(ds, q, s, g)[c0]) for q in QUANTITIES])
        parts.append(
            _table(
                "table-efficiency",
                "Efficiency (mean squared error / trace of the bound), baseline",
                ["solver"] + [QUANTITIES[q][1] for q in QUANTITIES],
                rows,
                "1 means the estimator attains the Cramer-Rao bound; above 1 it is that many times "
                "worse in mean squared error.",
            )
        )
        rows = []
        for c in range(ds.sizes["cell"]):
            cell_desc = ", ".join(f"{f}={ds[f].values[c]:.4g}" for f, _ in spec.sweep)
            rows.append(
                [c, cell_desc] + [float(efficiency(ds, "rot_err_X", s, g)[c]) for s, g in series]
            )
        parts.append(
            _table(
                "table-efficiency-cells",
                "Efficiency of the rotation of X in every cell",
                ["cell", "factors"] + [_label(s, g) for s, g in series],
                rows,
            )
        )
    if "converged" in ds and "refined" in ds.stage.values:
        conv = ds.converged.sel(stage="refined")
        ok = (conv == 1).sum().item()
        tot = (conv >= 0).sum().item()
        parts.append(f"<p id='converged'>Refinement converged in {ok} of {tot} runs.</p>")
    return "\n".join(parts)


def _posterior_section(post: xr.Dataset) -> str:
    import corner

    parts = ["<h2>Posterior of X for a typical case</h2>"]
    cv = json.loads(post.attrs["cell_values"])
    parts.append(
        f"<p>Trial {post.attrs['trial']} of cell {post.attrs['cell']} (the baseline: "
        f"{html.escape(', '.join(f'{k} = {v:g}' for k, v in cv.items()))}), refined from "
        f"{html.escape(post.attrs['init'])}; emcee with {post.attrs['n_walkers']} walkers, "
        f"{post.attrs['n_steps']} steps, acceptance {post.attrs['acceptance_fraction']:.2f}, "
        f"chain long enough: {'no' if post.attrs['chain_too_short'] else 'yes'}.</p>"
    )
    t = post.tangent.values[:, :6]
    scale = np.array([1e3, 1e3, 1e3, np.rad2deg(1e3), np.rad2deg(1e3), np.rad2deg(1e3)])
    labels = ["t_x (mm)", "t_y (mm)", "t_z (mm)", "w_x (mdeg)", "w_y (mdeg)", "w_z (mdeg)"]
    truth = post.truth.values[:6] * scale
    fig = corner.corner(
        t * scale,
        labels=labels,
        truths=truth,
        show_titles=False,
        quantiles=[0.025, 0.5, 0.975],
        plot_datapoints=False,
    )
    parts.append(
        _figure(
            "fig-corner",
            "Corner plot of the posterior of X",
            fig,
            "tangent delta of X_true = X_est exp(delta); truth in blue",
        )
    )
    rows = []
    for i, lab in enumerate(labels):
        rows.append(
            [
                lab,
                float(np.sqrt(post.posterior_covariance.values[i, i]) * scale[i]),
                float(np.sqrt(post.laplace_covariance.values[i, i]) * scale[i]),
                float(np.sqrt(post.crlb.values[i, i]) * scale[i]),
                float(truth[i]),
            ]
        )
    parts.append(
        _table(
            "table-posterior",
            "Standard deviations of X: posterior, Laplace, bound",
            ["component", "posterior std", "Laplace std", "CRLB std", "true delta"],
            rows,
        )
    )
    return "\n".join(parts)


def _dynid_section(dyn: xr.Dataset) -> str:
    parts = ["<h2>TX90 dynamic identification</h2>"]
    imp = json.loads(dyn.attrs["impairments"])
    parts.append(
        "<p>Excitation optimised for the condition number of the base regressor: "
        f"{dyn.attrs['condition_start']:.4g} at the random start, "
        f"{dyn.attrs['condition_optimum']:.4g} optimised (within limits: "
        f"{'yes' if dyn.attrs['within_limits'] else 'no'}). Simulated asynchronous controller "
        f"log of {dyn.attrs['n_samples_log']} rows ({html.escape(json.dumps(imp))}), "
        f"{dyn.attrs['n_samples_identification']} samples after preprocessing, identified by "
        f"{html.escape(dyn.attrs['method'])}.</p>"
    )
    rows = [
        [str(n), float(e), float(r), float(t)]
        for n, e, r, t in zip(
            dyn.parameter.values,
            dyn.estimate.values,
            dyn.relative_std.values,
            dyn.true.values,
            strict=True,
        )
    ]
    parts.append(
        _table(
            "table-dynid-parameters",
            "Identified base parameters",
            ["parameter", "estimate (SI)", "relative std (%)", "true"],
            rows,
        )
    )
    meas, pred = dyn.tau_measured.values, dyn.tau_predicted.values
    t = dyn.t.values
    n = meas.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.6 * n), sharex=True)
    rmse = np.sqrt(np.mean((meas - pred) ** 2, axis=0))
    for j, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, meas[:, j], "k-", lw=0.8, label="measured")
        ax.plot(t, pred[:, j], "r--", lw=0.8, label="predicted")
        ax.set_ylabel(f"{dyn.joint.values[j]}\n(N m)", fontsize=7)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    parts.append(_figure("fig-torques", "Measured against predicted torques (held-out log)", fig))
    rel = float(np.linalg.norm(meas - pred) / np.linalg.norm(meas))
    parts.append(
        _table(
            "table-torque-rmse",
            "Torque prediction error on the held-out log",
            ["joint", "RMSE (N m)"],
            [[str(j), float(r)] for j, r in zip(dyn.joint.values, rmse, strict=True)]
            + [["relative error (all joints)", rel]],
        )
    )
    if "tau_predicted_residual" in dyn:
        parts.append(_residual_table(dyn))
    return "\n".join(parts)


def _residual_table(dyn: xr.Dataset) -> str:
    """The rigid body against the rigid body plus the high-order neural residual on the
    held-out log: relative error, coverage of the 95 % predictive interval, and the guard's
    figures on the identification samples (held-in and blocked cross-validated improvement of
    the whitened squared error; the residual is used only when the latter is positive enough)."""
    meas = dyn.tau_measured.values
    rows = []
    for label, pred, std in (
        ("rigid body", dyn.tau_predicted.values, dyn.tau_std.values),
        ("rigid body + residual", dyn.tau_predicted_residual.values, dyn.tau_std_residual.values),
    ):
        rel = float(np.linalg.norm(meas - pred) / np.linalg.norm(meas))
        cover = float(np.mean(np.abs(meas - pred) <= 1.959964 * std))
        rows.append([label, 100 * rel, 100 * cover])
    used = bool(dyn.attrs["residual_used"])
    model = json.loads(dyn.attrs["residual_model"])
    note = (
        f"<p>High-order neural residual ({html.escape(json.dumps(model))}): on the "
        f"identification samples it improves the squared error by "
        f"{100 * dyn.attrs['residual_held_in_improvement']:.2f} % held in and "
        f"{100 * dyn.attrs['residual_cv_improvement']:.2f} % in blocked cross-validation "
        f"({dyn.attrs['residual_dof']:.0f} effective weights); "
        + (
            "it is used."
            if used
            else "the guard leaves the rigid body alone (the simulated log holds no torque the "
            "rigid body cannot express, so this is the expected outcome), and both rows predict "
            "the same torques."
        )
        + " Predictive intervals assume independent errors; filtered, resampled logs have "
        "correlated ones.</p>"
    )
    return note + _table(
        "table-dynid-residual",
        "Held-out torques: rigid body against rigid body + high-order neural residual",
        ["model", "relative error (%)", "95 % interval coverage (%)"],
        rows,
    )


def dynid_summary(ds: xr.Dataset) -> dict[str, np.ndarray]:
    """Per cell of a dynid sweep: the median over the trials that did not fail of each error of
    :data:`DYNID_ERRORS`, the counts of ``ok`` and ``failed`` trials, ``efficiency``: the
    median over base parameters of ``mean(base_error^2) / mean(base_std^2)`` over those trials
    (1: the WLS covariance predicts the actual spread; above 1: it is optimistic), and
    ``coverage``: the fraction of those trials whose ``base_chi2`` lies within ``chi2_P(0.95)``
    (``P`` base parameters), the coverage of the 95 % confidence region (NaN for results
    without ``base_chi2``)."""
    ok = (ds.failed.values == 0) & ds.trial_done.values
    out = {"ok": ok.sum(1), "failed": ((ds.failed.values == 1) & ds.trial_done.values).sum(1)}
    for v in DYNID_ERRORS:
        x = np.where(ok, ds[v].values, np.nan)
        out[v] = np.array(
            [np.median(r[np.isfinite(r)]) if np.isfinite(r).any() else np.nan for r in x]
        )
    err = np.where(ok[..., None], ds.base_error.values, np.nan)
    std = np.where(ok[..., None], ds.base_std.values, np.nan)
    eff = np.full(ds.sizes["cell"], np.nan)
    for c in range(ds.sizes["cell"]):
        if ok[c].any():
            eff[c] = float(
                np.median(np.nanmean(err[c] ** 2, axis=0) / np.nanmean(std[c] ** 2, axis=0))
            )
    out["efficiency"] = eff
    out["coverage"] = np.full(ds.sizes["cell"], np.nan)
    if "base_chi2" in ds:
        from scipy import stats

        limit = stats.chi2.ppf(0.95, ds.sizes["parameter"])
        chi2 = ds.base_chi2.values
        for c in range(ds.sizes["cell"]):
            x = chi2[c][ok[c] & np.isfinite(chi2[c])]
            if x.size:
                out["coverage"][c] = float(np.mean(x <= limit))
    return out


def _dynid_sweep_section(ds: xr.Dataset, spec) -> str:
    parts = ["<h2>TX90 identification against the sampling impairments</h2>"]
    base = spec.baseline_values
    parts.append(
        f"<p>{ds.sizes['cell']} cells, {ds.sizes['trial']} trials per cell, seed {spec.seed}, "
        f"design {html.escape(spec.design)}; per trial a simulated controller log of "
        f"{base['duration']:g} s of the excitation ({base['harmonics']} harmonics, "
        f"{base['base_frequency']:g} Hz) is preprocessed and identified by weighted least "
        "squares; the errors are relative to the true base parameters of the simulated robot "
        "and to the torques (noise-free along one period; measured on a held-out log). Medians "
        "over the trials whose log preprocessing accepted.</p>"
    )
    summ = dynid_summary(ds)
    colour = {v: plt.get_cmap("tab10")(i) for i, v in enumerate(DYNID_ERRORS)}
    cells = {f: c for f, c in _baseline_cells(ds, spec).items() if len(c) >= 2}
    if cells:
        ncols = min(4, len(cells))  # rows of at most 4 panels
        nrows = -(-len(cells) // ncols)
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(4 * ncols, 3.4 * nrows), squeeze=False, sharey=True
        )
        for ax in axes.ravel()[len(cells) :]:
            ax.set_visible(False)
        for ax, (f, idx) in zip(axes.ravel(), cells.items(), strict=False):
            name, fscale, funit = DYNID_LABELS.get(f, (f, 1.0, ""))
            x = ds[f].values[idx] * fscale
            for v, lab in DYNID_ERRORS.items():
                ax.plot(x, summ[v][idx], "o-", ms=3, color=colour[v], label=lab)
            ax.set_xlabel(f"{name} ({funit})" if funit else name)
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
        for row in axes:
            row[0].set_ylabel("median relative error")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("TX90 identification error against each impairment, others at baseline")
        parts.append(
            _figure(
                "fig-dynid-impairments",
                "Identification error against the sampling impairments",
                fig,
                f"({', '.join(cells)}; medians over trials)",
            )
        )
    swept = [f for f, _ in spec.sweep]
    rows = []
    for c, desc in enumerate(_cell_descriptions(ds, spec)):
        rows.append(
            [c, desc, int(summ["ok"][c]), int(summ["failed"][c])]
            + [float(summ[v][c]) for v in DYNID_ERRORS]
            + [float(summ["efficiency"][c]), 100.0 * float(summ["coverage"][c])]
        )
    desc = ", ".join(f"{k} = {base[k]:g}" for k in swept)
    parts.append(
        _table(
            "table-dynid-impairments",
            "Identification error in every cell",
            ["cell", "impairments (off baseline)", "trials", "failed"]
            + [f"median {lab}" for lab in DYNID_ERRORS.values()]
            + ["efficiency (MSE / predicted variance)", "95 % region coverage (%)"],
            rows,
            f"Baseline: {desc}. Failed: logs that preprocessing or identification refused "
            "(e.g. a gap between fresh rows longer than the low-pass allows). Efficiency: median "
            "over base parameters; 1 means the covariance (identify's default, for residuals "
            "correlated in time: robocal.hac) predicts the actual spread. Coverage: the trials "
            "whose base-parameter error lies in the 95 % confidence region of that covariance "
            "(chi-square with one degree of freedom per base parameter); 95 % when honest.",
        )
    )
    return "\n".join(parts)


def _planning_section(ds: xr.Dataset) -> str:
    """Pose planning on the seed's rig (:mod:`experiments.tasks.planning`): the predicted trace
    of X's covariance for planned, random and star poses, the poses each needs to reach the
    target, and the realised against predicted MSE of the ML estimate on the planned poses."""
    labels = {"planned": "planned (D-optimal, exchange)", "random_median": "random (median)",
              "star17": "17-pose star"}  # fmt: skip
    rows = []
    for k, d in enumerate(ds.design.values):
        need = float(ds.poses_needed.values[k])
        rows.append(
            [
                labels.get(str(d), str(d)),
                float(ds.trace_rotation_deg2.values[k]),
                float(ds.trace_translation_mm2.values[k]),
                "not reached" if need < 0 or not np.isfinite(need) else f"{need:g}",
            ]
        )
    a = ds.attrs
    note = (
        f"<p>{a['n_candidates']} candidate poses ({html.escape(str(a['candidates']))}); "
        f"{a['n_poses']} poses per design; random: median of {a['random_draws']} draws. "
        f"Star poses refused by the rig: {html.escape(a['star_rejected'] or 'none')}. "
        f"On the planned poses, over {a['mc_trials']} Monte Carlo trials of the ML estimate, "
        f"realised / predicted MSE of X is {a['mc_rotation_ratio']:.3f} (rotation) and "
        f"{a['mc_translation_ratio']:.3f} (translation); whitened chi-square per degree of "
        f"freedom {a['mc_whitened']:.3f} ({a['mc_dof']} dof). "
        f"{html.escape(a['target_message'])}</p>"
    )
    return (
        "<h2>Pose planning on the seed's rig</h2>"
        + note
        + _table(
            "table-planning",
            "Predicted covariance of X and poses needed to reach the target",
            ["design", "trace rotation (deg^2)", "trace translation (mm^2)", "poses needed"],
            rows,
        )
    )


def timing_summary(ds: xr.Dataset) -> dict[str, np.ndarray]:
    """Per cell of a clock sweep (:mod:`experiments.tasks.timing`), over the trials that did not
    fail: ``ok``, ``failed``, ``converged`` counts; RMS of the offset's error (s), of its Laplace
    standard deviation and of its bound, and of the cross-correlation start's error; the same
    for the drift (dimensionless); ``coverage_offset`` / ``coverage_drift``: the fraction of
    trials whose error lies within 1.96 Laplace standard deviations; RMS of X's rotation error
    (rad) against the RMS of its bound with the clocks estimated and known; ``period`` (s), the
    tracker's sampling period."""
    ok = (ds.failed.values == 0) & ds.trial_done.values
    out = {
        "ok": ok.sum(1),
        "failed": ((ds.failed.values == 1) & ds.trial_done.values).sum(1),
        "converged": (ok & (ds.converged.values == 1)).sum(1),
    }

    def rms(v):
        x = np.where(ok, ds[v].values, np.nan)
        return np.sqrt(np.nanmean(x**2, axis=1))

    for name in ("offset_error", "offset_std", "offset_bound", "start_offset_error",
                 "drift_error", "drift_std", "drift_bound", "rot_err_X", "rot_bound_X",
                 "rot_bound_X_known"):  # fmt: skip
        out[name] = rms(name) if ok.any() else np.full(ds.sizes["cell"], np.nan)
    for q in ("offset", "drift"):
        inside = np.abs(ds[f"{q}_error"].values) <= 1.959964 * ds[f"{q}_std"].values
        n = np.maximum(ok.sum(1), 1)
        out[f"coverage_{q}"] = np.where(ok.sum(1) > 0, (inside & ok).sum(1) / n, np.nan)
    out["period"] = ds.rate_ratio.values / ds.robot_rate.values
    return out


def _timing_section(ds: xr.Dataset, spec) -> str:
    """The clock sweep: offset and drift errors against their bound and the tracker period,
    coverage of their 95 % intervals, X's error with the clocks estimated and known."""
    base = spec.baseline_values
    summ = timing_summary(ds)
    swept = [f for f, _ in spec.sweep]
    rows = []
    for c, desc in enumerate(_cell_descriptions(ds, spec)):
        rows.append(
            [c, desc, int(summ["ok"][c]), int(summ["failed"][c]), int(summ["converged"][c])]
            + [1e3 * float(summ[k][c]) for k in ("offset_error", "offset_bound")]
            + [100.0 * float(summ["offset_error"][c] / summ["period"][c])]
            + [100.0 * float(summ["coverage_offset"][c])]
            + [1e3 * float(summ["start_offset_error"][c])]
            + [1e6 * float(summ[k][c]) for k in ("drift_error", "drift_bound")]
            + [100.0 * float(summ["coverage_drift"][c])]
            + [1e3 * float(summ[k][c]) for k in ("rot_err_X", "rot_bound_X", "rot_bound_X_known")]
        )
    desc = ", ".join(f"{k} = {base[k]:g}" for k in swept)
    intro = (
        f"<p>{ds.sizes['cell']} cells, {ds.sizes['trial']} trials per cell, seed {spec.seed}; "
        f"per trial two timestamped streams of the rig ({base['duration']:g} s, controller "
        f"{base['robot_rate']:g} Hz, tracker at the controller's rate / rate_ratio with "
        f"{1e3 * base['sensor_jitter']:g} ms of jitter), the tracker's clock ahead by "
        "time_offset and running fast by clock_drift; the time offset and drift are estimated "
        "with X and Z by maximum likelihood (hecal.from_streams(..., time_model='offset+drift'), "
        "started from the cross-correlation of angular speeds).</p>"
    )
    return (
        "<h2>Clock offset and drift between the controller and the tracker</h2>"
        + intro
        + _table(
            "table-timing",
            "Time offset and clock drift estimated with X and Z, in every cell",
            [
                "cell",
                "clocks (off baseline)",
                "trials",
                "failed",
                "converged",
                "offset RMS error (ms)",
                "offset bound (ms)",
                "offset error / tracker period (%)",
                "offset 95 % coverage (%)",
                "cross-correlation RMS error (ms)",
                "drift RMS error (ppm)",
                "drift bound (ppm)",
                "drift 95 % coverage (%)",
                "X rotation RMS error (mrad)",
                "X rotation bound (mrad)",
                "X rotation bound, clocks known (mrad)",
            ],  # fmt: skip
            rows,
            f"Baseline: {desc}. Bounds: RMS over the trials of the Cramer-Rao standard deviation "
            "(for X: sqrt of the trace of its rotation block) at the truth; 'clocks known' is the "
            "bound of X with the offset and drift given, what not knowing the clocks costs. "
            "Coverage: trials whose error lies within 1.96 Laplace standard deviations (95 % "
            "when the reported uncertainty is honest).",
        )
    )


_CSS = (
    "body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;"
    "font-size:12px}td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
    "th{background:#eee}img{max-width:100%}.note{font-size:12px;color:#555}"
)


def build_report(results) -> str:
    """The HTML text of the report of ``results`` (a default-study folder or a sweep folder)."""
    results = Path(results)
    sweep_dir = results / "sweep" if (results / "sweep" / SPEC_FILE).exists() else results
    parts = []
    meta = None
    if (sweep_dir / SPEC_FILE).exists():
        meta = json.loads((sweep_dir / SPEC_FILE).read_text())
        spec = spec_from_dict(meta["spec"])
        ds = open_results(sweep_dir, complete=False)
        if spec.kind == "dynid":
            parts.append(_dynid_sweep_section(ds, spec))
        elif spec.kind == "timing":
            parts.append(_timing_section(ds, spec))
        else:
            parts.append(_sweep_section(ds, spec))
    if (results / "posterior.zarr").exists():
        parts.append(
            _posterior_section(xr.open_zarr(results / "posterior.zarr", consolidated=False).load())
        )
    if (results / "dynid.zarr").exists():
        parts.append(
            _dynid_section(xr.open_zarr(results / "dynid.zarr", consolidated=False).load())
        )
    if (results / "planning.zarr").exists():
        parts.append(
            _planning_section(xr.open_zarr(results / "planning.zarr", consolidated=False).load())
        )
    dyn_dir = results / "dynid_sweep"
    if (dyn_dir / SPEC_FILE).exists():
        dyn_spec = spec_from_dict(json.loads((dyn_dir / SPEC_FILE).read_text())["spec"])
        parts.append(_dynid_sweep_section(open_results(dyn_dir, complete=False), dyn_spec))
    tim_dir = results / "timing_sweep"
    if (tim_dir / SPEC_FILE).exists():
        tim_spec = spec_from_dict(json.loads((tim_dir / SPEC_FILE).read_text())["spec"])
        parts.append(_timing_section(open_results(tim_dir, complete=False), tim_spec))
    if not parts:
        raise ValueError(f"{results} holds no sweep, posterior or dynid results to report.")
    head = "<h1>Uncertainty report</h1>"
    if meta is not None:
        head += (
            f"<p>Specification <code>{html.escape(meta['spec']['name'])}</code> (hash "
            f"{meta['spec_hash']}), git revision {html.escape(meta['git_revision'])}, "
            f"versions {html.escape(json.dumps(meta['versions']))}.</p>"
            f"<details><summary>specification</summary><pre>"
            f"{html.escape(json.dumps(meta['spec'], indent=1))}</pre></details>"
        )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Uncertainty report</title>"
        f"<style>{_CSS}</style></head><body>{head}{''.join(parts)}</body></html>\n"
    )


def write_report(results, out=None) -> Path:
    """Write ``build_report(results)`` to ``out`` (default ``RESULTS/report.html``)."""
    results = Path(results)
    out = Path(out) if out else results / "report.html"
    out.write_text(build_report(results))
    return out
