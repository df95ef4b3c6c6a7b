"""Excitation trajectories: finite Fourier series per joint (Swevers et al.), and their design by
gradient descent through the base regressor.

Convention (Swevers, Ganseman, Tukel, De Schutter and Van Brussel, "Optimal robot excitation and
identification", IEEE T-RA 13(5), 1997; the same one Gaz et al. use for the Panda, RA-L 2019,
supplementary material section II): joint ``i`` follows, with ``w = omega_f`` and ``tau = t - t0``,

    q_i(t)   = q0_i + sum_l [ a_il / (w l) sin(w l tau) - b_il / (w l) cos(w l tau) ]
    qd_i(t)  =        sum_l [ a_il cos(w l tau) + b_il sin(w l tau) ]
    qdd_i(t) =        sum_l [ -a_il w l sin(w l tau) + b_il w l cos(w l tau) ]

so ``a`` and ``b`` are *velocity* amplitudes (rad/s), ``l = 1..H``, and the motion is periodic with
period ``2 pi / w``. Note that ``q(t0) = q0 - sum_l b_il / (w l)``: ``q0`` is the offset of the
series, not the position at ``t0``.

Gaz et al.'s files (``gen_params.txt``, 14 x 5 for the Panda) hold ``a`` in rows 0-6 and ``b`` in
rows 7-13 (one row per joint, one column per harmonic). ``gen_q0.txt`` is the position at the start
of the *log*, not the offset above: their trajectory ramps the velocity up with a ``1 - cos``
profile over the first 0.5 s, runs the series with ``tau = t - 0.5`` and ramps down over the last
0.5 s; :func:`load_gaz_trajectory` converts (offset ``q0 + T A / 4 - B`` with ``A = sum_l a_il``,
``B = -sum_l b_il / (w l)`` and ``T = 1`` s the ramp length), checked against the measured
positions in ``tests/dynid/test_dynid_excitation.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from dynid.model.base import base_parameters

__all__ = [
    "fourier_trajectory",
    "FourierTrajectory",
    "load_gaz_trajectory",
    "Limits",
    "ExcitationResult",
    "excitation_criterion",
    "limit_violation",
    "optimize_excitation",
]


def fourier_trajectory(
    a: Float[Array, "n H"],
    b: Float[Array, "n H"],
    q0: Float[Array, " n"],
    omega_f: float | Float[Array, ""],
    t: Float[Array, " T"],
    t0: float | Float[Array, ""] = 0.0,
) -> tuple[Float[Array, "T n"], Float[Array, "T n"], Float[Array, "T n"]]:
    """Positions, velocities and accelerations of the finite Fourier series at times ``t``.

    See the module docstring for the formula. Pure JAX: differentiable in every argument and
    batched over ``t`` (returns ``(T, n)`` arrays; a scalar ``t`` gives ``(n,)``).
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    q0 = jnp.asarray(q0)
    t = jnp.asarray(t)
    dtype = jnp.result_type(a, b, q0, t)
    w = jnp.asarray(omega_f, dtype)
    harmonics = jnp.arange(1, a.shape[-1] + 1, dtype=dtype)
    wl = w * harmonics  # (H,)
    phase = (t - t0)[..., None] * wl  # (..., H)
    s, c = jnp.sin(phase), jnp.cos(phase)
    q = q0 + (s / wl) @ a.T - (c / wl) @ b.T
    qd = c @ a.T + s @ b.T
    qdd = (-s * wl) @ a.T + (c * wl) @ b.T
    return q, qd, qdd


class FourierTrajectory(eqx.Module):
    """A finite Fourier series per joint: ``a``, ``b`` (velocity amplitudes, ``(n, H)``), the
    offsets ``q0`` (``(n,)``), the fundamental ``omega_f`` (rad/s) and a time origin ``t0`` (s).

    A pytree: ``jax.grad`` with respect to the coefficients and ``jax.vmap`` over a batch of
    trajectories work directly.
    """

    a: Float[Array, "n H"]
    b: Float[Array, "n H"]
    q0: Float[Array, " n"]
    omega_f: Float[Array, ""]
    t0: Float[Array, ""]

    def __init__(self, a, b, q0, omega_f, t0=0.0):
        a = jnp.asarray(a)
        self.a = a
        self.b = jnp.asarray(b, a.dtype)
        self.q0 = jnp.asarray(q0, a.dtype)
        self.omega_f = jnp.asarray(omega_f, a.dtype)
        self.t0 = jnp.asarray(t0, a.dtype)
        if not isinstance(a, jax.core.Tracer) and a.ndim == 2:
            if self.b.shape != a.shape or self.q0.shape != a.shape[:1]:
                raise ValueError(
                    f"FourierTrajectory: a {a.shape}, b {self.b.shape} must both be (n, H) and "
                    f"q0 {self.q0.shape} must be (n,)"
                )

    @property
    def n_joints(self) -> int:
        return self.a.shape[-2]

    @property
    def n_harmonics(self) -> int:
        return self.a.shape[-1]

    @property
    def period(self) -> Float[Array, ""]:
        """``2 pi / omega_f`` (s)."""
        return 2 * jnp.pi / self.omega_f

    def sample(self, t: Float[Array, " T"]):
        """``(q, qd, qdd)`` at times ``t``, each ``(T, n)``."""
        return fourier_trajectory(self.a, self.b, self.q0, self.omega_f, t, self.t0)

    def grid(self, n_samples: int) -> Float[Array, " N"]:
        """``n_samples`` equally spaced instants over one period, ``[t0, t0 + period)``."""
        return self.t0 + self.period * jnp.arange(n_samples, dtype=self.a.dtype) / n_samples


def load_gaz_trajectory(folder: str | Path) -> FourierTrajectory:
    """The central (Fourier) phase of Gaz et al.'s Panda excitation, from ``gen_params.txt`` and
    ``gen_q0.txt`` in ``folder``, in the time base of ``measured_time.txt``.

    Their generator (``AutomaticExcTrjGen.m``): ``w = 0.15 pi``, 5 harmonics, a 1 s ``1 - cos``
    velocity ramp split over the first and last 0.5 s, the series running from ``t0 = 0.5`` s
    with ``a`` in rows 0-6 and ``b`` in rows 7-13 of ``gen_params.txt``. ``gen_q0.txt`` is the
    position at ``t = 0``; the series offset follows from integrating the ramp (module
    docstring). The measured positions lag this command by the robot's tracking delay (about
    17 ms in trajectory 1).
    """
    folder = Path(folder)
    params = np.loadtxt(folder / "gen_params.txt")
    q_start = np.loadtxt(folder / "gen_q0.txt")
    n = q_start.shape[0]
    if params.shape[0] != 2 * n:
        raise ValueError(
            f"gen_params.txt has {params.shape[0]} rows; expected 2 x {n} (a then b per joint)"
        )
    a, b = params[:n], params[n:]
    omega_f, ramp, t0 = 0.15 * np.pi, 1.0, 0.5
    harmonics = np.arange(1, a.shape[1] + 1)
    A = a.sum(axis=1)
    B = -(b / (omega_f * harmonics)).sum(axis=1)
    q0 = q_start + ramp * A / 4 - B
    return FourierTrajectory(a, b, q0, omega_f, t0)


# ------------------------------------------------------------------------------------------
# Limits and criterion
# ------------------------------------------------------------------------------------------


class Limits(NamedTuple):
    """Joint limits, each ``(n,)``: positions ``lower <= q <= upper`` (rad), ``|qd| <= velocity``
    (rad/s), ``|qdd| <= acceleration`` (rad/s^2). ``inf`` means no limit."""

    lower: Float[Array, " n"]
    upper: Float[Array, " n"]
    velocity: Float[Array, " n"]
    acceleration: Float[Array, " n"]


def _limits_from_robot(robot, max_acceleration, dtype) -> Limits:
    """Joint limits from the robot model (``robot.limits`` or its fields), acceleration from the
    argument (URDF carries none)."""
    n = robot.n_joints if hasattr(robot, "n_joints") else len(robot.joint_names)
    lim = getattr(robot, "limits", None)

    def get(*names, default):
        for name in names:
            for obj in (lim, robot):
                value = getattr(obj, name, None) if obj is not None else None
                if value is not None:
                    return np.broadcast_to(np.asarray(value, dtype=float), (n,))
        return np.full(n, default)

    lower = get("lower", "q_lower", "position_lower", "q_min", default=-np.inf)
    upper = get("upper", "q_upper", "position_upper", "q_max", default=np.inf)
    velocity = get("velocity", "qd_max", "velocity_limit", "max_velocity", default=np.inf)
    if max_acceleration is None:
        acceleration = get("acceleration", "qdd_max", "acceleration_limit", default=np.inf)
    else:
        acceleration = np.broadcast_to(np.asarray(max_acceleration, float), (n,))
    # A zero-width or missing limit is "no limit" (URDFs of continuous joints carry 0 or nothing).
    bad = ~(upper > lower)
    lower = np.where(bad, -np.inf, lower)
    upper = np.where(bad, np.inf, upper)
    velocity = np.where(velocity > 0, velocity, np.inf)
    acceleration = np.where(acceleration > 0, acceleration, np.inf)
    return Limits(*(jnp.asarray(x, dtype) for x in (lower, upper, velocity, acceleration)))


def limit_violation(
    trajectory: FourierTrajectory, limits: Limits, n_samples: int = 2000
) -> dict[str, float]:
    """Largest violation of each limit over one period on a grid of ``n_samples`` instants,
    as a fraction of the limit (position: of the range); ``<= 0`` means satisfied."""
    q, qd, qdd = trajectory.sample(trajectory.grid(n_samples))
    rng = limits.upper - limits.lower
    pos = jnp.maximum(q - limits.upper, limits.lower - q) / jnp.where(jnp.isfinite(rng), rng, 1.0)
    pos = jnp.where(jnp.isfinite(rng), pos, -1.0)
    vel = jnp.abs(qd) / limits.velocity - 1.0
    acc = jnp.abs(qdd) / limits.acceleration - 1.0
    return {
        "position": float(pos.max()),
        "velocity": float(vel.max()),
        "acceleration": float(acc.max()),
    }


def _penalty(q, qd, qdd, limits: Limits):
    """Smooth exterior penalty: mean squared relative violation of every limit on the grid."""
    rng = limits.upper - limits.lower
    finite = jnp.isfinite(rng)
    scale = jnp.where(finite, rng, 1.0)
    upper = jnp.where(finite, limits.upper, 0.0)
    lower = jnp.where(finite, limits.lower, 0.0)
    pos = jnp.where(finite, jax.nn.relu(q - upper) / scale + jax.nn.relu(lower - q) / scale, 0.0)
    vel = jax.nn.relu(jnp.abs(qd) / limits.velocity - 1.0)
    acc = jax.nn.relu(jnp.abs(qdd) / limits.acceleration - 1.0)
    return jnp.sum(pos**2 + vel**2 + acc**2) / q.shape[0]


def excitation_criterion(
    W: Float[Array, "m p"], criterion: Literal["cond", "logdet"] = "cond"
) -> Float[Array, ""]:
    """Design criterion of a stacked (base) regressor ``W``, to be minimised.

    ``"cond"``: ``log cond(W) = log(sigma_max / sigma_min)`` (Swevers; the log makes the gradient
    scale-free). ``"logdet"``: ``-log det(W^T W / m)`` (D-optimality; ``m`` rows, so the value does
    not grow with the sample count). Both from the eigenvalues of ``W^T W`` (``eigvalsh`` is
    differentiable where they are distinct, which they are for any exciting trajectory).
    """
    m = W.shape[0]
    ev = jnp.linalg.eigvalsh(W.T @ W / m)
    ev = jnp.maximum(ev, jnp.finfo(W.dtype).tiny)
    if criterion == "cond":
        return 0.5 * (jnp.log(ev[-1]) - jnp.log(ev[0]))
    if criterion == "logdet":
        return -jnp.sum(jnp.log(ev))
    raise ValueError(f"criterion must be 'cond' or 'logdet', got {criterion!r}")


class ExcitationResult(NamedTuple):
    """Outcome of :func:`optimize_excitation`.

    ``criterion_start`` / ``criterion_optimum``: the criterion at the random start and at the
    optimum, in the user's units (``"cond"``: the condition number itself; ``"logdet"``:
    ``log det(W^T W / m)``, larger is better). ``condition_start`` / ``condition_optimum``: the
    condition number of the base regressor either way. ``violation``: :func:`limit_violation` of the
    final trajectory; ``within_limits``: all of them ``<= 0``. ``status``: optimistix's result
    message (``"successful"`` or the reason it stopped).
    """

    trajectory: FourierTrajectory
    start: FourierTrajectory
    criterion: str
    criterion_start: float
    criterion_optimum: float
    condition_start: float
    condition_optimum: float
    violation: dict
    within_limits: bool
    limits: Limits
    steps: int
    status: str


def _random_start(key, n, H, omega_f, limits: Limits, amplitude, dtype, margin):
    """Random coefficients (uniform in ``[-amplitude, amplitude]``, as Gaz et al. draw them),
    scaled down until one period respects the (shrunk) limits, centred in the position range."""
    ka, kb = jax.random.split(key)
    a = jax.random.uniform(ka, (n, H), dtype, -amplitude, amplitude)
    b = jax.random.uniform(kb, (n, H), dtype, -amplitude, amplitude)
    rng = limits.upper - limits.lower
    centre = jnp.where(jnp.isfinite(rng), 0.5 * (limits.upper + limits.lower), 0.0)
    traj = FourierTrajectory(a, b, jnp.zeros(n, dtype), omega_f)
    q, qd, qdd = traj.sample(traj.grid(512))
    # The series is linear in (a, b): one scale factor per joint meets each limit exactly.
    half_range = 0.5 * (1 - margin) * rng
    excursion = jnp.max(jnp.abs(q - (q.max(0) + q.min(0)) / 2), axis=0)
    mid = (q.max(0) + q.min(0)) / 2
    s_pos = half_range / excursion
    s_vel = (1 - margin) * limits.velocity / jnp.max(jnp.abs(qd), axis=0)
    s_acc = (1 - margin) * limits.acceleration / jnp.max(jnp.abs(qdd), axis=0)
    s = jnp.minimum(jnp.minimum(jnp.minimum(s_pos, s_vel), s_acc), 1.0)
    # Offsets: put the middle of the scaled excursion at the middle of the range.
    q0 = centre - s * mid
    return FourierTrajectory(a * s[:, None], b * s[:, None], q0, omega_f)


def optimize_excitation(
    robot,
    n_harmonics: int = 5,
    omega_f: float = 0.15 * np.pi,
    n_samples: int = 100,
    criterion: Literal["cond", "logdet"] = "cond",
    *,
    limits: Limits | None = None,
    max_acceleration: float | Float[Array, " n"] | None = 10.0,
    margin: float = 0.05,
    seed: int = 0,
    steps: int = 200,
    amplitude: float = 1.0,
    penalty_weight: float = 1e3,
    base=None,
    start: FourierTrajectory | None = None,
    check_samples: int = 2000,
) -> ExcitationResult:
    """Design an exciting Fourier trajectory by minimising a criterion of the base regressor.

    The base regressor (``dynid.base_parameters(robot).regressor``) is stacked over
    ``n_samples`` instants of one period and the criterion (:func:`excitation_criterion`) is
    minimised over ``(a, b, q0)`` with ``optimistix.BFGS``, gradients by JAX autodiff through the
    regressor. Limits enter as a smooth exterior penalty (``penalty_weight`` times the mean
    squared relative violation on the grid) against limits shrunk by ``margin``, so the optimum
    lands inside the true limits; the result is then checked on ``check_samples`` instants per
    period (``result.within_limits``).

    Limits: positions and velocities from the robot (``robot.limits``; override with ``limits``),
    accelerations from ``max_acceleration`` (rad/s^2; URDFs carry none; ``None`` takes them from
    the robot). The random start draws coefficients uniformly in ``[-amplitude, amplitude]``
    (``seed``) and scales each joint into the shrunk limits, so both start and optimum are
    feasible and their criteria compare fairly.
    """
    if criterion not in ("cond", "logdet"):
        raise ValueError(f"criterion must be 'cond' or 'logdet', got {criterion!r}")
    if n_harmonics < 1 or n_samples < 2 or steps < 0:
        raise ValueError("need n_harmonics >= 1, n_samples >= 2 and steps >= 0")
    dtype = jnp.asarray(0.0).dtype
    if limits is None:
        limits = _limits_from_robot(robot, max_acceleration, dtype)
    else:
        limits = Limits(*(jnp.asarray(x, dtype) for x in limits))
    n = limits.lower.shape[0]
    if base is None:
        base = base_parameters(robot)
    shrunk = Limits(
        limits.lower + 0.5 * margin * (limits.upper - limits.lower),
        limits.upper - 0.5 * margin * (limits.upper - limits.lower),
        (1 - margin) * limits.velocity,
        (1 - margin) * limits.acceleration,
    )
    shrunk = Limits(
        jnp.where(jnp.isfinite(shrunk.lower), shrunk.lower, -jnp.inf),
        jnp.where(jnp.isfinite(shrunk.upper), shrunk.upper, jnp.inf),
        shrunk.velocity,
        shrunk.acceleration,
    )
    if start is None:
        start = _random_start(
            jax.random.PRNGKey(seed), n, n_harmonics, omega_f, limits, amplitude, dtype, margin
        )
    if start.n_joints != n:
        raise ValueError(f"start trajectory has {start.n_joints} joints, robot has {n}")
    t = start.grid(n_samples)
    args = (base, t, start.omega_f, start.t0, shrunk, jnp.asarray(penalty_weight, dtype))
    y0 = (start.a, start.b, start.q0)
    value, result, n_steps, crit_start, crit_opt = _solve(y0, args, criterion, steps)
    result = _result_name(result) if steps > 0 else "no steps requested"
    best = FourierTrajectory(*value, start.omega_f, start.t0)
    # The penalty leaves at most a sliver of violation of the shrunk limits; if the true limits
    # are still crossed on the check grid, scale each offending joint back inside (the series is
    # linear in (a, b), so this is exact and moves the criterion little).
    if not _within(limit_violation(best, limits, check_samples)):
        best = _restore_feasibility(best, limits, margin / 2, check_samples)
        crit_opt = _criteria(best, base, t)
    crit_start, cond_start = _report(crit_start, criterion)
    crit_opt, cond_opt = _report(crit_opt, criterion)
    violation = limit_violation(best, limits, check_samples)
    return ExcitationResult(
        trajectory=best,
        start=start,
        criterion=criterion,
        criterion_start=crit_start,
        criterion_optimum=crit_opt,
        condition_start=cond_start,
        condition_optimum=cond_opt,
        violation=violation,
        within_limits=_within(violation),
        limits=limits,
        steps=int(n_steps),
        status=result,
    )


def _within(violation: dict) -> bool:
    return all(v <= 0 for v in violation.values())


def _result_name(result) -> str:
    if bool(result == optx.RESULTS.successful):
        return "successful"
    return str(optx.RESULTS[result])


def _stacked(traj: FourierTrajectory, base, t):
    q, qd, qdd = traj.sample(t)
    W = base.regressor(q, qd, qdd)
    return W.reshape(-1, W.shape[-1]), (q, qd, qdd)


def _objective(y, args, criterion):
    base, t, omega_f, t0, shrunk, weight = args
    traj = FourierTrajectory(*y, omega_f, t0)
    W, (q, qd, qdd) = _stacked(traj, base, t)
    return excitation_criterion(W, criterion) + weight * _penalty(q, qd, qdd, shrunk)


@eqx.filter_jit
def _solve(y0, args, criterion, steps):
    """BFGS on the penalised criterion, and both criteria at the start and at the optimum, in
    one compiled function (module level: repeated designs of the same shapes reuse it)."""
    base, t, omega_f, t0 = args[:4]
    if steps > 0:
        solver = optx.BFGS(rtol=1e-8, atol=1e-8)
        sol = optx.minimise(
            lambda y, a: _objective(y, a, criterion), solver, y0, args=args,
            max_steps=steps, throw=False,
        )  # fmt: skip
        value, result, n_steps = sol.value, sol.result, sol.stats["num_steps"]
    else:
        value, result, n_steps = y0, optx.RESULTS.successful, jnp.asarray(0)
    start = _criteria_fn(FourierTrajectory(*y0, omega_f, t0), base, t)
    end = _criteria_fn(FourierTrajectory(*value, omega_f, t0), base, t)
    return value, result, n_steps, start, end


def _criteria_fn(traj, base, t):
    W, _ = _stacked(traj, base, t)
    return excitation_criterion(W, "cond"), excitation_criterion(W, "logdet")


_criteria = eqx.filter_jit(_criteria_fn)


def _report(criteria, criterion):
    log_cond, neg_logdet = criteria
    cond = float(jnp.exp(log_cond))
    return (cond if criterion == "cond" else float(-neg_logdet)), cond


def _restore_feasibility(traj: FourierTrajectory, limits: Limits, margin, n_check):
    """Scale each joint's harmonics about the middle of its excursion, and move that middle,
    until one period lies within the limits shrunk by ``margin``."""
    q, qd, qdd = traj.sample(traj.grid(n_check))
    mid = (q.max(0) + q.min(0)) / 2
    half = (q.max(0) - q.min(0)) / 2
    rng = limits.upper - limits.lower
    finite = jnp.isfinite(rng)
    half_room = jnp.where(finite, 0.5 * (1 - margin) * rng, jnp.inf)
    s = jnp.minimum(1.0, half_room / half)
    s = jnp.minimum(s, (1 - margin) * limits.velocity / jnp.abs(qd).max(0))
    s = jnp.minimum(s, (1 - margin) * limits.acceleration / jnp.abs(qdd).max(0))
    lo = jnp.where(finite, limits.lower + 0.5 * margin * rng + s * half, -jnp.inf)
    hi = jnp.where(finite, limits.upper - 0.5 * margin * rng - s * half, jnp.inf)
    new_mid = jnp.clip(mid, lo, hi)
    q0 = new_mid + s * (traj.q0 - mid)
    return FourierTrajectory(traj.a * s[:, None], traj.b * s[:, None], q0, traj.omega_f, traj.t0)
