"""The clock trial of a sweep: two timestamped pose streams, the joint ML of X, Z and their clocks.

How well are the time offset and the clock drift between the robot controller and the tracker
estimated with the calibration (:mod:`hecal.data.timing`), as the offset, the drift and the ratio of
the two sampling rates vary? One trial of cell ``c``:

1. its streams (host, numpy; :func:`hecal.data.synthetic.sample_streams`, ``"varying"`` motion of
   the knee rig within ``rot_range`` / ``trans_range``): the robot at ``robot_rate`` Hz, the tracker
   at ``robot_rate / rate_ratio`` Hz with ``sensor_jitter`` s of jitter of its instants, over
   ``duration`` s; the tracker's stamps ``t + time_offset + clock_drift (t - t_robot[0])``; the
   cell's noise, right perturbations on ``T_base_gripper`` (``rot_A``, ``trans_A``) and on
   ``T_cam_target`` (``rot_B``, ``trans_B``). The trial's seed is ``SeedSequence([seed, c, t])``'s
   first word, so a trial's data depend on nothing else;
2. the start: the cross-correlation of angular speeds
   (:func:`hecal.data.pairing.estimate_time_offset`, quadratic peak fit, the start of
   :func:`hecal.from_streams`), drift 0, and Shah's closed form of ``A_i X = Z B_i`` on the pairs at
   that start;
3. the joint ML of ``X``, ``Z``, offset and drift (:func:`hecal.ml.refine.refine_time`, time model
   ``"offset+drift"``) with its Laplace covariance;
4. the Cramer-Rao bound of the joint parameters (:func:`hecal.ml.bound.information_factors` with the
   time rates of the noise-free streams at the truth), and of ``(X, Z)`` alone with the clocks
   known (the ``(X, Z)`` block of the same information): what not knowing the clocks costs.

Scores (per trial): ``offset_error`` (s) and ``drift_error`` with their Laplace standard
deviations (``offset_std``, ``drift_std``) and the bound's (``offset_bound``, ``drift_bound``);
``start_offset_error`` (s) of the cross-correlation alone; the rotation (rad) and translation (m)
errors of ``X`` and their bounds (RMS, ``sqrt trace``), clocks estimated and known.
``failed = 1`` where the streams could not be paired (``ValueError`` of
:func:`hecal.data.timing.build_time_model`), with NaN scores.

Results do not depend on the chunk size: every draw comes from the trial's own seed, and a chunk
is padded to its fixed size with copies of its first trial. Every trial's pairs are padded to
the sweep's largest count with zero-weight copies (the closed form, the ML and the bound weight
each pair), so one compiled program serves every tracker rate of a sweep.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments.task import Factor, SweepSpec, Task, check_factors, register

__all__ = ["TimingTask", "TIMING_FACTORS", "TIMING_SCORES"]

# name -> (default, low, high, kind); bounds inclusive; SI units
TIMING_FACTORS: dict[str, Factor] = {
    "time_offset": (0.05, -0.9, 0.9, "float"),  # s, sensor clock minus robot clock
    "clock_drift": (5e-5, -0.005, 0.005, "float"),  # dimensionless (5e-5 = 50 ppm)
    "rate_ratio": (12.5, 1.0, 100.0, "float"),  # robot rate / tracker rate
    "robot_rate": (250.0, 10.0, 2000.0, "float"),  # Hz, controller log
    "sensor_jitter": (0.002, 0.0, 0.05, "float"),  # s, std of the tracker's instants
    "duration": (20.0, 2.0, 600.0, "float"),  # s
    "rot_A": (1e-4, 0.0, 0.1, "float"),  # rad, robot pose noise
    "trans_A": (1e-4, 0.0, 0.1, "float"),  # m
    "rot_B": (2e-3, 1e-6, 0.1, "float"),  # rad, tracker pose noise
    "trans_B": (2.5e-4, 1e-7, 0.1, "float"),  # m
    "rot_range": (0.1745, 0.01, 1.6, "float"),  # rad, amplitude of the motion
    "trans_range": (0.05, 0.001, 1.0, "float"),  # m
}
_MARGIN = 1.0  # s of robot stream beyond each end of the tracker's (sample_streams' margin)

# per-trial scores: name -> long name (units in the name's attrs)
TIMING_SCORES: dict[str, tuple[str, str]] = {
    "offset_error": ("s", "estimated - true time offset"),
    "offset_std": ("s", "Laplace standard deviation of the offset"),
    "offset_bound": ("s", "Cramer-Rao bound of the offset (standard deviation)"),
    "start_offset_error": ("s", "cross-correlation start - true time offset"),
    "drift_error": ("1", "estimated - true clock drift"),
    "drift_std": ("1", "Laplace standard deviation of the drift"),
    "drift_bound": ("1", "Cramer-Rao bound of the drift (standard deviation)"),
    "rot_err_X": ("rad", "rotation error of X, joint estimate"),
    "trans_err_X": ("m", "translation error of X, joint estimate"),
    "rot_bound_X": ("rad", "Cramer-Rao bound of X's rotation error (RMS), clocks estimated"),
    "trans_bound_X": ("m", "Cramer-Rao bound of X's translation error (RMS), clocks estimated"),
    "rot_bound_X_known": ("rad", "Cramer-Rao bound of X's rotation error (RMS), clocks known"),
    "trans_bound_X_known": ("m", "Cramer-Rao bound of X's translation error (RMS), clocks known"),
}


def trial_seed(seed: int, cell: int, trial: int) -> int:
    """The seed of trial ``trial`` of cell ``cell`` (its streams depend on nothing else)."""
    return int(np.random.SeedSequence([seed, cell, trial]).generate_state(1)[0])


@register
class TimingTask(Task):
    """Clock sweep task (module docstring): factors :data:`TIMING_FACTORS`, scores
    :data:`TIMING_SCORES`. A timing spec has no keys beyond the common ones."""

    kind = "timing"
    factor_table = TIMING_FACTORS

    @classmethod
    def validate(cls, spec: SweepSpec) -> None:
        """The factors, known and in range; every cell's tracker slower than its robot stream,
        its offset inside the robot stream's margin, and at least 10 tracker samples."""
        check_factors(spec, TIMING_FACTORS, "timing ")
        for cell in spec.cells():
            rate = float(cell["robot_rate"]) / float(cell["rate_ratio"])
            n_robot, n_sensor = cls.shape(cell)
            if n_sensor < 10:
                raise ValueError(
                    f"duration = {cell['duration']:g} s at a tracker rate of {rate:g} Hz gives "
                    f"{n_sensor} tracker samples; lengthen the streams or raise the rate."
                )
            lag = abs(float(cell["time_offset"])) + abs(float(cell["clock_drift"])) * (
                float(cell["duration"]) + _MARGIN
            )
            if lag > _MARGIN - 1.0 / rate:
                raise ValueError(
                    f"time_offset = {cell['time_offset']:g} s with clock_drift = "
                    f"{cell['clock_drift']:g} moves tracker samples {lag:g} s, beyond the "
                    f"{_MARGIN:g} s of robot stream simulated around them."
                )

    @classmethod
    def shape(cls, cell: dict[str, Any]) -> tuple[int, int]:
        """``(robot samples, tracker samples)`` of a cell's streams."""
        duration, rate = float(cell["duration"]), float(cell["robot_rate"])
        n_robot = len(np.arange(-_MARGIN, duration + _MARGIN, 1.0 / rate))
        return n_robot, int(round(duration * rate / float(cell["rate_ratio"]))) - 1

    @classmethod
    def quick(cls, spec: SweepSpec) -> SweepSpec:
        """At most 3 trials (one chunk), 2 values per factor, streams of at most 6 s."""
        sweep = {k: [v[0], v[-1]] if len(v) > 1 else list(v) for k, v in spec.sweep}
        base = dict(spec.baseline)
        base["duration"] = min(float(spec.baseline_values["duration"]), 6.0)
        if "duration" in sweep:
            sweep["duration"] = sorted({min(float(v), 6.0) for v in sweep["duration"]})
        return spec.replace(
            name=spec.name + "_quick",
            trials=min(spec.trials, 3),
            chunk_size=min(spec.chunk_size, 3),
            sweep=sweep,
            baseline=base,
        )

    # -- computing chunks ---------------------------------------------------------------------
    def __init__(self, spec: SweepSpec):
        self.seed = spec.seed
        self.factors = tuple(spec.factors)
        self.coords = {}
        # every cell's pairs padded to the sweep's largest count (zero weights): cells that
        # differ in the tracker's rate share one compiled program
        self.n_pairs = max(self.shape(c)[1] for c in spec.cells())
        # trials one after another (lax.map), not vmapped: XLA:CPU compiles the vmapped
        # Levenberg-Marquardt loop in 2.5x the time of the single one (90 s against 35 s
        # here), and a vmapped while loop runs as long as its slowest member anyway
        self._chunk = jax.jit(lambda *a: jax.lax.map(lambda x: _one_trial(*x), a))

    def variables(self):
        f8 = np.dtype("float64")
        out = {k: ((), f8, {"units": u, "long_name": n}) for k, (u, n) in TIMING_SCORES.items()}
        out["converged"] = ((), np.dtype("int8"), {"long_name": "1: the joint ML converged"})
        out["failed"] = (
            (),
            np.dtype("int8"),
            {"long_name": "1: the streams could not be paired (ValueError)"},
        )
        return out

    def _trial(self, cell: int, trial: int, v: dict[str, float]):
        """The host part of one trial: its time models (noisy, noise-free) and truth."""
        import hecal
        from hecal.batch import build_time_model, estimate_time_offset, sample_streams

        kw = dict(
            duration=v["duration"],
            robot_rate=v["robot_rate"],
            sensor_rate=v["robot_rate"] / v["rate_ratio"],
            sensor_jitter=v["sensor_jitter"],
            time_offset=v["time_offset"],
            clock_drift=v["clock_drift"],
            rot_range=v["rot_range"],
            trans_range=v["trans_range"],
            margin=_MARGIN,
        )
        noise = {k: v[k] for k in ("rot_A", "trans_A", "rot_B", "trans_B")}
        seed = trial_seed(self.seed, cell, trial)
        s = sample_streams(seed, **kw, **noise)
        s0 = sample_streams(seed, **kw)
        args = (s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor)
        # the start of hecal.from_streams: minus the offset added to the sensor stamps
        start = -estimate_time_offset(*args).offset
        nm = hecal.NoiseModel(**noise)
        model = build_time_model(*args, "offset+drift", start, 0.0, noise=nm)
        truth = build_time_model(
            s0.t_robot, s0.T_base_gripper, s0.t_sensor, s0.T_sensor, "offset+drift",
            s.time_offset, s.clock_drift,
        )  # fmt: skip
        if truth.n != model.n:  # the same samples are paired at the start and at the truth
            raise ValueError("the start pairs other tracker samples than the truth")
        n, pad = model.n, self.n_pairs - model.n
        if pad < 0:
            raise ValueError(f"{n} pairs, more than the {self.n_pairs} the sweep was sized for")
        idx = np.concatenate([np.arange(n), np.zeros(pad, int)])
        w = np.concatenate([np.ones(n), np.zeros(pad)])
        return model.subset(idx), truth.subset(idx), w, s.X, s.Z, nm, start

    def launch(self, cells, trials, values, shape, device=None):
        names = self.factors
        rows = []
        triples = zip(np.asarray(cells), np.asarray(trials), np.asarray(values), strict=True)
        for c, t, val in triples:
            v = {k: float(x) for k, x in zip(names, val, strict=True)}
            try:
                rows.append((self._trial(int(c), int(t), v), v))
            except ValueError:  # streams that cannot be paired: recorded, not fatal
                rows.append(None)
        good = [r for r in rows if r is not None]
        if not good:
            return None, rows
        fill = [r if r is not None else good[0] for r in rows]  # fixed chunk shape
        stack = lambda *xs: jnp.stack(xs)  # noqa: E731
        models = jax.tree.map(stack, *[r[0][0] for r in fill])
        truths = jax.tree.map(stack, *[r[0][1] for r in fill])
        w = jnp.asarray(np.stack([r[0][2] for r in fill]))
        X = jnp.asarray(np.stack([r[0][3] for r in fill]))
        Z = jnp.asarray(np.stack([r[0][4] for r in fill]))
        noise = jax.tree.map(stack, *[r[0][5] for r in fill])
        args = (models, truths, w, X, Z, noise)
        if device is not None:
            args = jax.device_put(args, device)
        return self._chunk(*args), rows

    def finish(self, handle) -> dict[str, np.ndarray]:
        res, rows = handle
        C = len(rows)
        out = {k: np.full(C, np.nan) for k in TIMING_SCORES}
        out["converged"] = np.zeros(C, np.int8)
        out["failed"] = np.asarray([r is None for r in rows], np.int8)
        if res is None:
            return out
        res = {k: np.asarray(x, dtype=np.float64) for k, x in jax.device_get(res).items()}
        for i, row in enumerate(rows):
            if row is None:
                continue
            (*_, start), v = row
            out["start_offset_error"][i] = start - v["time_offset"]
            out["offset_error"][i] = res["offset"][i] - v["time_offset"]
            out["drift_error"][i] = res["drift"][i] - v["clock_drift"]
            for k in ("offset_std", "drift_std", "offset_bound", "drift_bound"):
                out[k][i] = res[k][i]
            for k in ("rot_err_X", "trans_err_X", *(k for k in res if "bound_X" in k)):
                out[k][i] = res[k][i]
            out["converged"][i] = int(res["converged"][i] > 0.5)
        return out


def _one_trial(model, truth, w, X_true, Z_true, noise):
    """The device part of one trial (module docstring, steps 2-4); ``w`` the pairs' 0/1 weights
    (the models are padded to the sweep's largest count with zero-weight copies)."""
    from hecal import batch
    from robocal.lie import rotation_error, translation_error

    setup = "eye_to_hand"
    A, B = model.pairs(setup, model.params(*model.start))
    X0, Z0 = batch.axzb_closed_form(A, B, "shah", weights=w)
    joint = batch.refine_time(model, setup, X0, Z0, noise, w)
    phi = truth.params(*truth.start)
    At, Bt = truth.pairs(setup, phi)  # noise-free streams at the truth
    W = batch.information_factors(At, Bt, X_true, Z_true, noise, truth.rates(setup, phi))
    F = jnp.einsum("n,nki,nkj->ij", w, W, W)
    # phi = (tau, delta D) -> (offset s, drift)
    C = truth.covariance_in_seconds(batch.covariance_from_information(F).covariance)
    # the bound with the clocks known: the (X, Z) block of the information alone
    C_known = batch.covariance_from_information(F[:12, :12]).covariance
    Cj = joint.joint_covariance
    return {
        "offset": joint.time_offset,
        "drift": joint.clock_drift,
        "offset_std": jnp.sqrt(Cj[12, 12]),
        "drift_std": jnp.sqrt(Cj[13, 13]),
        "offset_bound": jnp.sqrt(C[12, 12]),
        "drift_bound": jnp.sqrt(C[13, 13]),
        "rot_err_X": rotation_error(joint.X, X_true),
        "trans_err_X": translation_error(joint.X, X_true),
        "rot_bound_X": jnp.sqrt(jnp.trace(C[3:6, 3:6])),
        "trans_bound_X": jnp.sqrt(jnp.trace(C[:3, :3])),
        "rot_bound_X_known": jnp.sqrt(jnp.trace(C_known[3:6, 3:6])),
        "trans_bound_X_known": jnp.sqrt(jnp.trace(C_known[:3, :3])),
        "converged": jnp.asarray(joint.converged, C.dtype),
    }
