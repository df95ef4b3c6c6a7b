"""The sweep engine: determinism (chunk size, devices, Dask), resume after kill -9, validation."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from experiments.engine import make_plan, run
from experiments.spec import load_spec, spec_from_dict
from experiments.store import Store, open_results

ROOT = Path(__file__).resolve().parents[2]
CACHE = {}


def _env(tmp_path_factory, **extra):
    """Subprocess environment sharing one persistent JAX compilation cache (compile once)."""
    if "dir" not in CACHE:
        CACHE["dir"] = str(tmp_path_factory.mktemp("jax_cache"))
    return dict(os.environ, JAX_PLATFORMS="cpu", ROBOCAL_JAX_CACHE=CACHE["dir"], **extra)


VARS = ("rot_err_X", "trans_err_X", "rot_err_Z", "trans_err_Z", "converged", "n_outliers")

# One small N, one cheap hecal closed form and two OpenCV peers (the loop on the same draws),
# outliers on: every code path of a trial but refinement and the bound (compile time; the report
# test covers those).
BASE = dict(
    name="engine_test",
    seed=7,
    trials=5,
    chunk_size=4,
    methods=["park"],
    opencv=["park", "shah"],
    baseline=dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=2e-3, n_poses=6, rot_range=0.4),
    sweep=dict(rot_range=[0.2, 0.4], outlier_fraction=[0.0, 0.3]),
)


def _spec(**changes):
    d = json.loads(json.dumps(BASE))
    d.update(changes)
    return spec_from_dict(d)


def _same(a, b):
    for v in VARS:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    for k in ("rot_range", "outlier_fraction", "n_poses"):
        np.testing.assert_array_equal(a[k].values, b[k].values)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "res"
    return run(_spec(), out, progress=False)


def _toml(d) -> str:
    lines = []
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    for k, v in d.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for t, items in tables.items():
        lines.append(f"[{t}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in items.items()]
    return "\n".join(lines) + "\n"


def test_results_are_labelled_and_sane(reference):
    ds = reference
    assert ds.sizes["trial"] == 5 and ds.sizes["cell"] == 3  # one-at-a-time: base + 2
    assert list(ds.solver.values) == ["park", "opencv_park", "opencv_shah"]
    assert bool(ds.trial_done.all())
    assert json.loads(ds.attrs["spec"])["seed"] == 7 and "jax" in json.loads(ds.attrs["versions"])
    assert ds.attrs["git_revision"]
    # Outlier-free cells: errors at the noise level and our Park close to OpenCV's on the same
    # draws; with 30 % outliers, some outliers were drawn.
    clean = ds.outlier_fraction.values == 0
    err = ds.rot_err_X.isel(stage=0).values[clean]
    assert np.all(err < 0.05) and np.all(np.isfinite(err))
    assert np.all(ds.rot_err_Z.sel(solver="park").isnull())  # AX=XB gives no Z
    assert ds.n_outliers.values[~clean].sum() > 0 and ds.n_outliers.values[clean].sum() == 0
    assert np.all(np.isfinite(ds.rot_err_Z.sel(solver="opencv_shah").values))
    # Our Park against OpenCV's Park on the same draws: the ratio of their mean squared rotation
    # errors over the n = 10 outlier-free trials. Each trial's squared error is chi-square-like
    # with d = 3 degrees of freedom (rotation of X), so each mean is sigma^2 chi2(n d) / (n d)
    # (relative standard error sqrt(2 / (n d)) = 0.26); for two estimators of equal MSE with
    # independent errors the ratio is F(n d, n d), and the band is its two-sided 1e-6 quantiles
    # [0.146, 6.85]. Ours uses consecutive motions, OpenCV all pairs: its MSE ratio is ~1.33 here
    # (400 trials per cell, measured), which leaves the failure probability below 1.2e-5 even
    # with independent errors; the errors on the same draws are positively correlated (0.75),
    # which only narrows the ratio's spread.
    n, d = err.shape[0] * err.shape[1], 3
    ratio = np.sum(err[:, :, 0] ** 2) / np.sum(err[:, :, 1] ** 2)
    alpha = 1e-6
    lo, hi = stats.f.ppf(alpha / 2, n * d, n * d), stats.f.ppf(1 - alpha / 2, n * d, n * d)
    assert lo < ratio < hi, (ratio, lo, hi)


def test_chunk_size_and_dask_give_identical_results(reference, tmp_path):
    _same(reference, run(_spec(chunk_size=3), tmp_path / "c3", progress=False))
    from dask.distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        ds = run(_spec(), tmp_path / "dask", scheduler=client, progress=False)
    _same(reference, ds)
    recs = Store(tmp_path / "dask", {}).records()
    assert {r["device"] for r in recs.values()} == {"dask"}


def test_two_devices_give_identical_results(reference, tmp_path, tmp_path_factory):
    out = tmp_path / "dev2"
    code = (
        "import jax; jax.config.update('jax_enable_x64', True)\n"
        "from experiments.engine import use_compilation_cache; use_compilation_cache()\n"
        "assert jax.device_count() == 2, jax.devices()\n"
        "import json, sys; from experiments.spec import spec_from_dict\n"
        "from experiments.engine import run\n"
        f"run(spec_from_dict(json.loads({json.dumps(json.dumps(BASE))})), {str(out)!r}, "
        "progress=False)\n"
    )
    env = _env(tmp_path_factory, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=ROOT, timeout=300)
    _same(reference, open_results(out))
    devices = {r["device"] for r in Store(out, {}).records().values()}
    assert len(devices) == 2, devices  # chunks really went to both devices


def test_resume_after_kill_minus_9(tmp_path, tmp_path_factory):
    d = json.loads(json.dumps(BASE))
    d.update(trials=40, sweep=dict(rot_range=[0.2, 0.4]))  # 80 trials, 20 chunks of 4
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(_toml(d))
    spec = load_spec(spec_file)
    n_chunks = len(make_plan(spec).chunks)
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "experiments",
        "run",
        str(spec_file),
        "--out",
        str(out),
        "--no-progress",
    ]
    env = _env(tmp_path_factory)
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        # generous: the first chunk waits for a compile that can take minutes on a loaded CPU
        deadline = time.time() + 900
        while time.time() < deadline and proc.poll() is None:
            done = out / "done"
            # a complete record, not the temp file it is renamed from
            if done.is_dir() and any(
                p.name.startswith("chunk_") and ".tmp" not in p.name for p in done.iterdir()
            ):
                break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    first = Store(out, {}).records()
    assert 0 < len(first) < n_chunks, f"kill landed after {len(first)} of {n_chunks} chunks"
    with pytest.raises(ValueError, match="unfinished"):
        open_results(out)
    # Restart (the CLI, as a user would): only the missing chunks are computed.
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, timeout=300, capture_output=True)
    second = Store(out, {}).records()
    assert sorted(second) == list(range(n_chunks))  # no chunk lost
    for k, rec in first.items():  # nothing computed twice: old records untouched
        assert second[k] == rec
    first_pids = {r["pid"] for r in first.values()}
    assert {second[k]["pid"] for k in set(second) - set(first)}.isdisjoint(first_pids)
    resumed = open_results(out)
    uninterrupted = run(spec, tmp_path / "straight", progress=False)
    _same(uninterrupted, resumed)


# A tiny dynid sweep: a 4 s excitation period (random start, no design steps), 4 s logs at 200 Hz,
# two noise levels; every code path of a dynid trial (two shapes would only add a compile).
DYNID = dict(
    kind="dynid",
    name="dynid_test",
    seed=3,
    trials=3,
    chunk_size=2,
    baseline=dict(duration=4.0, base_frequency=0.25, optimize_steps=0, rate=200.0),
    sweep=dict(noise_tau=[0.5, 2.0]),
)
DYNID_VARS = (
    "base_error",
    "base_std",
    "param_error",
    "model_error",
    "torque_error",
    "n_samples",
    "failed",
)


def test_dynid_sweep_from_the_command_line_and_chunk_size_independent(tmp_path):
    from experiments.__main__ import main

    spec_file = tmp_path / "dynid.toml"
    spec_file.write_text(_toml(DYNID))
    out = tmp_path / "cli"
    assert main(["run", str(spec_file), "--out", str(out), "--no-progress"]) == 0
    a = open_results(out)
    assert a.sizes["cell"] == 2 and a.sizes["trial"] == 3 and bool(a.trial_done.all())
    assert json.loads(a.attrs["spec"])["kind"] == "dynid"
    assert a.sizes["parameter"] == a.true_value.size and np.all(np.isfinite(a.true_value))
    assert np.all(a.failed.values == 0) and np.all(a.n_samples.values > 300)
    for v in DYNID_VARS[:5]:
        assert np.all(np.isfinite(a[v].values)), v
    assert np.all(a.base_std.values > 0)
    # more torque noise, larger errors (4x the noise: about 4x the error)
    low, high = (a.noise_tau.values == 0.5), (a.noise_tau.values == 2.0)
    for v in ("param_error", "model_error", "torque_error"):
        assert np.median(a[v].values[high]) > 2 * np.median(a[v].values[low]), v
    assert np.median(a.model_error.values[low]) < 0.05
    b = run(spec_from_dict(dict(DYNID, chunk_size=3)), tmp_path / "c3", progress=False)
    for v in DYNID_VARS:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    np.testing.assert_array_equal(a.noise_tau.values, b.noise_tau.values)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(sweep=dict(noise_tua=[0.1])), "unknown dynid factor 'noise_tua'"),
        (dict(baseline=dict(n_poses=10)), "unknown dynid factor 'n_poses'"),
        (dict(sweep=dict(noise_tau=[0.5, -1.0])), r"noise_tau = -1.0 is out of range"),
        (dict(sweep=dict(repeat_prob=[0.95])), r"repeat_prob = 0.95 is out of range"),
        (dict(sweep=dict(harmonics=[3, 5])), "designed once"),
        (dict(sweep=dict(rate=[10.0])), "rate = 10 Hz is too low"),
        (dict(methods=["park"]), "not used by a dynid sweep"),
        (dict(kind="dynamics"), "kind = 'dynamics'"),
    ],
)
def test_dynid_spec_validation_names_the_problem(change, match):
    d = json.loads(json.dumps(DYNID))
    d.update(change)
    with pytest.raises(ValueError, match=match):
        spec_from_dict(d)


def test_other_spec_refused_for_existing_folder(reference, tmp_path):
    out = tmp_path / "r"
    run(_spec(trials=2), out, progress=False, max_chunks=1)
    with pytest.raises(ValueError, match="different specification.*seed"):
        run(_spec(trials=2, seed=8), out, progress=False)
    with pytest.raises(ValueError, match="chunk_size = 4"):
        run(_spec(trials=2, chunk_size=2), out, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a sweep results folder"):
        run(_spec(trials=2), tmp_path / "other", progress=False)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(sweep=dict(rot_nois=[0.1])), "unknown factor 'rot_nois'"),
        (dict(methods=["parc"]), "unknown method 'parc'"),
        (dict(opencv=["magic"]), "unknown OpenCV method 'magic'"),
        (dict(sweep=dict(rot_range=[0.1, 7.0])), r"rot_range = 7.0 is out of range"),
        (dict(baseline=dict(n_poses=2)), "n_poses = 2 is out of range"),
        (dict(sweep=dict(outlier_fraction=[0.9])), "outlier_fraction = 0.9 is out of range"),
        (dict(trials=0), "trials = 0"),
        (dict(chunks=4), "unknown key"),
        (dict(methods=[], opencv=[]), "both empty"),
        (dict(refine=["yes"]), "refine"),
        (dict(dynid_sweep=dict(sweep=dict(jiter=[0.1]))), "dynid_sweep: .*'jiter'"),
        (dict(dynid_sweep=dict(trial=3)), "dynid_sweep: unknown key"),
        (dict(dynid_sweep=dict(baseline=dict(noise_tau=1.0))), "dynid_sweep: unknown key"),
        (dict(timing_sweep=dict(sweep=dict(time_ofset=[0.1]))), "timing_sweep: .*'time_ofset'"),
        (dict(timing_sweep=dict(sweep=dict(clock_drift=[0.01]))), "clock_drift = 0.01 is out"),
        (
            dict(timing_sweep=dict(baseline=dict(rate_ratio=50.0), sweep=dict(time_offset=[0.9]))),
            "beyond the 1 s of robot",
        ),
        (
            dict(timing_sweep=dict(baseline=dict(duration=2.0, rate_ratio=100.0))),
            "tracker samples; lengthen",
        ),
    ],
)
def test_spec_validation_names_the_problem(change, match):
    with pytest.raises(ValueError, match=match):
        _spec(**change)


def test_packaged_default_study_is_valid():
    from experiments.default import DEFAULT_SPEC

    spec = load_spec(DEFAULT_SPEC)
    assert {"rot_range", "noise_scale", "n_poses"} <= dict(spec.sweep).keys()
    assert spec.bound and "refined" in spec.stages
    quick = spec.quick()
    assert quick.trials <= 6 and quick.science_hash() != spec.science_hash()
    # the dynid impairment sweep of the study: its own spec, baseline [dynid], not in the hash
    dyn = spec.dynid_sweep_spec()
    assert dyn.kind == "dynid" and dyn.baseline_values == spec.dynid_values
    assert {"noise_tau", "jitter", "torque_delay", "quantization_tau"} <= dict(dyn.sweep).keys()
    assert spec.replace(dynid_sweep=None).science_hash() == spec.science_hash()
    q = quick.dynid_sweep_spec()
    assert q.trials <= 3 and len(q.cells()) <= len(dyn.cells())
    # the clock sweep: kind timing, the hand-eye noise and ranges, its own clocks; not hashed
    tim = spec.timing_sweep_spec()
    assert (
        tim.kind == "timing"
        and {"time_offset", "clock_drift", "rate_ratio"} <= dict(tim.sweep).keys()
    )
    assert all(tim.baseline_values[k] == spec.baseline_values[k] for k in ("rot_B", "trans_B"))
    assert spec.replace(timing_sweep=None).science_hash() == spec.science_hash()
    qt = quick.timing_sweep_spec()
    assert qt.trials <= 3 and qt.baseline_values["duration"] <= 6.0
    assert max(qt.shape(c)[1] for c in qt.cells()) < max(tim.shape(c)[1] for c in tim.cells())
    ex = load_spec(ROOT / "experiments" / "studies" / "dynid_impairments.toml")
    assert ex.kind == "dynid" and len(ex.cells()) > 10
    exq = ex.quick()
    assert exq.trials <= 3 and exq.baseline_values["duration"] <= 1 / 0.075 + 1e-9


def test_default_compilation_cache_is_per_machine(monkeypatch, tmp_path):
    """The default cache folder is keyed by the CPU's feature set (executables compiled for
    another instruction set load with a warning and can crash). Only the folder is computed:
    turning the cache on in a test worker would make it write every later compilation there
    (JAX initialises the cache once per process)."""
    from robocal.cache import cache_folder, machine_tag

    monkeypatch.delenv("ROBOCAL_JAX_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_folder() == str(tmp_path / ".cache" / "robocal" / "jax" / machine_tag())
    assert len(machine_tag()) == 12 and machine_tag() == machine_tag()
    assert cache_folder(tmp_path / "mine") == str(tmp_path / "mine")
    monkeypatch.setenv("ROBOCAL_JAX_CACHE", str(tmp_path / "env"))
    assert cache_folder() == str(tmp_path / "env")
