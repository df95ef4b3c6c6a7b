"""From a raw joint log to identification samples ``(t, q, qd, qdd, tau)`` on a uniform grid.

The pipeline (Gautier's recipe for identification data, adapted to asynchronous logs):

1. **Repeated rows.** A row whose positions (resp. torques) equal the previous row's exactly, on
   every joint, is a stale read of the controller's buffer: its values are dropped (positions and
   torques separately), its time stamp is not trusted for them. A run of equal rows that lasts
   longer than ``max_gap / 2`` is a plateau (robot at rest, or a slow signal within one
   quantisation step), not a stale read: its rows are kept. Rows with equal time
   stamps and equal values are dropped; equal time stamps with different values are refused.
2. **Resampling** to a uniform grid at ``rate`` (default: the log's median rate, rounded): cubic
   splines through the fresh positions and through the fresh torques, each at its own instants.
   A known ``torque_delay`` ``d`` (the torque of a row was read ``d`` after its position, so the
   row at ``t`` holds the torque of instant ``t + d``) is compensated by evaluating the torque
   spline at ``t - d``.
3. **Zero-phase low-pass filtering**: a Butterworth filter of order ``order`` and cutoff
   ``cutoff`` (Hz) run forward and backward (``scipy.signal.sosfiltfilt``, no phase lag, gain
   ``|H|^2``). The *same* filter is applied to the torques ("parallel filtering", Gautier), so
   that model and measurement see the same gain at every frequency.
4. **Differentiation**: central differences of the filtered positions on the uniform grid,
   ``qd_k = (q_{k+1} - q_{k-1}) / 2h`` and ``qdd_k = (q_{k+1} - 2 q_k + q_{k-1}) / h^2``
   (second order; one-sided second-order stencils at the ends). On a signal band-limited by step
   3 their truncation error is negligible (``h^2 q''' / 6``).
5. **Trimming and decimation**: ``trim`` seconds are dropped at both ends (filter and spline end
   effects); then every ``decimate``-th sample is kept (the filter of step 3 is the anti-aliasing
   filter, so the new Nyquist frequency must exceed ``cutoff``). The default decimation brings
   the rate down to about ``10 * cutoff``: neighbouring samples of a signal low-passed at
   ``cutoff`` carry little new information, and fewer, less correlated rows keep least-squares
   covariances honest and identification fast.

Time is float64 and relative to the log's first row: ``t - t[0]`` is taken in float64 numpy
before any spline, grid or filter sees it, so a log stamped with Unix times or any other offset
gives the samples of the same log started at 0; :attr:`Samples.t` adds ``t[0]`` back (a float64
numpy array, as :attr:`dynid.JointLog.t`).

The defaults (10 Hz cutoff as in Gaz et al.'s processing of the Panda log, 4th order, 1 kHz
grid for a 1 kHz log, decimation to 100 Hz) make ``dynid.identify(robot, dynid.preprocess(log))``
right for a log like the Panda one.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import scipy.interpolate
import scipy.signal
from jaxtyping import Array, Float

from dynid.data.log import JointLog
from dynid.model.base import base_parameters

__all__ = [
    "Samples",
    "preprocess",
    "estimate_torque_delay",
    "find_repeated_rows",
    "lowpass",
    "central_differences",
]


class Samples(eqx.Module):
    """Identification samples on a uniform grid: ``t`` ``(N,)`` (s, the log's clock; float64
    numpy from :func:`preprocess`), ``q``, ``qd``, ``qdd``,
    ``tau`` ``(N, n)`` (rad, rad/s, rad/s^2, N m), with what preprocessing did: ``rate`` (Hz, of
    the samples), ``cutoff`` (Hz), ``n_repeated_q`` / ``n_repeated_tau`` (stale rows dropped) and
    ``n_raw`` (rows in the log)."""

    t: Float[Array, " N"]
    q: Float[Array, "N n"]
    qd: Float[Array, "N n"]
    qdd: Float[Array, "N n"]
    tau: Float[Array, "N n"]
    rate: float = eqx.field(static=True, default=float("nan"))
    cutoff: float = eqx.field(static=True, default=float("nan"))
    n_repeated_q: int = eqx.field(static=True, default=0)
    n_repeated_tau: int = eqx.field(static=True, default=0)
    n_raw: int = eqx.field(static=True, default=0)

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def n_joints(self) -> int:
        return self.q.shape[-1]

    def select(self, index) -> Samples:
        """A subset of the samples (a slice, mask or index array along the sample axis)."""
        return eqx.tree_at(
            lambda s: (s.t, s.q, s.qd, s.qdd, s.tau),
            self,
            (self.t[index], self.q[index], self.qd[index], self.qdd[index], self.tau[index]),
        )

    def between(self, t_min: float = -np.inf, t_max: float = np.inf) -> Samples:
        """Samples with ``t_min <= t < t_max``."""
        return self.select(np.asarray((self.t >= t_min) & (self.t < t_max)))

    def split(self, fraction: float) -> tuple[Samples, Samples]:
        """The first ``fraction`` of the duration and the rest (e.g. 0.7 for a 70/30 split)."""
        if not 0 < fraction < 1:
            raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
        t_split = float(self.t[0] + fraction * (self.t[-1] - self.t[0]))
        return self.between(t_max=t_split), self.between(t_min=t_split)


def find_repeated_rows(x: np.ndarray) -> np.ndarray:
    """Mask of the rows equal, on every column, to the row before (the first row is never)."""
    x = np.asarray(x)
    rep = np.zeros(x.shape[0], bool)
    rep[1:] = np.all(x[1:] == x[:-1], axis=1)
    return rep


def lowpass(x: np.ndarray, cutoff: float, rate: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (``sosfiltfilt``: effective order
    ``2 order``, gain ``1/2`` at ``cutoff``, no phase lag).

    The ends are padded by extrapolating a cubic fitted to the first (last) ``rate / cutoff``
    samples, over ``3 rate / cutoff`` samples, so that the filter's start-up transient falls in
    the padding. (scipy's default odd reflection keeps value and slope but flips the curvature,
    which costs accelerations a bias of order ``qdd`` over the first ``~2 / cutoff`` seconds.)
    """
    if not 0 < cutoff < rate / 2:
        raise ValueError(f"cutoff {cutoff} Hz must lie in (0, rate/2 = {rate / 2} Hz)")
    sos = scipy.signal.butter(order, cutoff, btype="low", fs=rate, output="sos")
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    n_fit = int(min(N, max(8, round(rate / cutoff))))
    n_pad = int(round(3 * rate / cutoff))
    flat = x.reshape(N, -1)
    u = np.arange(n_fit, dtype=float) / n_fit
    V = np.vander(u, 4, increasing=True)
    c_left = np.linalg.lstsq(V, flat[:n_fit], rcond=None)[0]
    c_right = np.linalg.lstsq(V, flat[-n_fit:], rcond=None)[0]
    u_left = -np.arange(n_pad, 0, -1, dtype=float) / n_fit
    u_right = (n_fit - 1 + np.arange(1, n_pad + 1, dtype=float)) / n_fit
    left = np.vander(u_left, 4, increasing=True) @ c_left
    right = np.vander(u_right, 4, increasing=True) @ c_right
    padded = np.concatenate([left, flat, right], axis=0)
    y = scipy.signal.sosfiltfilt(sos, padded, axis=0, padtype=None)[n_pad : n_pad + N]
    return y.reshape(x.shape)


def central_differences(q: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration by second-order finite differences on a uniform grid."""
    if q.shape[0] < 4:
        raise ValueError(f"need at least 4 samples to differentiate, got {q.shape[0]}")
    qd = np.gradient(q, h, axis=0, edge_order=2)
    qdd = np.empty_like(q)
    qdd[1:-1] = (q[2:] - 2 * q[1:-1] + q[:-2]) / h**2
    # second-order one-sided stencils at the ends
    qdd[0] = (2 * q[0] - 5 * q[1] + 4 * q[2] - q[3]) / h**2
    qdd[-1] = (2 * q[-1] - 5 * q[-2] + 4 * q[-3] - q[-4]) / h**2
    return qd, qdd


def _fresh_series(t, x, remove_repeats: bool, name: str, hold: float = np.inf, t0: float = 0.0):
    """Rows of ``x`` to trust, with their times: stale repeats and exact duplicates dropped.

    A run of equal rows lasting longer than ``hold`` seconds is not a stale read but a signal
    that stayed put (at rest, or within one quantisation step): all its rows are kept, so the
    interpolation follows the plateau to where it ends. ``t`` are relative to ``t0``, which
    messages add back to name the log's own time stamps.
    """
    rep = find_repeated_rows(x) if remove_repeats else np.zeros(len(t), bool)
    if np.isfinite(hold) and rep.any():
        idx = np.arange(len(t))
        start = np.maximum.accumulate(np.where(~rep, idx, 0))  # the fresh row of each run
        span = np.zeros(len(t))
        np.maximum.at(span, start, t - t[start])  # duration of each run, at its fresh row
        rep = rep & ~(span[start] > hold)
    keep = ~rep
    n_rep = int(rep.sum())
    tk, xk = t[keep], x[keep]
    same_t = np.diff(tk) == 0
    if np.any(same_t):
        k = int(np.argmax(same_t))
        raise ValueError(
            f"preprocess: two rows with the same time stamp t = {t0 + tk[k]} carry different "
            f"{name} (rows {np.nonzero(keep)[0][k]} and {np.nonzero(keep)[0][k + 1]}); the log's "
            "clock is too coarse or rows were merged: fix the time stamps"
        )
    if tk.shape[0] < 4:
        raise ValueError(f"preprocess: fewer than 4 distinct {name} rows in the log")
    return tk, xk, n_rep


def preprocess(
    log: JointLog,
    rate: float | None = None,
    cutoff: float = 10.0,
    decimate: int | None = None,
    *,
    order: int = 4,
    torque_delay: float = 0.0,
    trim: float | None = None,
    remove_repeats: bool = True,
    velocity: Literal["auto", "positions", "logged"] = "auto",
    filter_torque: bool = True,
    n_joints: int | None = None,
    max_gap: float | None = None,
) -> Samples:
    """Turn a raw joint log into uniform, filtered samples with velocities and accelerations.

    See the module docstring for the steps. Arguments:

    - ``rate`` (Hz): the uniform grid before decimation; default ``round(1 / median(dt))``.
    - ``cutoff`` (Hz): low-pass cutoff for positions and (``filter_torque``) torques.
    - ``decimate``: keep every ``decimate``-th sample; default ``max(1, rate // (10 cutoff))``.
    - ``torque_delay`` (s): known or estimated delay of the torque read after the position.
    - ``trim`` (s): dropped at each end; default ``1 / cutoff``.
    - ``velocity``: ``"positions"`` differentiates the filtered positions; ``"logged"`` filters
      the log's own ``qd`` instead and differentiates it for ``qdd``; ``"auto"`` (default) uses
      the logged velocity when the log has one.
    - ``n_joints``: if given, the log must have that many joints (the robot's).
    - ``max_gap`` (s): refuse logs with a gap between fresh rows longer than this (default
      ``1 / cutoff``, one period of the cutoff: the spline cannot restore content near the
      cutoff across longer holes, and a longer hole usually means the log was interrupted).
    """
    if not isinstance(log, JointLog):
        raise TypeError(f"preprocess expects a dynid.JointLog, got {type(log).__name__}")
    if n_joints is not None and log.n_joints != n_joints:
        raise ValueError(
            f"preprocess: the log has {log.n_joints} joints but {n_joints} were expected "
            "(the robot's): check the log's columns"
        )
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    t_log = np.asarray(log.t, dtype=np.float64)
    t0 = float(t_log[0])
    t = t_log - t0  # float64, before any spline or grid (module docstring)
    q = np.asarray(log.q, dtype=float)
    tau = np.asarray(log.tau, dtype=float)
    dtype = log.q.dtype
    n_raw = t.shape[0]

    max_gap = 1.0 / cutoff if max_gap is None else max_gap
    hold = max_gap / 2
    tq, qf, n_rep_q = _fresh_series(t, q, remove_repeats, "positions", hold, t0)
    tt, tauf, n_rep_tau = _fresh_series(t, tau, remove_repeats, "torques", hold, t0)
    for name, ts in (("position", tq), ("torque", tt)):
        gaps = np.diff(ts)
        if gaps.max() > max_gap:
            k = int(np.argmax(gaps))
            raise ValueError(
                f"preprocess: a {gaps[k] * 1e3:.1f} ms gap between fresh {name} rows at t = "
                f"{t0 + ts[k]:.4f} s exceeds max_gap = {max_gap * 1e3:.1f} ms; split the log "
                "there or lower the cutoff"
            )

    if rate is None:
        rate = float(np.round(1.0 / np.median(np.diff(t)[np.diff(t) > 0])))
    if rate <= 2 * cutoff:
        raise ValueError(f"rate {rate} Hz must exceed twice the cutoff ({cutoff} Hz)")
    h = 1.0 / rate
    # The grid lies where both series are known (the torque one shifted by the delay).
    t_lo = max(tq[0], tt[0] + torque_delay)
    t_hi = min(tq[-1], tt[-1] + torque_delay)
    n_grid = int(np.floor((t_hi - t_lo) / h + 1e-9)) + 1
    grid = t_lo + h * np.arange(n_grid)
    q_grid = scipy.interpolate.CubicSpline(tq, qf, axis=0)(grid)
    tau_grid = scipy.interpolate.CubicSpline(tt, tauf, axis=0)(grid - torque_delay)

    q_filt = lowpass(q_grid, cutoff, rate, order)
    tau_out = lowpass(tau_grid, cutoff, rate, order) if filter_torque else tau_grid
    if velocity == "auto":
        # A robot's own velocity estimate (encoder-rate differences) beats differentiating
        # the asynchronously logged positions; on Gaz's Panda log it lowers the held-out
        # torque error of WLS from 1.6 % to 1.2 %.
        velocity = "logged" if log.qd is not None else "positions"
    if velocity == "positions":
        qd, qdd = central_differences(q_filt, h)
    elif velocity == "logged":
        if log.qd is None:
            raise ValueError("velocity='logged' but the log has no qd")
        qd_log = np.asarray(log.qd, float)
        tv, qdf, _ = _fresh_series(t, qd_log, remove_repeats, "velocities", hold, t0)
        qd = lowpass(scipy.interpolate.CubicSpline(tv, qdf, axis=0)(grid), cutoff, rate, order)
        qdd = np.gradient(qd, h, axis=0, edge_order=2)
    else:
        raise ValueError(f"velocity must be 'auto', 'positions' or 'logged', got {velocity!r}")

    trim = 1.0 / cutoff if trim is None else trim
    n_trim = int(round(trim * rate))
    if decimate is None:
        decimate = max(1, int(rate // (10 * cutoff)))
    if decimate < 1:
        raise ValueError(f"decimate must be >= 1, got {decimate}")
    if rate / decimate <= 2 * cutoff:
        raise ValueError(
            f"decimating by {decimate} gives {rate / decimate} Hz, not above twice the cutoff "
            f"({cutoff} Hz): the filter would no longer prevent aliasing"
        )
    sel = slice(n_trim, n_grid - n_trim, decimate)
    if len(range(*sel.indices(n_grid))) < 2:
        raise ValueError(f"the log ({t[-1] - t[0]:.3f} s) is too short for trim = {trim} s")

    def out(x):
        return jnp.asarray(x[sel], dtype=dtype)

    return Samples(
        t=t0 + grid[sel],  # float64 numpy: the log's clock, which the default dtype may not hold
        q=out(q_filt),
        qd=out(qd),
        qdd=out(qdd),
        tau=out(tau_out),
        rate=rate / decimate,
        cutoff=float(cutoff),
        n_repeated_q=n_rep_q,
        n_repeated_tau=n_rep_tau,
        n_raw=n_raw,
    )


def estimate_torque_delay(
    log: JointLog,
    model,
    max_delay: float = 0.02,
    n_grid: int = 81,
    cutoff: float = 3.0,
    **preprocess_kwargs,
) -> float:
    """Estimate the delay of the torque reads behind the position reads from the data.

    For a candidate delay ``d`` the torques re-timed by ``d`` (``tau(t - d)``, cubic spline
    through the fresh torque rows, low-passed like the positions) should be explained by the
    base regressor of the positions' samples; the least-squares residual ``||(I - P_W) tau_d||``
    (``P_W`` the projection on the regressor's column space) is smallest at the true delay. It is
    scanned on ``n_grid`` delays in ``[-max_delay, max_delay]`` and refined by a parabola through
    the best three. A time shift is not a linear function of the parameters, so any exciting
    trajectory separates the two.

    ``cutoff`` (Hz, default 3): the low-pass used here, on positions and torques alike; lower
    than preprocessing's default because only the trajectory's own band (a few harmonics of a
    slow fundamental) carries the delay, and the rest of the torque noise only blurs the minimum.
    ``model``: a robot (its base parameters of kinds inertial, armature and offset are used),
    its ``dynid.base_parameters`` (``.regressor``) or a callable ``(q, qd, qdd) -> (N, n, p)``
    of independent columns. ``preprocess_kwargs`` go to :func:`preprocess`. Returns the delay in
    seconds, for ``preprocess(log, torque_delay=...)``.

    Friction is left out by default because a torque delay and viscous friction are partly
    confounded: ``tau(t + d) ~ tau(t) + d dtau/dt`` and, for gravity-dominated motion,
    ``dtau/dt ~ (dg/dq) qd`` looks like a configuration-dependent viscous term. With viscous
    columns in the model the delay stays exact on clean data but noise pulls it far off (6 ms
    read as 2.3 ms on the noisy TX90 log of the tests); conversely, an uncompensated delay
    biases identified viscous friction.

    Torque quantisation coarse enough that all joints often keep their value from one row to
    the next biases the estimate slightly (such rows are dropped as stale reads): 0.2 ms for
    0.1 N m steps on the simulated TX90.
    """
    if hasattr(model, "parameter_kinds") and hasattr(model, "n_joints"):
        model = base_parameters(model, include=("inertial", "armature", "offset"))
    regressor = model.regressor if hasattr(model, "regressor") else model
    if not callable(regressor):
        raise TypeError("model must have .regressor(q, qd, qdd) or be such a callable")
    if max_delay <= 0 or n_grid < 3:
        raise ValueError("need max_delay > 0 and n_grid >= 3")
    kw = dict(preprocess_kwargs, cutoff=cutoff)
    kw["trim"] = max(kw.get("trim") or 1.0 / cutoff, max_delay) + max_delay
    kw.pop("torque_delay", None)
    s = preprocess(log, **kw)
    W = np.asarray(regressor(s.q, s.qd, s.qdd))
    W = W.reshape(-1, W.shape[-1])
    U, sv, _ = np.linalg.svd(W, full_matrices=False)
    U = U[:, sv > sv[0] * 1e-10]
    # relative to the first row, in float64, as preprocess (module docstring)
    t0 = float(np.asarray(log.t, np.float64)[0])
    t = np.asarray(log.t, np.float64) - t0
    hold = (kw.get("max_gap") or 1.0 / cutoff) / 2
    tt, tauf, _ = _fresh_series(
        t, np.asarray(log.tau, float), kw.get("remove_repeats", True), "torques", hold, t0
    )
    spline = scipy.interpolate.CubicSpline(tt, tauf, axis=0)
    ts = np.asarray(s.t, np.float64) - t0
    # The re-timed torques go through the same low-pass as the positions, on a dense grid
    # (the log's rate), before they are read at the sample instants: the filter removes most of
    # the torque noise, which would otherwise blur the minimum.
    dense_rate = kw.get("rate") or float(np.round(1.0 / np.median(np.diff(t)[np.diff(t) > 0])))
    pad = 3.0 / cutoff
    dense = np.arange(ts[0] - pad, ts[-1] + pad, 1.0 / dense_rate)
    dense = dense[(dense - max_delay >= tt[0]) & (dense + max_delay <= tt[-1])]
    delays = np.linspace(-max_delay, max_delay, n_grid)
    res = np.empty(n_grid)
    for k, d in enumerate(delays):
        y_dense = lowpass(spline(dense - d), cutoff, dense_rate, kw.get("order", 4))
        y = scipy.interpolate.CubicSpline(dense, y_dense, axis=0)(ts).reshape(-1)
        res[k] = np.sum((y - U @ (U.T @ y)) ** 2)
    k = int(np.argmin(res))
    if k in (0, n_grid - 1):
        raise ValueError(
            f"the torque delay seems to lie beyond +-{max_delay * 1e3:.0f} ms (the residual is "
            "smallest at the edge of the scan): raise max_delay"
        )
    r0, r1, r2 = res[k - 1 : k + 2]
    h = delays[1] - delays[0]
    curvature = r0 - 2 * r1 + r2
    shift = 0.5 * h * (r0 - r2) / curvature if curvature > 0 else 0.0
    return float(delays[k] + shift)
