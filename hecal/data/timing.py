r"""The clocks of two pose streams: a time model, estimated jointly with X and Z.

Model
-----
A robot controller and a tracker stamp their samples on their own clocks. An event at robot-clock
time ``t`` is stamped

    s(t) = t + tau + delta (t - t0),        t0 = t_robot[0],

by the sensor's clock: ``tau`` is the offset (s; sensor minus robot at ``t0``, the sign of
``hecal.from_streams``' ``time_offset``) and ``delta`` the relative drift (dimensionless; 50 ppm
is 5e-5). The time models are ``"offset"`` (``delta`` fixed at its start, 0) and
``"offset+drift"``; ``"fixed"`` is a model whose offset the user fixed because the data do not
determine it.

Pairing
-------
The faster stream is interpolated by :class:`hecal.data.pairing.PoseSpline` (C1 on SE(3)) at the
slower stream's corrected instants: a sensor sample stamped ``s`` is paired with the robot at
``t = t0 + (s - t0 - tau) / (1 + delta)``; a robot sample at ``t`` with the sensor at ``s(t)``.
The residuals of ``A_i X = Z B_i`` on those pairs are then differentiable in ``(tau, delta)``
(``hecal.ml.refine.refine_time`` estimates them with ``X`` and ``Z``). The samples kept are those
whose instant at the start lies at least one slower-stream period inside the faster stream (so that
a start off by a period stays inside) and outside its gaps; the set is fixed for the estimation.

Parameters
----------
The solvers and the information matrices work on ``phi = (tau, delta D)`` with ``D`` the robot
stream's duration: both in seconds (``delta D`` is how far the drift moves the end of the record),
so the offset and the drift carry information of the same order and the relative rank test of
``hecal.ml.bound.covariance_from_information`` sees no artificial scale. Results are returned in
``(s, dimensionless)``; reports show ms and ppm.

Observability
-------------
The offset enters the residuals only through the motion: ``dA/dtau = A [v]`` with ``v`` the body
velocity at the paired instant. Two kinds of data therefore leave it undetermined, and
:func:`unobservable_reason` names them before anything is estimated:

* **stop-and-go**: the robot is still (within its stated noise) at every sample of the slower
  stream, so ``v = 0`` wherever the residuals are evaluated;
* **constant angular speed**: ``|omega(t)|`` has no feature for the cross-correlation start of
  :func:`hecal.data.pairing.estimate_time_offset` to align (and with a constant body twist a shift
  in time is a constant pose, absorbed into ``X``: the joint information is singular, which
  ``hecal.calibrate`` reports in the same way).

Limits
------
The likelihood takes the pairs' errors as independent. Measured with ``experiments.tasks.timing``
(controller 250 Hz with 0.1 mrad / 0.1 mm per sample, tracker 2 mrad / 0.25 mm, 60 trials a
cell): with the tracker at 60 Hz the offset's RMS error is 1.28 times its bound and its 95 %
interval covers 85 % of the trials, while with either robot noise alone (rotation or
translation) it is 0.96 times (90-95 %) and with noise-free robot poses 1.05 times (93 %). A
candidate cause, not confirmed: a noisy faster stream is smoothed before it is interpolated
(``build_time_model``), so when the slower stream is itself fast neighbouring pairs share
samples of the faster one. At 10 and 20 Hz, the common tracker rates, over offsets of 0-150 ms
and drifts of 0-100 ppm (six cells of 50 trials), the RMS errors are 0.97 (offset) and 0.95
(drift) times the bound, with 96.0 % and 95.7 % coverage.

References: the time alignment of ethz-asl ``hand_eye_calibration`` (Furrer et al., 2017:
cross-correlation of angular speeds, then a constant delay); Furgale, Rehder & Siegwart,
"Unified temporal and spatial calibration for multi-sensor systems", IROS 2013 (Kalibr: the
offset estimated inside the continuous-time batch maximum likelihood).
"""

from __future__ import annotations

import dataclasses
from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from hecal.data.pairing import (
    GAP_FACTOR,
    PoseSpline,
    angular_speed,
    check_stream,
    interpolate_poses,
)
from hecal.setups import setup_poses
from robocal.se3 import inverse, mm, numpy_inverse, numpy_log

__all__ = [
    "TIME_MODELS",
    "TimeModel",
    "build_time_model",
    "unobservable_reason",
    "MIN_MOVING",
    "CONSTANT_SPEED_CV",
]

#: the time models a problem can carry (``"fixed"`` is set by ``on_unobservable="fix"``)
TIME_MODELS: tuple[str, ...] = ("offset", "offset+drift")
_N_PARAMS = {"fixed": 0, "offset": 1, "offset+drift": 2}

#: fewer samples than this with the robot measurably moving: stop-and-go data
MIN_MOVING = 3
#: the angular speed's coefficient of variation below which it is called constant
CONSTANT_SPEED_CV = 0.02
#: the chi-square quantile (3 dof) above which a displacement is motion, not noise
_MOVING_QUANTILE = 0.999
#: floor of the robot's noise in the stillness test (rad, m): noise-free data still has rounding
_NOISE_FLOOR = 1e-7


def _vee(M: Float[Array, "... 4 4"]) -> Float[Array, "... 6"]:
    """``(v, omega)`` of ``[[omega^, v], [0, 0]]`` (jaxlie order)."""
    w = jnp.stack([M[..., 2, 1], M[..., 0, 2], M[..., 1, 0]], -1)
    return jnp.concatenate([M[..., :3, 3], w], -1)


@final
class TimeModel(eqx.Module):
    """The time model of a problem built from two streams (module docstring).

    Attributes:
        spline: the interpolant of the faster stream (``interpolated``: ``"robot"`` or
            ``"sensor"``), on its own clock minus ``t0``.
        stamps: ``(N,)`` own-clock stamps minus ``t0`` of the slower stream's samples that are
            paired (s). Times are kept relative to ``t0``: recorded stamps are often seconds
            since 1970, whose float64 resolution (0.2 us at 1.5e9 s) would quantise the
            offset's corrections and leave the cost a staircase in it.
        poses: ``(N, 4, 4)`` those samples' poses (robot poses ``T_base_gripper`` or sensor
            poses, as passed).
        t0: ``t_robot[0]`` (s, robot clock), the origin of the drift.
        duration: ``D``, the robot stream's duration (s): the scale of ``phi[1] = delta D``.
        start: ``(2,)`` ``(tau, delta)`` of the pairing that ``Problem.A``, ``B`` hold (s, 1).
        kind: ``"offset"``, ``"offset+drift"`` or ``"fixed"``.
        reason: why the offset is fixed (``kind == "fixed"``), else ``""``.
    """

    spline: PoseSpline
    stamps: Float[Array, " N"]
    poses: Float[Array, "N 4 4"]
    t0: Float[Array, ""]
    duration: Float[Array, ""]
    start: Float[Array, " 2"]
    kind: str = eqx.field(static=True)
    interpolated: str = eqx.field(static=True)
    reason: str = eqx.field(static=True, default="")

    def __check_init__(self):
        if self.kind not in _N_PARAMS:
            raise ValueError(
                f"time model {self.kind!r}; use one of {', '.join(TIME_MODELS)} (or 'fixed')."
            )
        if self.interpolated not in ("robot", "sensor"):
            raise ValueError(f"interpolated={self.interpolated!r}; use 'robot' or 'sensor'.")

    @property
    def n_params(self) -> int:
        """Number of estimated time parameters: 0 (fixed), 1 (offset) or 2 (offset + drift)."""
        return _N_PARAMS[self.kind]

    @property
    def n(self) -> int:
        return int(self.stamps.shape[0])

    def params(self, offset, drift) -> Float[Array, " 2"]:
        """``phi = (tau, delta D)`` (s, s) of an offset (s) and a drift (dimensionless)."""
        return jnp.stack([jnp.asarray(offset), jnp.asarray(drift) * self.duration])

    def scale(self, dtype=None) -> Float[Array, " 2"]:
        """``(1, 1 / D)``: from ``phi`` to ``(tau s, delta)``, elementwise."""
        one = jnp.ones((), dtype or self.stamps.dtype)
        return jnp.stack([one, one / self.duration])

    def covariance_in_seconds(self, cov: Float[Array, "p p"]) -> Float[Array, "p p"]:
        """``cov`` of ``(theta, phi[:k])`` (``k = n_params`` time entries last, on ``phi``) as
        the covariance of ``(theta, offset s, drift)``: the time rows and columns scaled by
        :meth:`scale` (``+inf`` entries stay ``+inf``)."""
        k = self.n_params
        s = jnp.concatenate([jnp.ones(cov.shape[-1] - k, cov.dtype), self.scale(cov.dtype)[:k]])
        return cov * (s[:, None] * s[None, :])

    def _since_t0(self, phi: Float[Array, " 2"]) -> Float[Array, " N"]:
        """The instants where the spline is evaluated, on its clock, minus ``t0`` (s)."""
        tau, delta = phi[0], phi[1] / self.duration
        if self.interpolated == "robot":  # stamps on the sensor clock
            return (self.stamps - tau) / (1 + delta)
        return self.stamps + tau + delta * self.stamps

    def robot_times(self, phi: Float[Array, " 2"]) -> Float[Array, " N"]:
        """Robot-clock instants (s) of the pairs under ``phi``."""
        if self.interpolated == "robot":
            return self.t0 + self._since_t0(phi)
        return self.t0 + self.stamps

    def streams(self, phi: Float[Array, " 2"]):
        """``(T_robot, T_sensor)``, ``(N, 4, 4)`` each, paired under ``phi`` (differentiable)."""
        if self.interpolated == "robot":
            return self.spline(self._since_t0(phi)), self.poses
        return self.poses, self.spline(self._since_t0(phi))

    def pairs(self, setup: str, phi: Float[Array, " 2"]):
        """``(A, B)`` of ``setup`` paired under ``phi`` (JAX, differentiable in ``phi``)."""
        return setup_poses(setup, *self.streams(phi), inverse)

    def rates(self, setup: str, phi: Float[Array, " 2"]):
        """``(G_A, G_B)``, ``(N, 6, k)`` each: the right-perturbation tangents of ``A_i`` and
        ``B_i`` per unit of the ``k = n_params`` estimated entries of ``phi``,
        ``A_i(phi + d) = A_i(phi) exp(G_A,i d + O(d^2))`` (body velocities times the
        derivatives of the paired instants); the time columns of ``hecal.ml.bound``'s Fisher
        information."""
        k = self.n_params

        def one(f):
            T = f(phi)
            dT = jax.jacfwd(f)(phi)[..., :k]  # (N, 4, 4, k)
            M = mm(inverse(T)[..., None, :, :], jnp.moveaxis(dT, -1, -3))  # (N, k, 4, 4)
            return jnp.swapaxes(_vee(M), -1, -2)  # (N, 6, k)

        return (
            one(lambda ph: self.pairs(setup, ph)[0]),
            one(lambda ph: self.pairs(setup, ph)[1]),
        )

    def subset(self, idx) -> TimeModel:
        """The model restricted to the pairs ``idx`` (indices or a boolean mask)."""
        idx = np.arange(self.n)[np.asarray(idx)]
        return dataclasses.replace(self, stamps=self.stamps[idx], poses=self.poses[idx])

    def fixed(self, reason: str) -> TimeModel:
        """The same pairing with the time parameters fixed at ``start``, for ``reason``."""
        return dataclasses.replace(self, kind="fixed", reason=reason)


def build_time_model(
    t_robot,
    T_robot,
    t_sensor,
    T_sensor,
    kind: str,
    offset: float,
    drift: float = 0.0,
    max_gap: float | None = None,
    noise=None,
    window: int | None = None,
) -> TimeModel:
    """The :class:`TimeModel` of two streams at the start ``(offset s, drift)`` (validated).

    The faster stream (smaller median sampling interval) is the one interpolated, by
    ``PoseSpline.fit(..., window)``; by default it passes through the samples when ``noise``
    (a ``hecal.NoiseModel``, A part the robot's, B part the sensor's) states none on that stream,
    and is smoothed over half a period of the slower stream on each side otherwise: the
    finite-difference velocity of independent per-sample noise at hundreds of Hz is of the order
    of the motion's own, and would enter both the estimate (the residuals' slope in the offset)
    and its covariance. The slower
    stream's samples whose instants, at the start, fall at least one slower period inside the
    faster stream and outside its gaps longer than ``max_gap`` (default ``5 x`` its median
    interval) are paired. Raises ``ValueError`` naming both time ranges when fewer than 3 are.
    """
    if kind not in _N_PARAMS:
        raise ValueError(f"time_model={kind!r}; use one of {', '.join(TIME_MODELS)}.")
    t_r, T_r = check_stream(t_robot, T_robot, "robot stream")
    t_s, T_s = check_stream(t_sensor, T_sensor, "sensor stream")
    for name, v in (("time_offset", offset), ("clock_drift", drift)):
        if not np.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}.")
    if abs(drift) >= 0.01:
        raise ValueError(
            f"clock_drift = {drift:g} is not a clock drift (1 % or more); it is dimensionless: "
            "50 ppm is 5e-5."
        )
    t0 = float(t_r[0])
    dr, ds = float(np.median(np.diff(t_r))), float(np.median(np.diff(t_s)))
    interpolated = "robot" if dr <= ds else "sensor"
    if interpolated == "robot":
        t_fast, T_fast, stamps, poses, slow = t_r, T_r, t_s, T_s, ds
        inst = t0 + (t_s - t0 - offset) / (1 + drift)  # on the robot clock
    else:
        t_fast, T_fast, stamps, poses, slow = t_s, T_s, t_r, T_r, dr
        inst = t_r + offset + drift * (t_r - t0)  # on the sensor clock
    gap = GAP_FACTOR * min(dr, ds) if max_gap is None else float(max_gap)
    k = np.clip(np.searchsorted(t_fast, inst, side="right") - 1, 0, t_fast.shape[0] - 2)
    keep = (inst >= t_fast[0] + slow) & (inst <= t_fast[-1] - slow)
    keep &= np.diff(t_fast)[k] <= gap
    if keep.sum() < 3:
        raise ValueError(
            f"only {int(keep.sum())} samples of the slower stream fall at least one of its "
            f"periods ({slow:g} s) inside the faster stream: the robot stream spans "
            f"[{t_r[0]:.6f}, {t_r[-1]:.6f}] s and the sensor stream [{t_s[0]:.6f}, "
            f"{t_s[-1]:.6f}] s (sensor clock, offset {offset:g} s). Check that both belong to "
            "the same recording, use the same time unit and epoch, and the time_offset."
        )
    if window is None:
        which = "A" if interpolated == "robot" else "B"
        quiet = noise is None or _side_std(noise, which, 1) == (_NOISE_FLOOR, _NOISE_FLOOR)
        window = 1 if quiet else max(1, int(round(0.5 * slow / min(dr, ds))))
    dtype = T_fast.dtype
    return TimeModel(
        spline=PoseSpline.fit(t_fast - t0, T_fast, window),
        stamps=jnp.asarray(stamps[keep] - t0, dtype),
        poses=jnp.asarray(poses[keep]),
        t0=jnp.asarray(t0, dtype),
        duration=jnp.asarray(max(float(t_r[-1] - t_r[0]), slow), dtype),
        start=jnp.asarray([offset, drift], dtype),
        kind=kind,
        interpolated=interpolated,
    )


def _side_std(noise, which: str, n: int) -> tuple[float, float]:
    """The largest rotation (rad) and translation (m) std of side ``which`` of ``noise`` (A: the
    robot's poses, B: the sensor's, as stated), floored at ``_NOISE_FLOOR``."""
    if noise is None or bool(noise.is_unspecified):
        return _NOISE_FLOOR, _NOISE_FLOOR
    S = np.asarray(noise.side_covariances(which, n, jnp.float64))
    d = np.sqrt(np.maximum(np.diagonal(S, axis1=-2, axis2=-1), 0.0)).max(axis=0)
    return max(float(d[3:].max()), _NOISE_FLOOR), max(float(d[:3].max()), _NOISE_FLOOR)


def unobservable_reason(
    t_robot, T_robot, t_pairs, noise=None, horizon: float | None = None, check_speed=True
) -> tuple[str, str] | None:
    """Why the data cannot determine the time offset, or ``None`` (module docstring).

    ``t_robot``, ``T_robot``: the robot stream (s, robot clock; ``T_base_gripper``).
    ``t_pairs``: ``(N,)`` robot-clock instants of the pairs (s).
    ``noise``: the ``hecal.NoiseModel`` as stated (its A part is the robot's noise).
    ``horizon``: the displacement horizon of the stillness test (s); default the median
    interval of ``t_pairs`` (the slower stream's period).
    ``check_speed``: also test for a constant angular speed (the cross-correlation start).

    Returns ``(kind, message)`` with ``kind`` ``"stop_and_go"`` or ``"constant_speed"``.

    Stop-and-go: the robot counts as moving at a pair instant when its displacement over
    ``horizon`` centred there, ``d = log(T(t - H/2)^-1 T(t + H/2))``, exceeds the chi-square
    (3 dof, 0.999) quantile of the noise of two robot poses in rotation or in translation;
    fewer than :data:`MIN_MOVING` moving instants is stop-and-go. Constant speed: the angular
    speed of the robot stream over the pairs' span (``hecal.data.pairing.angular_speed``) varies by
    less than :data:`CONSTANT_SPEED_CV` of its mean.
    """
    t_r, T_r = check_stream(t_robot, T_robot, "robot stream")
    tp = np.sort(np.asarray(t_pairs, dtype=np.float64))
    H = float(np.median(np.diff(tp))) if horizon is None else float(horizon)
    s_rot, s_trans = _side_std(noise, "A", tp.shape[0])
    P0, v0 = interpolate_poses(t_r, T_r, tp - 0.5 * H)
    P1, v1 = interpolate_poses(t_r, T_r, tp + 0.5 * H)
    d = numpy_log(numpy_inverse(P0) @ P1)
    from scipy.stats import chi2  # scipy.stats costs a second to import

    q = chi2.ppf(_MOVING_QUANTILE, 3)
    moving = (np.sum(d[:, 3:] ** 2, -1) > 2 * q * s_rot**2) | (
        np.sum(d[:, :3] ** 2, -1) > 2 * q * s_trans**2
    )
    moving &= v0 & v1
    n, n_moving = tp.shape[0], int(moving.sum())
    if n_moving < MIN_MOVING:
        return (
            "stop_and_go",
            f"stop-and-go data: the robot is still (within its stated noise, {s_rot:.2g} rad / "
            f"{s_trans:.2g} m) at {n - n_moving} of the {n} paired instants, so a shift of the "
            "time offset changes no residual and the offset is not determined by the data",
        )
    if check_speed:
        lo, hi = tp[0], tp[-1]
        inside = (t_r >= lo - H) & (t_r <= hi + H)
        if inside.sum() >= 3:
            tau, w = angular_speed(t_r[inside], T_r[inside], H / 4, horizon=H)
            w = w[np.isfinite(w)]
            if w.size >= 3 and w.mean() > 0 and w.std() < CONSTANT_SPEED_CV * w.mean():
                return (
                    "constant_speed",
                    f"constant angular speed: |omega| = {w.mean():.4g} rad/s varies by "
                    f"{w.std() / w.mean():.2%} over the record (below "
                    f"{CONSTANT_SPEED_CV:.0%}), so the cross-correlation of angular speeds has "
                    "no feature to align and the offset is not determined by it",
                )
    return None
