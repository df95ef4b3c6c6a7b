"""The default study, --quick: the report has every figure and table, with numbers from disk."""

import base64
import json
import re

import numpy as np
import pytest
import xarray as xr
from scipy import stats

from experiments.report import dynid_summary, efficiency, error_summary
from experiments.store import open_results

FIGURES = (
    "fig-rot_range",
    "fig-noise_scale",
    "fig-n_poses",
    "fig-corner",
    "fig-torques",
    "fig-dynid-impairments",
)
TABLES = (
    "table-errors",
    "table-bound",
    "table-efficiency",
    "table-efficiency-cells",
    "table-posterior",
    "table-dynid-parameters",
    "table-torque-rmse",
    "table-dynid-impairments",
    "table-dynid-residual",
    "table-planning",
    "table-timing",
)


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    from experiments.default import run_default

    out = tmp_path_factory.mktemp("default")
    path = run_default(out=out, quick=True, progress=False)
    if path is None:
        pytest.fail("the default study fell back to the interim closed-form table")
    return out, path.read_text()


def _table(html_text, tid):
    m = re.search(rf'<table id="{tid}">(.*?)</table>', html_text, re.S)
    assert m, f"table {tid} missing"
    rows = re.findall(r"<tr>(.*?)</tr>", m.group(1), re.S)
    return [re.findall(r"<t[dh]>(.*?)</t[dh]>", r) for r in rows]


def test_report_has_every_figure_and_table(quick_study):
    _, text = quick_study
    for fid in FIGURES:
        m = re.search(rf'<figure id="{fid}">.*?src="data:image/png;base64,([^"]+)"', text, re.S)
        assert m, f"figure {fid} missing"
        assert base64.b64decode(m.group(1))[:8] == b"\x89PNG\r\n\x1a\n"
    for tid in TABLES:
        assert len(_table(text, tid)) >= 2, tid
    assert 'src="http' not in text and "<script" not in text  # self-contained


def test_report_numbers_come_from_the_results_on_disk(quick_study):
    out, text = quick_study
    ds = open_results(out / "sweep")
    spec = json.loads(ds.attrs["spec"])
    # The baseline cell of the sweep: median rotation error of X of hecal's Park, and its
    # efficiency, recomputed here from the zarr store, appear in the tables.
    base = {k: v for k, v in spec["baseline"].items()}
    cell = int(
        np.flatnonzero(
            np.isclose(ds.rot_range.values, base["rot_range"])
            & np.isclose(ds.noise_scale.values, base["noise_scale"])
            & (ds.n_poses.values == base["n_poses"])
        )[0]
    )
    med = error_summary(ds, cell)[("rot_err_X", "park", "closed_form")][0]
    rows = {r[0]: r for r in _table(text, "table-errors")[1:]}
    assert float(rows["park"][1]) == pytest.approx(med, rel=1e-3)
    eff = efficiency(ds, "rot_err_X", "park", "refined")[cell]
    rows = {r[0]: r for r in _table(text, "table-efficiency")[1:]}
    assert float(rows["park + ML"][1]) == pytest.approx(eff, rel=1e-3)
    # OpenCV ran on the same draws: its errors are there, finite, at the noise level.
    cv = ds.rot_err_X.sel(solver="opencv_park", stage="closed_form").values
    assert np.all(np.isfinite(cv)) and np.median(cv) < 0.05
    # Refinement near the bound: eff = mean(err^2) / mean(trace CRLB) over the cell's n trials.
    # At the bound each trial's squared rotation error of X is chi-square-like with d = 3
    # degrees of freedom scaled by its CRLB trace t_i (isotropic approximation), so eff is
    # chi2(nu) / nu with the Satterthwaite degrees of freedom nu = d (sum t_i)^2 / sum t_i^2
    # (= n d = 18 for equal traces; relative standard error sqrt(2 / nu) = 0.33). The band is
    # the two-sided 1e-6 quantiles of chi2(nu) / nu, about [0.10, 3.6] at nu = 17.7: a correct
    # ML estimator at the bound falls outside it with probability 1e-6 (seen: 0.59 to 1.03 in
    # the six quick cells, nu 16.9 to 17.8).
    t = ds.crlb_rot_X.isel(cell=cell).values
    nu = 3 * t.sum() ** 2 / np.sum(t**2)
    alpha = 1e-6
    lo, hi = stats.chi2.ppf(alpha / 2, nu) / nu, stats.chi2.ppf(1 - alpha / 2, nu) / nu
    assert lo < eff < hi, (eff, lo, hi, nu)
    dyn = xr.open_zarr(out / "dynid.zarr", consolidated=False).load()
    rows = _table(text, "table-dynid-parameters")[1:]
    assert len(rows) == dyn.sizes["parameter"]
    assert rows[0][0] == str(dyn.parameter.values[0])
    assert float(rows[0][1]) == pytest.approx(float(dyn.estimate.values[0]), rel=1e-3)
    # Rigid body against rigid body + residual, recomputed from the store; the guard's choice
    # decides whether the two predictions differ (not used: the rigid body's, unchanged).
    rows = {r[0]: r for r in _table(text, "table-dynid-residual")[1:]}
    meas = dyn.tau_measured.values
    for label, v in (("rigid body", ""), ("rigid body + residual", "_residual")):
        err = meas - dyn[f"tau_predicted{v}"].values
        assert float(rows[label][1]) == pytest.approx(
            100 * np.linalg.norm(err) / np.linalg.norm(meas), rel=1e-3
        )
        cover = np.mean(np.abs(err) <= 1.959964 * dyn[f"tau_std{v}"].values)
        assert float(rows[label][2]) == pytest.approx(100 * cover, rel=1e-3)
    if not dyn.attrs["residual_used"]:
        np.testing.assert_array_equal(dyn.tau_predicted_residual, dyn.tau_predicted)
    # Pose planning: the table's traces are the store's
    plan = xr.open_zarr(out / "planning.zarr", consolidated=False).load()
    rows = _table(text, "table-planning")[1:]
    assert len(rows) == plan.sizes["design"]
    for r, k in zip(rows, range(plan.sizes["design"]), strict=True):
        assert float(r[1]) == pytest.approx(float(plan.trace_rotation_deg2[k]), rel=1e-3)
        assert float(r[2]) == pytest.approx(float(plan.trace_translation_mm2[k]), rel=1e-3)
    # The dynid impairment sweep: one row per cell, its medians recomputed from its zarr store;
    # more torque noise, larger parameter error.
    dsw = open_results(out / "dynid_sweep")
    summ = dynid_summary(dsw)
    rows = _table(text, "table-dynid-impairments")[1:]
    assert len(rows) == dsw.sizes["cell"]
    for r in rows:
        c = int(r[0])
        assert int(r[2]) == summ["ok"][c] and int(r[3]) == summ["failed"][c]
        assert float(r[4]) == pytest.approx(summ["param_error"][c], rel=1e-3)
        assert float(r[6]) == pytest.approx(summ["torque_error"][c], rel=1e-3)
        assert float(r[7]) == pytest.approx(summ["efficiency"][c], rel=1e-3)
        # coverage of the 95 % region, recounted here from the stored chi-square statistics
        ok = (dsw.failed.values[c] == 0) & dsw.trial_done.values[c]
        chi2 = dsw.base_chi2.values[c][ok]
        inside = np.mean(chi2 <= stats.chi2.ppf(0.95, dsw.sizes["parameter"]))
        assert float(r[8]) == pytest.approx(100 * inside, rel=1e-3)
    assert summ["failed"].sum() == 0
    noise = dsw.noise_tau.values
    assert summ["param_error"][noise.argmax()] > summ["param_error"][noise.argmin()]
    post = xr.open_zarr(out / "posterior.zarr", consolidated=False).load()
    assert post.tangent.shape[1] == 12 and np.all(np.isfinite(post.tangent.values))


def test_timing_section_comes_from_its_store_and_attains_the_bound(quick_study):
    out, text = quick_study
    ds = open_results(out / "timing_sweep")
    rows = _table(text, "table-timing")[1:]
    assert len(rows) == ds.sizes["cell"]
    ok = (ds.failed.values == 0) & ds.trial_done.values
    assert ok.all() and (ds.converged.values == 1).all()
    for r in rows:  # recomputed here from the stored per-trial errors and bounds
        c = int(r[0])
        e, b = ds.offset_error.values[c], ds.offset_bound.values[c]
        assert float(r[5]) == pytest.approx(1e3 * np.sqrt(np.mean(e**2)), rel=1e-3)
        assert float(r[6]) == pytest.approx(1e3 * np.sqrt(np.mean(b**2)), rel=1e-3)
        period = ds.rate_ratio.values[c] / ds.robot_rate.values[c]
        assert float(r[7]) == pytest.approx(100 * np.sqrt(np.mean(e**2)) / period, rel=1e-3)
        inside = np.abs(e) <= 1.959964 * ds.offset_std.values[c]
        assert float(r[8]) == pytest.approx(100 * np.mean(inside), rel=1e-3)
        d = ds.drift_error.values[c]
        assert float(r[10]) == pytest.approx(1e6 * np.sqrt(np.mean(d**2)), rel=1e-3)
    # An efficient estimator: each trial's offset error over its bound is ~N(0, 1) (the bound
    # at the truth; first order in the noise), independent across trials, so the sum of their
    # squares is chi-square with one degree of freedom per trial; an honest reported
    # uncertainty likewise with the Laplace standard deviation. Two-sided 1e-6 quantiles: a
    # correct joint ML with an honest covariance fails each with probability 1e-6.
    for q in ("offset", "drift"):
        n = ds[f"{q}_error"].size
        lo, hi = stats.chi2.ppf(5e-7, n), stats.chi2.ppf(1 - 5e-7, n)
        for sd in ("bound", "std"):
            z2 = np.sum((ds[f"{q}_error"].values / ds[f"{q}_{sd}"].values) ** 2)
            assert lo < z2 < hi, (q, sd, z2, lo, hi, n)
    # not knowing the clocks costs X accuracy: its bound grows when they are estimated
    assert np.all(ds.rot_bound_X.values >= ds.rot_bound_X_known.values * (1 - 1e-9))


def test_report_command_line(quick_study, tmp_path):
    from experiments.__main__ import main

    out, _ = quick_study
    assert main(["report", str(out), "--out", str(tmp_path / "r.html")]) == 0
    assert "fig-corner" in (tmp_path / "r.html").read_text()
    assert main(["report", str(tmp_path / "nothing")]) == 2
