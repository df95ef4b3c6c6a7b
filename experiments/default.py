"""The default study: what ``python -m experiments default`` runs.

Four parts, each written under ``OUT`` (default ``results/default``) and each resumable:

1. ``OUT/sweep``: the Monte Carlo sweep of ``studies/default.toml`` (every solver, OpenCV on the
   same draws, the Cramer-Rao bound) through :func:`experiments.engine.run`;
2. ``OUT/posterior.zarr``: the emcee posterior of ``(X, Z)`` (``hecal.posterior``) for a typical
   case (trial 0 of the baseline cell of the sweep, the very same draw), refined by hecal.calibrate;
3. ``OUT/dynid.zarr``: the TX90 identification: an excitation optimised for the base regressor's
   condition number (``dynid.optimize_excitation``), a simulated asynchronous, noisy controller
   log of it (``dynid.simulate_controller_log``, impairments from the spec's ``[dynid]`` table),
   ``dynid.preprocess``, ``dynid.identify`` (weighted least squares), its base parameters, their
   relative standard deviations, the true base parameters, and measured against predicted
   torques on a second log of the same trajectory (held out);
4. ``OUT/dynid_sweep``: the impairment sweep of the spec's ``[dynid_sweep]`` (baseline: the
   ``[dynid]`` table) through the same engine (:class:`experiments.tasks.dynid.DynidTask`): how the
   errors of the base parameters and of the predicted torques grow with each impairment, on the
   very excitation of part 3.

5. ``OUT/planning.zarr``: pose planning on the seed's rig (:mod:`experiments.tasks.planning`):
   planned against random and star poses, the poses needed for 0.1 deg / 0.5 mm, realised
   against predicted error over Monte Carlo trials (kept when resumed, like parts 2 and 3).
6. ``OUT/timing_sweep``: the clock sweep of the spec's ``[timing_sweep]``
   (:class:`experiments.tasks.timing.TimingTask`): the time offset and clock drift between the
   controller's and the tracker's streams estimated with X and Z, against their bound, as the
   offset, the drift and the ratio of the two rates vary.

Then ``OUT/report.html`` (:func:`experiments.report.write_report`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import xarray as xr

from experiments.engine import make_plan, run
from experiments.spec import FACTORS, SweepSpec, load_spec

__all__ = ["DEFAULT_SPEC", "run_default", "posterior_case", "dynid_case"]

DEFAULT_SPEC = Path(__file__).resolve().parent / "studies" / "default.toml"


def _done(path: Path, key: str) -> bool:
    if not (path / "zarr.json").exists():
        return False
    try:
        return xr.open_zarr(path, consolidated=False).attrs.get("key") == key
    except (OSError, ValueError, KeyError):
        return False


def _write(ds: xr.Dataset, path: Path, key: str) -> None:
    """Write a small dataset; its ``key`` attribute (the spec hash) is written last."""
    import zarr

    for name, var in ds.variables.items():  # variable-length strings (zarr v3 specifies them)
        if var.dtype.kind == "U":
            ds[name] = var.astype(object)
    ds.attrs["key"] = "incomplete"
    ds.to_zarr(path, mode="w", consolidated=False, zarr_format=3)
    zarr.open_group(str(path), mode="r+").attrs["key"] = key
    ds.attrs["key"] = key


def _typical_draw(spec: SweepSpec):
    """Trial 0 of the baseline cell: the same key and values as in the sweep."""
    import jax
    import jax.numpy as jnp

    from experiments.tasks.handeye import draw

    plan = make_plan(spec)
    base = spec.baseline_values
    cell = next(i for i, c in enumerate(plan.cells) if c == base)
    v = jnp.asarray(plan.table[cell])
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(spec.seed), cell), 0)
    prob, _ = draw(key, v, int(base["n_poses"]))
    return prob, base, cell


def posterior_case(spec: SweepSpec, path, quick: bool = False) -> xr.Dataset:
    """Refine and sample the posterior of the typical case; write it to ``path`` (zarr)."""
    import hecal

    path = Path(path)
    key = spec.science_hash() + ("q" if quick else "")
    if _done(path, key):
        return xr.open_zarr(path, consolidated=False).load()
    prob, base, cell = _typical_draw(spec)
    s = base["noise_scale"]
    noise = hecal.NoiseModel(
        rot_A=s * base["rot_A"],
        trans_A=s * base["trans_A"],
        rot_B=s * base["rot_B"],
        trans_B=s * base["trans_B"],
    )
    # the sweep's draw is the knee rig as measured: T_base_gripper, T_cam_target
    problem = hecal.eye_to_hand(np.asarray(prob.A), np.asarray(prob.B), noise=noise)
    est = hecal.calibrate(problem, method="shah")
    n_samples = 4000 if quick else 40_000
    post = hecal.posterior(
        est, problem, n_samples=n_samples, seed=spec.seed, burn=100 if quick else 300
    )
    truth = post.tangent_of(np.asarray(prob.X), np.asarray(prob.Z))
    true_problem = hecal.eye_to_hand(np.asarray(prob.A_true), np.asarray(prob.B_true), noise=noise)
    bound = np.asarray(hecal.crlb(true_problem, np.asarray(prob.X), np.asarray(prob.Z)))
    comp = [
        "tX_x",
        "tX_y",
        "tX_z",
        "wX_x",
        "wX_y",
        "wX_z",
        "tZ_x",
        "tZ_y",
        "tZ_z",
        "wZ_x",
        "wZ_y",
        "wZ_z",
    ]
    ds = xr.Dataset(
        {
            "tangent": (("sample", "component"), post.tangent),
            "truth": ("component", truth),
            "laplace_covariance": (("component", "component2"), np.asarray(est.covariance)),
            "posterior_covariance": (("component", "component2"), post.covariance),
            "crlb": (("component", "component2"), bound),
            "autocorr_time": ("param", np.asarray(post.autocorr_time, dtype=float)),
        },
        coords={"component": comp, "component2": comp},
        attrs={
            "units": "tangent delta of T_true = T_est exp(delta): m (t*), rad (w*)",
            "cell": cell,
            "trial": 0,
            "cell_values": json.dumps({k: base[k] for k in FACTORS}),
            "acceptance_fraction": float(post.acceptance_fraction),
            "chain_too_short": int(bool(post.chain_too_short)),
            "n_walkers": int(post.n_walkers),
            "n_steps": int(post.n_steps),
            "converged": int(bool(np.asarray(est.converged))),
            "init": "shah",
        },
    )
    _write(ds, path, key)
    return ds


def dynid_case(spec: SweepSpec, path, quick: bool = False) -> xr.Dataset:
    """Identify the TX90 base parameters from a simulated controller log; write to ``path``."""
    import warnings

    import jax
    import jax.numpy as jnp

    # public names: independent of dynid's module layout
    from dynid import (
        HighOrderResidual,
        ResidualNotHelpfulWarning,
        identify,
        preprocess,
        simulate_controller_log,
    )
    from experiments.tasks.dynid import IMPAIRMENTS, design, true_base

    path = Path(path)
    key = spec.science_hash() + ("q" if quick else "")
    if _done(path, key):
        return xr.open_zarr(path, consolidated=False).load()
    d = spec.dynid_values
    # the excitation of the impairment sweep too (cached: designed once per process)
    robot, setup, exc = design(
        int(d["harmonics"]), float(d["base_frequency"]), int(d["optimize_steps"]), spec.seed
    )
    imp = {k: d[k] for k in IMPAIRMENTS}
    period = 1.0 / d["base_frequency"]
    k_id, k_val = jax.random.split(jax.random.PRNGKey(spec.seed))
    log = simulate_controller_log(robot, exc.trajectory, duration=d["duration"], key=k_id, **imp)
    # Held out: another log of the same trajectory, half a period later, new noise.
    val_log = simulate_controller_log(
        robot,
        exc.trajectory,
        duration=min(d["duration"], period),
        key=k_val,
        t_start=0.5 * period,
        **imp,
    )
    samples = preprocess(log, torque_delay=d["torque_delay"])
    val = preprocess(val_log, torque_delay=d["torque_delay"])
    ident = identify(robot, samples, method="wls", setup=setup)
    states = (jnp.asarray(val.q), jnp.asarray(val.qd), jnp.asarray(val.qdd))
    pred = np.asarray(ident.predict(*states))
    # The same samples with the high-order neural residual beside the rigid body: its guard
    # (blocked cross-validation on the identification samples) decides whether it is used; the
    # warning it gives when not is reported in the section, not on the console.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResidualNotHelpfulWarning)
        gray = identify(robot, samples, method="wls", setup=setup, residual=HighOrderResidual())
    fit = gray.residual
    names = [str(n) for n in ident.base_names]
    est = np.asarray(ident.base_parameters)
    true = true_base(robot, ident.setup)
    joints = [str(j) for j in robot.joint_names]
    t_val = np.asarray(getattr(val, "t", np.arange(len(val.q)) / max(d["rate"], 1.0)))
    ds = xr.Dataset(
        {
            "estimate": ("parameter", est),
            "relative_std": ("parameter", np.asarray(ident.relative_std, dtype=float)),
            "true": ("parameter", true),
            "tau_measured": (("time", "joint"), np.asarray(val.tau)),
            "tau_predicted": (("time", "joint"), pred),
            "tau_std": (("time", "joint"), np.asarray(ident.predict_std(*states))),
            "tau_predicted_residual": (("time", "joint"), np.asarray(gray.predict(*states))),
            "tau_std_residual": (("time", "joint"), np.asarray(gray.predict_std(*states))),
            "t": ("time", t_val),
        },
        coords={"parameter": names, "joint": joints},
        attrs={
            "method": "wls",
            "condition_start": float(exc.condition_start),
            "condition_optimum": float(exc.condition_optimum),
            "within_limits": int(bool(exc.within_limits)),
            "n_samples_log": int(len(log.t)),
            "n_samples_identification": int(len(samples.q)),
            "impairments": json.dumps(imp),
            "residual_model": json.dumps(fit.model.to_dict()),
            "residual_used": int(bool(gray.uses_residual)),
            "residual_held_in_improvement": float(fit.held_in_improvement),
            "residual_cv_improvement": float(fit.cv_improvement),
            "residual_dof": float(fit.dof),
        },
    )
    _write(ds, path, key)
    return ds


def _pieces_missing() -> list[str]:
    """Library pieces the full study needs that are not importable (yet)."""
    import importlib

    need = {
        "hecal.batch.solve_axzb": ("hecal.batch", "solve_axzb"),
        "hecal.NoiseModel": ("hecal", "NoiseModel"),
        "hecal.calibrate": ("hecal", "calibrate"),
        "hecal.batch.crlb_arrays": ("hecal.batch", "crlb_arrays"),
        "hecal.posterior": ("hecal", "posterior"),
        "dynid.models.tx90": ("dynid.models", "tx90"),
        "dynid.optimize_excitation": ("dynid", "optimize_excitation"),
        "dynid.simulate_controller_log": ("dynid", "simulate_controller_log"),
        "dynid.preprocess": ("dynid", "preprocess"),
        "dynid.identify": ("dynid", "identify"),
    }
    missing = []
    for label, (module, name) in need.items():
        try:
            if not callable(getattr(importlib.import_module(module), name, None)):
                missing.append(label)
        except ImportError:
            missing.append(label)
    return missing


def _sub_sweep(label: str, spec: SweepSpec | None, path: Path, **kw) -> None:
    """Run a sub-sweep of the study (``None``: the spec has none), saying what and how long."""
    if spec is None:
        return
    print(f"{label}: {len(spec.cells())} cells x {spec.trials} trials -> {path}")
    t0 = time.perf_counter()
    run(spec, path, **kw)
    print(f"      ({time.perf_counter() - t0:.0f} s)")


def run_default(out=None, quick: bool = False, scheduler=None, progress: bool = True) -> Path:
    """Run the default study (see the module docstring); return the report's path."""
    missing = _pieces_missing()
    if missing:
        raise ValueError(
            f"the default study needs {', '.join(missing)}, which this installation lacks; "
            "reinstall the package (make demo) or update it."
        )
    from experiments.report import write_report

    out = Path(out or Path("results") / "default")
    out.mkdir(parents=True, exist_ok=True)
    spec = load_spec(DEFAULT_SPEC)
    if quick:
        spec = spec.quick()
    print(f"[1/7] sweep: {len(spec.cells())} cells x {spec.trials} trials -> {out / 'sweep'}")
    run(spec, out / "sweep", scheduler=scheduler, progress=progress)
    print(f"[2/7] posterior of the typical case -> {out / 'posterior.zarr'}")
    posterior_case(spec, out / "posterior.zarr", quick=quick)
    print(f"[3/7] TX90 identification from a simulated controller log -> {out / 'dynid.zarr'}")
    dynid_case(spec, out / "dynid.zarr", quick=quick)
    sub = dict(scheduler=scheduler, progress=progress)
    _sub_sweep("[4/7] TX90 impairment sweep", spec.dynid_sweep_spec(), out / "dynid_sweep", **sub)
    print(f"[5/7] pose planning on the seed's rig -> {out / 'planning.zarr'}")
    from experiments.tasks.planning import planning_case

    t0 = time.perf_counter()
    key = spec.science_hash() + ("q" if quick else "")
    if _done(out / "planning.zarr", key):  # resumed: the part is not computed again
        ds = xr.open_zarr(out / "planning.zarr", consolidated=False).load()
    else:
        ds = planning_case(None, quick=quick)
        _write(ds, out / "planning.zarr", key)
    tr = ds["trace_rotation_deg2"].values
    print(
        f"      predicted trace of X's rotation covariance, planned / random median / star: "
        f"{tr[0]:.3g} / {tr[1]:.3g} / {tr[2]:.3g} deg^2; realised / predicted MSE "
        f"{ds.attrs['mc_rotation_ratio']:.2f} (rotation), {ds.attrs['mc_translation_ratio']:.2f} "
        f"(translation) over {ds.attrs['mc_trials']} trials ({time.perf_counter() - t0:.0f} s)"
    )
    _sub_sweep(
        "[6/7] clock offset and drift", spec.timing_sweep_spec(), out / "timing_sweep", **sub
    )
    path = write_report(out)
    print(f"[7/7] report -> {path}")
    return path
