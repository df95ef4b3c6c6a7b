"""Joint logs (time, positions, torques) and a simulator of an industrial controller's log.

An industrial controller such as the Staubli CS8 of the TX90 gives no real-time access: positions
and motor torques are read by asynchronous queries while the robot runs. What comes back is a
table of rows ``(t_k, q_k, tau_k)`` where

* the instants ``t_k`` are irregular (the query loop's period jitters),
* the reported position is the controller's value from ``latency`` seconds before ``t_k``,
* the torque is read by a second query, ``torque_delay`` (+ random ``torque_jitter``) seconds
  after the position,
* some rows repeat the previous one (the controller's buffer had not been refreshed),
* values are quantised (encoder counts, the torque's fixed-point format) and noisy.

:func:`simulate_controller_log` produces such a log from a known trajectory and robot, with each
effect a parameter. Its core, :func:`simulate_controller_arrays`, is pure JAX with a fixed output
length (``n_samples``), so it runs under ``jax.vmap`` over random keys *and* over the impairment
parameters (a :class:`SamplingModel` of arrays) for Monte Carlo studies.

Units are SI throughout (s, rad, N m); readers that take other units say so.

Time is float64 end to end. A controller stamps its rows with its own clock, often Unix time
(``1.7e9`` s), where float32 (JAX's default dtype without x64) resolves 128 s and even an offset
of 16,000 s leaves 1 ms: the rows would merge or move by a fraction of a period, and the
identified parameters with them. So a concrete :class:`JointLog` keeps ``t`` as a float64
numpy array, whatever JAX's default dtype, and :func:`dynid.preprocess` works on
``t - t[0]`` computed in float64 numpy before anything else: a log at an offset gives the
samples, and so the parameters, of the same log started at 0 (exactly when the offset adds no
rounding, i.e. when the times are on a grid that float64 holds at the offset's magnitude).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from dynid.model.transmission import Transmission

__all__ = [
    "JointLog",
    "SamplingModel",
    "simulate_controller_arrays",
    "simulate_controller_log",
    "read_csv",
    "write_csv",
]


def _is_concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


class JointLog(eqx.Module):
    """A joint log: times ``t`` ``(T,)`` (s, non-decreasing), positions ``q`` ``(T, n)`` (rad),
    torques ``tau`` ``(T, n)`` (N m) and optionally the controller's velocities ``qd`` ``(T, n)``
    (rad/s), one row per query.

    Concrete arrays are validated on construction (shapes, finite values, time order) with a
    ``ValueError`` naming the problem (for NaN or inf: the column, as :meth:`to_csv` names it,
    and the first bad row); equal consecutive timestamps are allowed here (a log may hold them;
    :func:`dynid.preprocess` decides what to do with them), decreasing ones are not. A concrete
    ``t`` is kept as a float64 numpy array (module docstring: absolute clock times need it);
    ``q``, ``tau``, ``qd`` are JAX arrays of the default dtype. Inside ``jit``/``vmap``
    (tracers) no check runs and ``t`` stays as given.
    """

    t: Float[Array, " T"]
    q: Float[Array, "T n"]
    tau: Float[Array, "T n"]
    qd: Float[Array, "T n"] | None = None

    def __init__(self, t, q, tau, qd=None):
        concrete = _is_concrete(t, q, tau, qd)
        # float64 numpy for concrete times: jnp.asarray would round them to float32 without x64
        self.t = np.array(t, dtype=np.float64) if concrete else jnp.asarray(t)
        self.q = jnp.asarray(q)
        self.tau = jnp.asarray(tau)
        self.qd = None if qd is None else jnp.asarray(qd)
        if concrete:
            _validate(self)

    @property
    def n_joints(self) -> int:
        return self.q.shape[-1]

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def between(self, t_min: float = -np.inf, t_max: float = np.inf) -> JointLog:
        """The rows with ``t_min <= t < t_max`` (e.g. to hold out the last 30 % of a log)."""
        keep = np.asarray((self.t >= t_min) & (self.t < t_max))
        if keep.sum() < 2:
            raise ValueError(f"no more than one row of the log lies in [{t_min}, {t_max})")
        return JointLog(
            self.t[keep], self.q[keep], self.tau[keep], None if self.qd is None else self.qd[keep]
        )

    def split(self, fraction: float) -> tuple[JointLog, JointLog]:
        """The first ``fraction`` of the log's duration and the rest."""
        if not 0 < fraction < 1:
            raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
        t_split = float(self.t[0] + fraction * (self.t[-1] - self.t[0]))
        return self.between(t_max=t_split), self.between(t_min=t_split)

    # --- readers and writers ---------------------------------------------------------------

    @classmethod
    def from_motor(
        cls,
        t,
        q_motor,
        tau_motor,
        transmission: Transmission,
        *,
        motor_zero,
        qd_motor=None,
    ) -> JointLog:
        """A joint log from a motor-side one (motor angles and motor torques, as a Staubli CS8
        or any drive reports them), through ``transmission`` (:mod:`dynid.model.transmission`):

            q = T^-1 (q_m - motor_zero),   qd = T^-1 qd_m,   tau = T^T tau_m.

        ``q_motor`` ``(T, n)`` (rad at the motor), ``tau_motor`` ``(T, n)`` (N m at the motor),
        ``motor_zero`` ``(n,)`` (rad): the motor angles at which every joint is at zero. It has
        no default on purpose: a wrong zero shifts every joint angle (and, through the coupling,
        the coupled joints' too), so pass the controller's calibration, or ``np.zeros(n)`` when
        the angles are already zeroed. For motor currents instead of torques, scale them by the
        drive gains first (``tau_m = gains * current``).
        """
        if not isinstance(transmission, Transmission):
            raise TypeError(
                "transmission must be a dynid.Transmission (e.g. "
                "dynid.models.tx90(coupled_wrist=True).transmission), got "
                f"{type(transmission).__name__}"
            )
        q_m = np.asarray(q_motor, dtype=np.float64)
        n = transmission.n_motors
        zero = np.asarray(motor_zero, dtype=np.float64).reshape(-1)
        if q_m.ndim != 2 or q_m.shape[1] != n:
            raise ValueError(
                f"q_motor has shape {q_m.shape}, expected (T, {n}): one column per motor of the "
                "transmission"
            )
        if zero.shape != (n,):
            raise ValueError(f"motor_zero has shape {zero.shape}, expected ({n},) (rad)")
        tau_m = np.asarray(tau_motor, dtype=np.float64)
        if tau_m.shape != q_m.shape:
            raise ValueError(f"tau_motor {tau_m.shape} must have the shape of q_motor {q_m.shape}")
        qd = None if qd_motor is None else transmission.joint_motion(qd_motor)
        return cls(t, transmission.joint_motion(q_m - zero), transmission.joint_torque(tau_m), qd)

    def to_motor(self, transmission: Transmission, *, motor_zero) -> tuple[Array, Array]:
        """``(q_m, tau_m)``, the motor angles and torques of this joint log (inverse of
        :meth:`from_motor`; ``motor_zero`` ``(n,)`` rad)."""
        q_m = transmission.motor_motion(self.q) + jnp.asarray(motor_zero, self.q.dtype)
        return q_m, transmission.motor_torque(self.tau)

    @classmethod
    def from_csv(cls, path: str | Path) -> JointLog:
        """Read a CSV written by :meth:`to_csv` (see :func:`read_csv`)."""
        return read_csv(path)

    def to_csv(self, path: str | Path) -> None:
        """Write the log as CSV with named columns (see :func:`write_csv`)."""
        write_csv(self, path)

    @classmethod
    def from_gaz(cls, folder: str | Path) -> JointLog:
        """Read Gaz et al.'s Panda log (``measured_time.txt``, ``measured_positions.txt``,
        ``measured_torques.txt``, ``measured_velocity.txt``: one value per line, sample-major,
        7 joints; s, rad, N m, rad/s)."""
        folder = Path(folder)
        files = {k: folder / f"measured_{k}.txt" for k in ("time", "positions", "torques")}
        for name, f in files.items():
            if not f.is_file():
                raise ValueError(f"{folder} is not a Gaz log folder: {f.name} ({name}) is missing")
        t = np.loadtxt(files["time"])
        T = t.shape[0]

        def matrix(f):
            x = np.loadtxt(f)
            if x.size % T:
                raise ValueError(f"{f.name}: {x.size} values is not a multiple of {T} time stamps")
            return x.reshape(T, -1)

        vel = folder / "measured_velocity.txt"
        qd = matrix(vel) if vel.is_file() else None
        return cls(t, matrix(files["positions"]), matrix(files["torques"]), qd)


def _validate(log: JointLog) -> None:
    t, q, tau, qd = log.t, log.q, log.tau, log.qd
    if t.ndim != 1:
        raise ValueError(f"JointLog: t must be 1-D (T,), got shape {t.shape}")
    T = t.shape[0]
    if q.ndim != 2 or q.shape[0] != T:
        raise ValueError(f"JointLog: q must be (T, n) with T = {T} rows like t, got {q.shape}")
    if tau.shape != q.shape:
        raise ValueError(
            f"JointLog: tau {tau.shape} and q {q.shape} must have the same shape (T, n): one "
            "torque per joint and row (a joint-count mismatch?)"
        )
    if qd is not None and qd.shape != q.shape:
        raise ValueError(f"JointLog: qd {qd.shape} must have the shape of q {q.shape}")
    if T < 2:
        raise ValueError(f"JointLog: need at least 2 rows, got {T}")
    for name, x in (("t", t), ("q", q), ("tau", tau), ("qd", qd)):
        if x is None:
            continue
        x = np.asarray(x)
        bad = ~np.isfinite(x)
        if bad.any():
            rows = np.unique(np.nonzero(bad)[0])
            # the first bad row, and in it the first bad column (row-major order), named as in
            # the CSV header: t, q1..qn, tau1..taun, qd1..qdn
            k, *j = (int(i[0]) for i in np.nonzero(bad))
            column = name if not j else f"{name}{j[0] + 1}"
            value = x[k] if not j else x[k, j[0]]
            raise ValueError(
                f"JointLog: column {column} is {value} at row {k} (NaN or inf in {rows.size} "
                f"row(s) of {name}); drop or repair those rows before building the log"
            )
    dt = np.diff(np.asarray(t))
    if np.any(dt < 0):
        k = int(np.argmax(dt < 0))
        raise ValueError(
            f"JointLog: timestamps decrease at row {k + 1} (t = {float(t[k])} then "
            f"{float(t[k + 1])}); sort the log by time or fix the clock"
        )


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------


def _columns(n: int, with_qd: bool) -> list[str]:
    cols = ["t"] + [f"q{i + 1}" for i in range(n)] + [f"tau{i + 1}" for i in range(n)]
    if with_qd:
        cols += [f"qd{i + 1}" for i in range(n)]
    return cols


def write_csv(log: JointLog, path: str | Path) -> None:
    """CSV with a header ``t, q1..qn, tau1..taun[, qd1..qdn]`` (s, rad, N m, rad/s)."""
    cols = _columns(log.n_joints, log.qd is not None)
    parts = [np.asarray(log.t)[:, None], np.asarray(log.q), np.asarray(log.tau)]
    if log.qd is not None:
        parts.append(np.asarray(log.qd))
    data = np.concatenate(parts, axis=1)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        w.writerows(data.tolist())


def read_csv(path: str | Path) -> JointLog:
    """Read a joint log from CSV with named columns: ``t``, ``q1..qn``, ``tau1..taun`` and
    optionally ``qd1..qdn`` (any column order; SI units: s, rad, N m, rad/s)."""
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty file") from None
        rows = [r for r in reader if r]
    if "t" not in header:
        raise ValueError(f"{path}: no 't' column in the header {header}; expected t, q1.., tau1..")
    n = 0
    while f"q{n + 1}" in header:
        n += 1
    if n == 0:
        raise ValueError(f"{path}: no position columns q1, q2, ... in the header {header}")
    missing = [c for c in _columns(n, False) if c not in header]
    if missing:
        raise ValueError(
            f"{path}: {n} position columns but missing {missing} (joint-count mismatch?)"
        )
    try:
        data = np.array([[float(x) for x in r] for r in rows])
    except ValueError as e:
        raise ValueError(f"{path}: non-numeric value ({e})") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise ValueError(f"{path}: rows do not all have the {len(header)} columns of the header")
    idx = {c: i for i, c in enumerate(header)}
    col = lambda names: data[:, [idx[c] for c in names]]  # noqa: E731
    qd = None
    if f"qd{1}" in idx:
        qd = col([f"qd{i + 1}" for i in range(n)])
    return JointLog(
        data[:, idx["t"]],
        col([f"q{i + 1}" for i in range(n)]),
        col([f"tau{i + 1}" for i in range(n)]),
        qd,
    )


# ------------------------------------------------------------------------------------------
# Simulator of the controller's log
# ------------------------------------------------------------------------------------------


class SamplingModel(NamedTuple):
    """Impairments of the controller's log; every field is a scalar (or an array when vmapped).

    - ``rate`` (Hz): mean query rate; ``jitter`` (s): standard deviation of the intervals between
      queries, which are log-normal with mean ``1 / rate`` (always positive, so times increase).
    - ``latency`` (s): the reported position is the one from ``latency`` before the time stamp.
    - ``torque_delay`` (s): the torque is read that much after the position (``> 0``: later);
      ``torque_jitter`` (s): standard deviation of a further random offset, per row.
    - ``repeat_prob``: probability that a row repeats the previous row's values (stale buffer).
    - ``quantization_q`` (rad), ``quantization_tau`` (N m): steps of the values' rounding
      (``0``: none). ``noise_q`` (rad), ``noise_tau`` (N m): standard deviations of white Gaussian
      noise added before rounding.
    """

    rate: float | Array = 1000.0
    jitter: float | Array = 0.0
    latency: float | Array = 0.0
    torque_delay: float | Array = 0.0
    torque_jitter: float | Array = 0.0
    repeat_prob: float | Array = 0.0
    quantization_q: float | Array = 0.0
    quantization_tau: float | Array = 0.0
    noise_q: float | Array = 0.0
    noise_tau: float | Array = 0.0


def _intervals(key, n, rate, jitter, dtype):
    """Log-normal intervals with mean ``1/rate`` and standard deviation ``jitter``."""
    mean = 1.0 / rate
    sigma2 = jnp.log1p((jitter * rate) ** 2)
    z = jax.random.normal(key, (n,), dtype)
    return mean * jnp.exp(jnp.sqrt(sigma2) * z - 0.5 * sigma2)


def _quantize(x, step):
    safe = jnp.where(step > 0, step, 1.0)
    return jnp.where(step > 0, jnp.round(x / safe) * safe, x)


def simulate_controller_arrays(
    key: PRNGKeyArray,
    model: SamplingModel,
    motion,
    torque,
    n_samples: int,
    t_start: float | Array = 0.0,
    dtype=None,
):
    """Pure-array core of :func:`simulate_controller_log`: ``(t, q, tau, info)``.

    ``motion(t) -> (q, qd, qdd)`` gives the true motion at times ``(N,)`` as ``(N, n)`` arrays,
    ``torque(q, qd, qdd) -> (N, n)`` the true joint torques. ``n_samples`` is static (the output
    length); everything in ``model`` and ``key`` may be traced, so ``jax.vmap`` over keys and
    over a batched ``SamplingModel`` works. ``info`` holds the truth: the instants at which the
    logged position and torque were really taken (``t_q``, ``t_tau``) and the fresh-row mask.
    """
    dtype = dtype or jnp.asarray(t_start * 1.0).dtype
    k_dt, k_tj, k_rep, k_nq, k_nt = jax.random.split(key, 5)
    model = SamplingModel(*(jnp.asarray(x, dtype) for x in model))
    dts = _intervals(k_dt, n_samples, model.rate, model.jitter, dtype)
    t = t_start + jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(dts[:-1])])
    t_q = t - model.latency
    t_tau = (
        t_q
        + model.torque_delay
        + model.torque_jitter * jax.random.normal(k_tj, (n_samples,), dtype)
    )
    q_true, _, _ = motion(t_q)
    tau_true = torque(*motion(t_tau))
    n = q_true.shape[-1]
    q = q_true + model.noise_q * jax.random.normal(k_nq, (n_samples, n), dtype)
    tau = tau_true + model.noise_tau * jax.random.normal(k_nt, (n_samples, n), dtype)
    q = _quantize(q, model.quantization_q)
    tau = _quantize(tau, model.quantization_tau)
    # A repeated row copies the last fresh row (runs of repeats copy the same one); row 0 is fresh.
    fresh = jax.random.uniform(k_rep, (n_samples,), dtype) >= model.repeat_prob
    fresh = fresh.at[0].set(True)
    source = jax.lax.cummax(jnp.where(fresh, jnp.arange(n_samples), 0))
    info = {"t_q": t_q[source], "t_tau": t_tau[source], "fresh": fresh}
    return t, q[source], tau[source], info


def _trajectory_motion(trajectory):
    if hasattr(trajectory, "sample"):
        return trajectory.sample
    if callable(trajectory):
        return trajectory
    raise TypeError(
        "trajectory must have .sample(t) -> (q, qd, qdd) (e.g. a dynid.FourierTrajectory) or be "
        "such a callable"
    )


def simulate_controller_log(
    robot,
    trajectory,
    duration: float = 10.0,
    rate: float = 250.0,
    jitter: float = 0.0,
    torque_delay: float = 0.0,
    latency: float = 0.0,
    repeat_prob: float = 0.0,
    quantization_q: float = 0.0,
    quantization_tau: float = 0.0,
    noise_q: float = 0.0,
    noise_tau: float = 0.0,
    torque_jitter: float = 0.0,
    key: PRNGKeyArray | None = None,
    t_start: float = 0.0,
) -> JointLog:
    """Simulate an industrial controller's log of ``robot`` following ``trajectory``.

    ``duration`` (s) and ``rate`` (Hz) fix the number of rows, ``round(duration * rate)``;
    the impairments are those of :class:`SamplingModel` (all default to none, so the default log
    is exact samples at ``rate``). Torques are ``robot.inverse_dynamics(q, qd, qdd)`` at the
    instants the torque was read. ``key`` defaults to ``jax.random.PRNGKey(0)``.

    For Monte Carlo, vmap :func:`simulate_controller_arrays` instead (same model, arrays only).
    """
    if duration <= 0 or rate <= 0:
        raise ValueError(f"duration and rate must be positive, got {duration}, {rate}")
    n_samples = int(round(duration * rate))
    if n_samples < 2:
        raise ValueError(f"duration * rate = {duration * rate} gives fewer than 2 samples")
    for name, v in dict(
        jitter=jitter, repeat_prob=repeat_prob, quantization_q=quantization_q,
        quantization_tau=quantization_tau, noise_q=noise_q, noise_tau=noise_tau,
        torque_jitter=torque_jitter,
    ).items():  # fmt: skip
        if v < 0:
            raise ValueError(f"{name} must be >= 0, got {v}")
    if repeat_prob >= 1:
        raise ValueError(f"repeat_prob must be < 1, got {repeat_prob}")
    n_traj = getattr(trajectory, "n_joints", None)
    if n_traj is not None and n_traj != robot.n_joints:
        raise ValueError(
            f"the trajectory has {n_traj} joints but the robot {robot.n_joints}: design it for "
            "this robot (e.g. dynid.optimize_excitation(robot))"
        )
    model = SamplingModel(
        rate, jitter, latency, torque_delay, torque_jitter, repeat_prob,
        quantization_q, quantization_tau, noise_q, noise_tau,
    )  # fmt: skip
    key = jax.random.PRNGKey(0) if key is None else key
    dtype = jnp.asarray(0.0).dtype
    # arrays, not Python floats: one compilation serves every parameter value
    model = SamplingModel(*(jnp.asarray(x, dtype) for x in model))
    t, q, tau, _ = _simulate_jit(
        key, model, robot, trajectory, n_samples, jnp.asarray(t_start, dtype)
    )
    return JointLog(t, q, tau)


@eqx.filter_jit
def _simulate_jit(key, model, robot, trajectory, n_samples, t_start):
    motion = _trajectory_motion(trajectory)
    return simulate_controller_arrays(
        key, model, motion, robot.inverse_dynamics, n_samples, t_start
    )
