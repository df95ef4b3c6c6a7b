"""The dynid trial of a sweep: simulate a controller log, preprocess it, identify, score.

The excitation is designed once per sweep (:func:`design`: ``dynid.optimize_excitation`` of the
Staubli TX90 for the condition number of its base regressor, from the spec's ``harmonics``,
``base_frequency``, ``optimize_steps`` and seed). One trial of cell ``c``:

1. key = ``fold_in(fold_in(PRNGKey(seed), c), t)``, split into ``(k_id, k_val)``;
2. on the device (jit + vmap over the chunk): two controller logs of the excitation by
   :func:`dynid.data.log.simulate_controller_arrays` with the cell's impairments (a traced
   :class:`dynid.data.log.SamplingModel`): the identification log, ``round(duration rate)`` rows
   from ``t = 0``, and a held-out log, ``round(min(duration, period) rate)`` rows from half a period
   on, with its own draws;
3. on the host (:meth:`DynidTask.finish`, numpy/scipy): ``dynid.preprocess`` of both logs with
   the known ``torque_delay``; the base regressor ``Phi = [W_b, F]`` of the identification
   samples (``dynid.identify``'s, compiled for fixed-size chunks of samples); Gautier's two-step
   weighted least squares (:func:`wls`: OLS, then the rows of joint ``j`` weighted by
   ``1 / sigma_j``, ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals) with the
   covariance of ``dynid.identify(method="wls")``, the HAC one for residuals correlated in time
   (:func:`robocal.hac.hac_covariance`), and the white ``(Phi^T S^-1 Phi)^-1`` beside it;
4. scores against the truth ``beta`` (the simulated robot's own base parameters,
   :func:`true_base`):

   * ``base_error = beta_hat - beta`` and ``base_std = sqrt(diag cov)`` per base parameter (SI),
     the predicted standard deviation: ``mean(base_error^2) / mean(base_std^2)`` over trials is
     the efficiency of the estimate against its own covariance (1: the covariance is honest);
   * ``base_chi2 = base_error^T cov^-1 base_error``: ``chi2(P)`` distributed when the covariance
     is honest, so the fraction of trials with ``base_chi2 <= chi2_P(0.95)`` is the coverage of
     the 95 % confidence region of the base parameters; ``base_std_white``/``base_chi2_white``
     the same for the white covariance;
   * ``param_error = |beta_hat - beta| / |beta|`` (Euclidean norms over the base parameters);
   * ``model_error = |Phi_test beta_hat - tau_test| / |tau_test|``: relative RMS error of the
     predicted torques against the true, noise-free torques of the robot along one period of the
     excitation (100 Hz grid) -- the parameter error weighted by how it matters for torques;
   * ``torque_error``: relative RMS error of the predicted against the measured torques of the
     preprocessed held-out log (what one sees on real data: includes the measurement noise).

   A log that preprocessing or identification refuses (``ValueError``: a gap longer than the
   filter allows, too short, not exciting) gives ``failed = 1`` and NaN scores.

Results do not depend on the chunk size: every per-trial draw comes from the trial's own key and
the host part treats trials one by one.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments.task import (
    Factor,
    SweepSpec,
    Task,
    check_sweep,
    check_value,
    chunk_arguments,
    register,
)

__all__ = [
    "DynidTask",
    "DYNID_FACTORS",
    "EXCITATION_FACTORS",
    "IMPAIRMENTS",
    "design",
    "true_base",
    "wls",
]

# Impairments of the simulated controller log and the excitation: name -> (default, low, high,
# kind); bounds inclusive.
DYNID_FACTORS: dict[str, Factor] = {
    "duration": (20.0, 1.0, 3600.0, "float"),  # s, log length
    "rate": (250.0, 1.0, 10_000.0, "float"),  # Hz, mean query rate
    "jitter": (0.0005, 0.0, 1.0, "float"),  # s, std of the intervals between queries
    "latency": (0.002, 0.0, 1.0, "float"),  # s, age of the reported position
    "torque_delay": (0.004, -1.0, 1.0, "float"),  # s, torque read after the position
    "torque_jitter": (0.001, 0.0, 1.0, "float"),  # s, std of a further random torque offset
    "repeat_prob": (0.05, 0.0, 0.9, "float"),  # probability that a row repeats the previous
    "quantization_q": (1e-5, 0.0, 0.1, "float"),  # rad, position rounding step
    "quantization_tau": (0.01, 0.0, 10.0, "float"),  # N m, torque rounding step
    "noise_q": (1e-5, 0.0, 0.1, "float"),  # rad, std of the position noise
    "noise_tau": (0.5, 0.0, 100.0, "float"),  # N m, std of the torque noise
    "harmonics": (5, 1, 20, "int"),  # Fourier harmonics of the excitation
    "base_frequency": (0.075, 0.01, 10.0, "float"),  # Hz, fundamental of the excitation
    "optimize_steps": (100, 0, 10_000, "int"),  # gradient steps of the excitation design
}
# The excitation of a dynid sweep is designed once (not per cell): these are not swept.
EXCITATION_FACTORS = ("harmonics", "base_frequency", "optimize_steps")
PREPROCESS_CUTOFF = 10.0  # Hz, dynid.preprocess's default low-pass (needs rate > 2 cutoff)
MAX_LOG_ROWS = 2_000_000  # rows of one simulated log (memory of a chunk)

# dynid.data.log.SamplingModel's fields, all of them dynid factors of the spec
IMPAIRMENTS = (
    "rate",
    "jitter",
    "latency",
    "torque_delay",
    "torque_jitter",
    "repeat_prob",
    "quantization_q",
    "quantization_tau",
    "noise_q",
    "noise_tau",
)
# the robot's joint parameter of each friction column of the identification
_FRICTION_OF = {"viscous": "fv", "coulomb": "fc", "offset": "fo"}
_TEST_STEP = 0.01  # s, grid of the noise-free test torques


@functools.lru_cache(maxsize=4)
def design(harmonics: int, base_frequency: float, steps: int, seed: int):
    """``(robot, setup, excitation)``: the TX90, its identification setup and the excitation
    (``dynid.optimize_excitation``, 100 design instants, checked on 2000). Cached: the default
    study's single identification case and its impairment sweep share one design."""
    import dynid

    robot = dynid.models.tx90()
    exc = dynid.optimize_excitation(
        robot,
        n_harmonics=int(harmonics),
        omega_f=2 * np.pi * float(base_frequency),
        steps=int(steps),
        seed=int(seed),
        n_samples=100,
        check_samples=2000,
    )
    return robot, dynid.identification_setup(robot), exc


def true_base(robot, setup) -> np.ndarray:
    """The simulated robot's own base parameters in the order of ``setup.names``.

    Rigid-body part: ``K_rb`` times the model's inertial and armature entries; friction part:
    the model's coefficient of that column (viscous ``fv``, Coulomb ``fc``, offset ``fo``; a
    column the robot does not have, e.g. Stribeck, is 0: the simulated torques hold none of it).
    """
    from dynid.batch import rigid_body_columns

    p = np.asarray(robot.parameters, dtype=float)
    rb = np.asarray(setup.K_rb) @ p[rigid_body_columns(robot.n_joints)]
    by_name = dict(zip(robot.parameter_names, p, strict=True))
    fr = [
        by_name.get(f"{j}.{_FRICTION_OF.get(c, '')}", 0.0)
        for j in robot.joint_names
        for c in setup.friction.columns
    ]
    return np.concatenate([rb, np.asarray(fr, dtype=float)])


def wls(Phi: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gautier's two-step WLS: ``(beta, covariance, white covariance)`` of ``tau = Phi beta``.

    ``Phi (T, n, P)``, ``tau (T, n)``. The estimator of ``dynid.identify(method="wls")``,
    :func:`robocal.lsq.fit_weighted_least_squares`: OLS first; ``sigma_j^2 = |r_j|^2 / (T - P / n)``
    per joint from its residuals; then the rows of joint ``j`` weighted by ``1 / sigma_j``.
    Covariance: ``identify``'s default, :func:`robocal.hac.hac_covariance` (residuals correlated in
    time); white: ``(Phi^T S^-1 Phi)^-1``. Solved by CholeskyQR2 of the column-scaled regressor
    (matrix products, compiled for padded sample counts; no LAPACK QR, whose threads crawl next
    to XLA's on a loaded CPU): rounding-level agreement with the QR of ``dynid.identify``. A
    regressor that does not excite every base parameter (a scaled Gram matrix that is not
    positive definite in float64) raises ``ValueError``.
    """
    from robocal.lsq import fit_weighted_least_squares

    fit = fit_weighted_least_squares(Phi, tau, solver="cholesky_qr2", covariance="hac")
    beta = np.asarray(fit.wls.beta, dtype=np.float64)
    cov = np.asarray(fit.hac.covariance, dtype=np.float64)
    white = np.asarray(fit.wls.covariance, dtype=np.float64)
    if not (np.all(np.isfinite(beta)) and np.all(np.isfinite(cov)) and np.all(np.isfinite(white))):
        raise ValueError(
            "the samples do not excite every base parameter (the column-scaled regressor is "
            "rank deficient in float64)"
        )
    return beta, cov, white


@register
class DynidTask(Task):
    """Dynid sweep task: its factors (:data:`DYNID_FACTORS`); output variables, coordinates,
    chunks. A dynid spec has no keys beyond the common ones."""

    kind = "dynid"
    factor_table = DYNID_FACTORS

    @classmethod
    def validate(cls, spec: SweepSpec) -> None:
        """Impairment factors only, in range; the excitation fixed; usable logs."""
        s = spec
        for table, items in (("baseline", s.baseline), ("sweep", s.sweep)):
            for k, _ in items:
                if k not in DYNID_FACTORS:
                    raise ValueError(
                        f"{table}: unknown dynid factor {k!r}. Known factors: "
                        f"{', '.join(DYNID_FACTORS)}."
                    )
        for k, v in s.baseline:
            check_value("baseline", k, v, DYNID_FACTORS[k])
        for k, values in s.sweep:
            if k in EXCITATION_FACTORS:
                raise ValueError(
                    f"sweep.{k}: the excitation is designed once per dynid sweep; set {k} in "
                    f"[baseline] (swept factors: the impairments, not "
                    f"{', '.join(EXCITATION_FACTORS)})."
                )
            check_sweep(k, values, DYNID_FACTORS)
        for cell in s.cells():
            rate, duration = float(cell["rate"]), float(cell["duration"])
            if rate <= 2 * PREPROCESS_CUTOFF:
                raise ValueError(
                    f"rate = {rate:g} Hz is too low: preprocessing low-passes at "
                    f"{PREPROCESS_CUTOFF:g} Hz and needs a log rate above "
                    f"{2 * PREPROCESS_CUTOFF:g} Hz."
                )
            rows = max(cls.shape(cell))
            if rows > MAX_LOG_ROWS:
                raise ValueError(
                    f"duration = {duration:g} s at rate = {rate:g} Hz gives {rows} log rows per "
                    f"trial, more than {MAX_LOG_ROWS}; shorten the log or lower the rate."
                )

    @classmethod
    def shape(cls, cell: dict[str, Any]) -> tuple[int, int]:
        """The rows of the identification log and of the held-out log,
        ``(round(duration rate), round(min(duration, period) rate))``."""
        rate, duration = float(cell["rate"]), float(cell["duration"])
        period = 1.0 / float(cell["base_frequency"])
        return (int(round(duration * rate)), int(round(min(duration, period) * rate)))

    @classmethod
    def quick(cls, spec: SweepSpec) -> SweepSpec:
        """At most 3 trials, 2 values per factor, logs of at most one excitation period, at
        most 5 design steps."""
        sweep = {k: [v[0], v[-1]] if len(v) > 1 else list(v) for k, v in spec.sweep}
        return spec.replace(
            name=spec.name + "_quick",
            trials=min(spec.trials, 3),
            chunk_size=min(spec.chunk_size, 4),
            sweep=sweep,
            baseline=cls.quick_baseline(dict(spec.baseline), spec.baseline_values),
        )

    @staticmethod
    def quick_baseline(d: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
        """``d`` (a dynid baseline, ``values`` its every factor) with the log at most one
        excitation period long and at most 5 excitation design steps."""
        d["duration"] = min(float(values["duration"]), 1.0 / float(values["base_frequency"]))
        d["optimize_steps"] = min(int(values["optimize_steps"]), 5)
        return d

    def __init__(self, spec: SweepSpec):
        from dynid.batch import identification_regressor

        d = spec.baseline_values
        self.seed = spec.seed
        self.factors = tuple(spec.factors)
        self.robot, self.setup, exc = design(
            int(d["harmonics"]), float(d["base_frequency"]), int(d["optimize_steps"]), spec.seed
        )
        self.trajectory = exc.trajectory
        self.period = 1.0 / float(d["base_frequency"])
        self.true = true_base(self.robot, self.setup)
        self.coords = {"parameter": [str(n) for n in self.setup.names]}
        # a non-index coordinate, written with the results (the report needs the truth)
        self.constant_coords = {"true_value": ("parameter", self.true)}
        t = jnp.arange(0.0, self.period, _TEST_STEP)
        q, qd, qdd = self.trajectory.sample(t)
        self._tau_test = np.asarray(self.robot.inverse_dynamics(q, qd, qdd))
        self._phi_test = np.asarray(identification_regressor(self.setup, q, qd, qdd))
        self._sim = {}

    def variables(self):
        f8, par = np.dtype("float64"), ("parameter",)
        return {
            "base_error": (par, f8, {"units": "SI", "long_name": "estimate - true base parameter"}),
            "base_std": (par, f8, {"units": "SI", "long_name": "predicted standard deviation"}),
            "base_chi2": ((), f8, {"long_name": "base_error^T cov^-1 base_error, chi2(P)"}),
            "base_std_white": (
                par,
                f8,
                {"units": "SI", "long_name": "predicted standard deviation, white residuals"},
            ),
            "base_chi2_white": ((), f8, {"long_name": "base_chi2 with the white covariance"}),
            "param_error": ((), f8, {"long_name": "|beta_hat - beta| / |beta|"}),
            "model_error": (
                (),
                f8,
                {"long_name": "relative RMS error of the torques vs the noise-free truth"},
            ),
            "torque_error": (
                (),
                f8,
                {"long_name": "relative RMS error of the torques vs the held-out log"},
            ),
            "n_samples": ((), np.dtype("int32"), {"long_name": "samples after preprocessing"}),
            "failed": (
                (),
                np.dtype("int8"),
                {"long_name": "1: preprocessing or identification refused the log"},
            ),
        }

    def _simulator(self, shape):
        """The compiled chunk function ``(seed_key, cells, trials, values) -> logs``."""
        if shape in self._sim:
            return self._sim[shape]
        from dynid import SamplingModel
        from dynid.batch import simulate_controller_arrays

        n_id, n_val = shape
        col = {k: self.factors.index(k) for k in IMPAIRMENTS}
        motion, torque = self.trajectory.sample, self.robot.inverse_dynamics
        t_val = 0.5 * self.period

        def one(seed_key, cell, trial, v):
            key = jax.random.fold_in(jax.random.fold_in(seed_key, cell), trial)
            k_id, k_val = jax.random.split(key)
            model = SamplingModel(**{k: v[i] for k, i in col.items()})
            t, q, tau, _ = simulate_controller_arrays(k_id, model, motion, torque, n_id)
            tv, qv, tauv, _ = simulate_controller_arrays(
                k_val, model, motion, torque, n_val, t_start=t_val
            )
            return {"t": t, "q": q, "tau": tau, "t_val": tv, "q_val": qv, "tau_val": tauv}

        fn = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
        self._sim[shape] = fn
        return fn

    def launch(self, cells, trials, values, shape, device=None):
        fn = self._simulator(tuple(shape))
        args = chunk_arguments(self.seed, cells, trials, values, device)
        return fn(*args), np.asarray(values, dtype=np.float64)

    def finish(self, handle) -> dict[str, np.ndarray]:
        logs, values = handle
        logs = {k: np.asarray(v, dtype=np.float64) for k, v in jax.device_get(logs).items()}
        C, P = len(values), len(self.true)
        out = {k: np.full((C, P), np.nan) for k in ("base_error", "base_std", "base_std_white")}
        scalars = ("param_error", "model_error", "torque_error", "base_chi2", "base_chi2_white")
        out.update({k: np.full(C, np.nan) for k in scalars})
        out["n_samples"] = np.zeros(C, np.int32)
        out["failed"] = np.zeros(C, np.int8)
        delay = values[:, self.factors.index("torque_delay")]
        for i in range(C):
            try:
                res = self._identify(logs, i, float(delay[i]))
            except ValueError:  # refused log (gap, too short, not exciting): recorded, not fatal
                out["failed"][i] = 1
                continue
            for k, v in res.items():
                out[k][i] = v
        return out

    def _identify(self, logs, i: int, delay: float) -> dict:
        from dynid import JointLog, preprocess
        from dynid.batch import identification_regressor

        n = self.robot.n_joints
        s = preprocess(
            JointLog(logs["t"][i], logs["q"][i], logs["tau"][i]), torque_delay=delay, n_joints=n
        )
        val = preprocess(
            JointLog(logs["t_val"][i], logs["q_val"][i], logs["tau_val"][i]),
            torque_delay=delay,
            n_joints=n,
        )
        Phi = np.asarray(identification_regressor(self.setup, s.q, s.qd, s.qdd))
        T, _, P = Phi.shape
        if T * n <= P + n:
            raise ValueError(f"{T} samples are too few for {P} base parameters")
        beta, cov, white = wls(Phi, np.asarray(s.tau, dtype=np.float64))
        if not np.all(np.isfinite(beta)):
            raise ValueError("the identification gave non-finite parameters")
        Phi_val = np.asarray(identification_regressor(self.setup, val.q, val.qd, val.qdd))
        tau_val = np.asarray(val.tau)
        err = beta - self.true
        return {
            "base_error": err,
            "base_std": np.sqrt(np.clip(np.diag(cov), 0.0, None)),
            "base_chi2": _chi2(err, cov),
            "base_std_white": np.sqrt(np.clip(np.diag(white), 0.0, None)),
            "base_chi2_white": _chi2(err, white),
            "param_error": np.linalg.norm(err) / np.linalg.norm(self.true),
            "model_error": _rel(self._phi_test @ beta, self._tau_test),
            "torque_error": _rel(Phi_val @ beta, tau_val),
            "n_samples": T,
        }


def _chi2(err, cov) -> float:
    """``err^T cov^-1 err`` (Cholesky; NaN where ``cov`` is not positive definite)."""
    try:
        z = np.linalg.solve(np.linalg.cholesky(cov), err)
    except np.linalg.LinAlgError:
        return float("nan")
    return float(z @ z)


def _rel(pred, ref) -> float:
    return float(np.linalg.norm(pred - ref) / np.linalg.norm(ref))
