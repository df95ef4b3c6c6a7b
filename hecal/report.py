"""A small self-contained HTML uncertainty report of a hand-eye calibration.

The report is one HTML file with no external resources: figures are rendered with matplotlib's
Agg canvas (``matplotlib.figure.Figure``, never pyplot's global state) and embedded as base64
PNG ``<img src="data:image/png;base64,...">``. It shows the estimates, their standard deviations
from the Laplace covariance (and from the posterior when sampled), and a corner plot (``corner``
package) of the tangent perturbation ``delta`` in mm and degrees, ``T = T_est @ exp(delta)``.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["figure_to_base64", "corner_figure", "std_figure", "render_html", "write_report"]

_COMPONENTS = ("x", "y", "z")


def figure_to_base64(fig) -> str:
    """PNG bytes of a matplotlib ``Figure`` (Agg), base64-encoded."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=72, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _to_display_units(tangent: np.ndarray) -> np.ndarray:
    """``(S, 6k)`` tangent samples (m, rad) to (mm, deg) per 6-block."""
    out = np.array(tangent, dtype=np.float64, copy=True)
    for i in range(out.shape[1] // 6):
        out[:, 6 * i : 6 * i + 3] *= 1e3
        out[:, 6 * i + 3 : 6 * i + 6] = np.rad2deg(out[:, 6 * i + 3 : 6 * i + 6])
    return out


def corner_figure(tangent: np.ndarray, name: str = "X", title: str = ""):
    """Corner plot of the 6 tangent components of one transform (mm, deg)."""
    import corner
    from matplotlib.figure import Figure

    data = _to_display_units(tangent)
    labels = [f"d{c} [mm]" for c in _COMPONENTS] + [f"w{c} [deg]" for c in _COMPONENTS]
    labels = [f"{name}: {lab}" for lab in labels]
    fig = Figure(figsize=(9, 9))
    corner.corner(
        data,
        fig=fig,
        labels=labels,
        quantiles=[0.025, 0.5, 0.975],
        show_titles=True,
        title_fmt=".3f",
        plot_datapoints=False,
        label_kwargs={"fontsize": 8},
        title_kwargs={"fontsize": 7},
    )
    if title:
        fig.suptitle(title, y=1.02)
    return fig


def std_figure(std_by_source: Mapping[str, np.ndarray], names: tuple[str, ...]):
    """Bar chart of the standard deviations (mm, deg) of each tangent component, per source."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.2 * 2 * len(names), 3.0))
    axes = fig.subplots(1, 2 * len(names), squeeze=False)[0]
    width = 0.8 / max(len(std_by_source), 1)
    for i, name in enumerate(names):
        for j, (unit, lo) in enumerate((("mm", 0), ("deg", 3))):
            ax = axes[2 * i + j]
            for k, (src, std) in enumerate(std_by_source.items()):
                vals = np.asarray(std)[6 * i + lo : 6 * i + lo + 3]
                vals = vals * 1e3 if unit == "mm" else np.rad2deg(vals)
                ax.bar(np.arange(3) + k * width, vals, width=width, label=src)
            ax.set_xticks(np.arange(3) + 0.5 * width * (len(std_by_source) - 1))
            ax.set_xticklabels([("d" if unit == "mm" else "w") + c for c in _COMPONENTS])
            ax.set_title(f"{name}: std [{unit}]", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _table(header: list[str], rows: list[list], fmt: str = "{:.4f}") -> str:
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return fmt.format(float(v))
        return html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def render_html(result: Mapping, tangent_samples: np.ndarray | None = None) -> str:
    """HTML text of the report of a ``hecal calibrate`` result dict (see ``hecal.cli.commands``).

    ``result`` holds, per transform name in ``result["transforms"]``, a dict with ``matrix``
    (4x4), ``std_translation_mm``, ``std_rotation_deg`` and optionally ``posterior`` (with
    ``std_translation_mm``, ``std_rotation_deg``, ``ci95_translation_mm``, ``ci95_rotation_deg``).
    ``tangent_samples`` ``(S, 6k)``: posterior samples of ``delta`` for the corner plots; without
    them the report has no corner plot and says so.
    """
    names = tuple(result["transforms"])
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        "<title>hecal calibration report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #999;"
        "padding:2px 6px;text-align:right;font-size:13px}img{max-width:100%}</style>",
        "</head><body><h1>hecal calibration report</h1>",
    ]
    meta = [[k, result[k]] for k in ("setup", "method", "n_pairs", "converged") if k in result]
    if "noise" in result:
        meta += [[f"noise {k}", v] for k, v in result["noise"].items()]
    parts.append(_table(["item", "value"], meta))
    parts.append(
        "<p>Conventions: <code>T_a_b</code> maps frame b to frame a; uncertainties are those of "
        "the tangent perturbation <code>delta = (rho, omega)</code> in "
        "<code>T_true = T_est @ exp(delta)</code> (jaxlie order, translation first), "
        "shown in mm and degrees.</p>"
    )
    stds = {"Laplace": []}
    has_post = all("posterior" in result["transforms"][n] for n in names)
    if has_post:
        stds["posterior"] = []
    for name in names:
        tr = result["transforms"][name]
        parts.append(f"<h2>{html.escape(name)} = {html.escape(tr.get('frame', ''))}</h2>")
        M = np.asarray(tr["matrix"])
        parts.append(_table(["", "c0", "c1", "c2", "c3"], [[f"r{i}", *M[i]] for i in range(4)]))
        rows = []
        comps = [f"d{c} [mm]" for c in _COMPONENTS] + [f"w{c} [deg]" for c in _COMPONENTS]
        lap = list(tr["std_translation_mm"]) + list(tr["std_rotation_deg"])
        stds["Laplace"].append(
            np.concatenate([np.asarray(lap[:3]) * 1e-3, np.deg2rad(np.asarray(lap[3:]))])
        )
        header = ["component", "Laplace std"]
        if has_post:
            p = tr["posterior"]
            pst = list(p["std_translation_mm"]) + list(p["std_rotation_deg"])
            lo = list(p["ci95_translation_mm"][0]) + list(p["ci95_rotation_deg"][0])
            hi = list(p["ci95_translation_mm"][1]) + list(p["ci95_rotation_deg"][1])
            stds["posterior"].append(
                np.concatenate([np.asarray(pst[:3]) * 1e-3, np.deg2rad(np.asarray(pst[3:]))])
            )
            header += ["posterior std", "posterior 2.5 %", "posterior 97.5 %"]
            rows = [[comps[i], lap[i], pst[i], lo[i], hi[i]] for i in range(6)]
        else:
            rows = [[comps[i], lap[i]] for i in range(6)]
        parts.append(_table(header, rows))
    fig = std_figure({k: np.concatenate(v) for k, v in stds.items()}, names)
    parts.append(
        f"<h2>Standard deviations</h2><img src='data:image/png;base64,"
        f"{figure_to_base64(fig)}' alt='standard deviations'>"
    )
    if tangent_samples is not None:
        post = result.get("posterior", {})
        parts.append(
            "<h2>Posterior (emcee)</h2>"
            + _table(
                ["item", "value"],
                [
                    [k, post[k]]
                    for k in (
                        "n_samples",
                        "n_walkers",
                        "n_steps",
                        "burn",
                        "acceptance_fraction",
                        "max_autocorr_time",
                        "chain_too_short",
                    )
                    if k in post
                ],
            )
        )
        if post.get("chain_too_short"):
            parts.append(
                "<p><b>Warning:</b> the chain is shorter than 50 autocorrelation times; "
                "increase --posterior.</p>"
            )
        for i, name in enumerate(names):
            fig = corner_figure(tangent_samples[:, 6 * i : 6 * i + 6], name)
            parts.append(
                f"<h3>Corner plot of {html.escape(name)}</h3><img src='data:image/png;base64,"
                f"{figure_to_base64(fig)}' alt='corner plot {html.escape(name)}'>"
            )
    else:
        parts.append("<p>No posterior sampled (run with --posterior N for a corner plot).</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(path, result: Mapping, tangent_samples: np.ndarray | None = None) -> Path:
    """Write :func:`render_html` to ``path``; returns the path."""
    path = Path(path)
    path.write_text(render_html(result, tangent_samples), encoding="utf-8")
    return path
