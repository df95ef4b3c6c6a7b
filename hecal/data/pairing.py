"""Pairing two pose streams sampled at different instants, by interpolation on SE(3).

A robot controller and a tracker (or camera) log their poses on their own clocks and rates (e.g.
the ethz hand-eye data: hand at 50 Hz, eye at 30 Hz). To build the pairs ``(A_i, B_i)`` of
``A_i X = Z B_i``, one stream is interpolated at the instants of the other.

Interpolation is geodesic with the left-invariant (body-frame) metric: between samples ``T_k`` at
``t_k`` and ``T_{k+1}`` at ``t_{k+1}``,

    T(t) = T_k exp(s log(T_k^-1 T_{k+1})),   s = (t - t_k) / (t_{k+1} - t_k),

i.e. the motion between samples is taken as a constant body twist (exact on such trajectories).
``exp`` / ``log`` are jaxlie's SE(3) maps (tangent ``(rho, omega)``), written here in closed form
in numpy: this runs once at the data boundary on concrete arrays, where a jitted version would
cost seconds of compilation per process for no gain (the tests check it against jaxlie).
Instants outside the stream, or inside a gap between two samples longer than ``max_gap``, are
not interpolated.

:class:`PoseSpline` is the smooth interpolant of the time model (``hecal.data.timing``): a
cumulative cubic Hermite curve on SE(3), C1 in time, whose derivative JAX takes, so that residuals
built on it are differentiable in the instants where it is evaluated.

Time offsets follow one convention everywhere here: ``time_offset`` is added to the time stamps of
stream ``b`` to express them on the clock of stream ``a``: the ``b`` sample stamped ``t_b`` was
taken at ``t_b + time_offset`` on ``a``'s clock.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from robocal.lie import check_poses
from robocal.se3 import (
    compose,
    exp_rt,
    numpy_exp,
    numpy_inverse,
    numpy_log,
    pose,
    rotation_vectors,
)

__all__ = [
    "PairedPoses",
    "TimeOffsetEstimate",
    "interpolate_poses",
    "pair_streams",
    "angular_speed",
    "estimate_time_offset",
    "PoseSpline",
    "check_stream",
]

#: default gap threshold, as a multiple of the stream's median sampling interval
GAP_FACTOR = 5.0


def _geodesic_np(T0: np.ndarray, T1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``T0 exp(s log(T0^-1 T1))``, batched (numpy: no compilation at the data boundary)."""
    R0t = np.swapaxes(T0[..., :3, :3], -1, -2)
    D = np.zeros_like(T0)
    D[..., :3, :3] = R0t @ T1[..., :3, :3]
    D[..., :3, 3] = np.einsum("...ij,...j->...i", R0t, T1[..., :3, 3] - T0[..., :3, 3])
    D[..., 3, 3] = 1.0
    return T0 @ numpy_exp(s[..., None] * numpy_log(D))


def check_stream(t, poses, name: str):
    """Validate a timestamped pose stream (boundary): times ``(N,)`` strictly increasing and
    finite, ``N >= 2`` poses ``(N, 4, 4)``; returns them as numpy arrays."""
    t = np.asarray(t, dtype=np.float64)
    T = check_poses(poses, name)
    if t.ndim != 1 or T.ndim != 3 or T.shape[0] != t.shape[0]:
        raise ValueError(
            f"{name}: times of shape {t.shape} and poses of shape {T.shape} do not match; "
            "expected t (N,) and poses (N, 4, 4)."
        )
    if t.shape[0] < 2:
        raise ValueError(f"{name}: at least 2 samples are needed to interpolate, got {t.shape[0]}.")
    if not np.isfinite(t).all():
        raise ValueError(f"{name}: the times contain NaN or infinity.")
    if (np.diff(t) <= 0).any():
        k = int(np.argwhere(np.diff(t) <= 0)[0, 0])
        raise ValueError(
            f"{name}: times must increase strictly (sample {k + 1}: {t[k]!r} then {t[k + 1]!r}). "
            "Sort the stream and drop repeated samples "
            "(hecal.data.io.read_pose_csv(..., sort=True))."
        )
    return t, T


def _max_gap(t: np.ndarray, max_gap) -> float:
    if max_gap is None:
        return GAP_FACTOR * float(np.median(np.diff(t)))
    return float(max_gap)


def interpolate_poses(
    t: Float[np.ndarray, " N"],
    poses: Float[np.ndarray, "N 4 4"],
    t_query: Float[np.ndarray, " M"],
    max_gap: float | None = None,
):
    """Interpolate a pose stream at the instants ``t_query`` (geodesic on SE(3), module docstring).

    ``t``: strictly increasing sample times ``(N,)`` (s).
    ``poses``: ``(N, 4, 4)`` poses ``T_a_b(t)``.
    ``t_query``: ``(M,)`` instants (same clock as ``t``).
    ``max_gap``: no interpolation across two samples further apart than this (s); default
    ``5 x`` the median sampling interval.

    Returns ``(poses_q, valid)``: ``(M, 4, 4)`` poses and an ``(M,)`` boolean mask; where
    ``valid`` is False (outside ``[t[0], t[-1]]`` or inside a longer gap) the pose is the identity
    and must not be used.
    """
    t, T = check_stream(t, poses, "poses")
    tq = np.asarray(t_query, dtype=np.float64).reshape(-1)
    gap = _max_gap(t, max_gap)
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)
    dt = t[k + 1] - t[k]
    s = (tq - t[k]) / dt
    valid = np.isfinite(tq) & (tq >= t[0]) & (tq <= t[-1]) & (dt <= gap)
    out = np.broadcast_to(np.eye(4, dtype=T.dtype), (tq.shape[0], 4, 4)).copy()
    idx = np.flatnonzero(valid)
    out[idx] = _geodesic_np(T[k[idx]], T[k[idx] + 1], s[idx].astype(T.dtype))
    return out, valid


class PairedPoses(NamedTuple):
    """Matched samples of two streams: ``A[i]`` and ``B[i]`` were taken at ``t[i]`` (a's clock)."""

    t: np.ndarray
    A: np.ndarray
    B: np.ndarray


def pair_streams(
    t_a,
    poses_a,
    t_b,
    poses_b,
    time_offset: float = 0.0,
    max_gap: float | None = None,
) -> PairedPoses:
    """Pair stream ``a`` with stream ``b`` by interpolating ``a`` at the instants of ``b``.

    The ``b`` sample stamped ``t_b`` is paired with ``a`` interpolated at ``t_b + time_offset``
    (``a``'s clock). Samples of ``b`` outside ``a``'s time range, or in a gap of ``a`` longer than
    ``max_gap`` (default ``5 x`` its median sampling interval), are dropped. Interpolate the
    faster stream (pass it as ``a``): its samples are closer together.

    Raises ``ValueError`` when the two time ranges do not overlap (both ranges are given, with the
    offset), or when no sample can be paired.

    Returns :class:`PairedPoses` ``(t, A, B)``, ``A`` from stream ``a``, ``B`` from stream ``b``.
    """
    t_a, T_a = check_stream(t_a, poses_a, "stream a")
    t_b, T_b = check_stream(t_b, poses_b, "stream b")
    if not np.isfinite(time_offset):
        raise ValueError(f"time_offset must be finite, got {time_offset}.")
    tq = t_b + float(time_offset)
    if tq[-1] < t_a[0] or tq[0] > t_a[-1]:
        raise ValueError(
            f"the two pose streams do not overlap in time: stream a spans [{t_a[0]:.6f}, "
            f"{t_a[-1]:.6f}] s, stream b spans [{t_b[0]:.6f}, {t_b[-1]:.6f}] s"
            + (f" (shifted by time_offset = {time_offset:g} s)" if time_offset else "")
            + ". Check that the files belong to the same recording and that both use the same "
            "time unit and epoch (or pass the right time_offset)."
        )
    A, valid = interpolate_poses(t_a, T_a, tq, max_gap)
    if not valid.any():
        raise ValueError(
            "no sample of stream b falls inside stream a without a gap longer than max_gap = "
            f"{_max_gap(t_a, max_gap):g} s; increase max_gap or check the streams."
        )
    return PairedPoses(t=tq[valid], A=A[valid], B=T_b[valid])


def angular_speed(t, poses, dt: float, horizon: float | None = None):
    """Angular speed magnitude (rad/s) of a pose stream, on a uniform grid of step ``dt``.

    ``|omega|(tau) = angle(T(tau)^-1 T(tau + h)) / h`` with ``h = horizon`` (default ``6 dt``:
    a longer horizon averages out measurement noise, a shorter one keeps sharper features),
    the stream interpolated on SE(3). The magnitude does not depend on the frames: it is the same
    for the hand in the base and for a camera rigidly on it, whichever way the poses map, which is
    what makes it usable to align two streams before ``X`` is known.

    Returns ``(tau, speed)``, both ``(M,)``; grid points across gaps are NaN.
    """
    t, T = check_stream(t, poses, "poses")
    h = 6.0 * dt if horizon is None else float(horizon)
    tau = np.arange(t[0], t[-1] - h, dt)
    P0, v0 = interpolate_poses(t, T, tau)
    P1, v1 = interpolate_poses(t, T, tau + h)
    rel = np.swapaxes(P0[:, :3, :3], -1, -2) @ P1[:, :3, :3]
    speed = np.linalg.norm(rotation_vectors(rel), axis=-1) / h
    return tau, np.where(v0 & v1, speed, np.nan)


class TimeOffsetEstimate(NamedTuple):
    """Result of :func:`estimate_time_offset`.

    Attributes:
        offset: the estimate (s), in the convention of :func:`pair_streams`.
        correlation: Pearson correlation of the angular speeds at ``offset`` (1 = perfect).
        offsets: ``(K,)`` offsets tried on the grid (s).
        correlations: ``(K,)`` correlation at each.
    """

    offset: float
    correlation: float
    offsets: np.ndarray
    correlations: np.ndarray


def estimate_time_offset(
    t_a,
    poses_a,
    t_b,
    poses_b,
    search: float = 1.0,
    dt: float | None = None,
    horizon: float | None = None,
    min_overlap: float = 0.5,
) -> TimeOffsetEstimate:
    """Estimate the clock offset between two pose streams of the same rigid motion.

    Method (simple and frame-free): both streams give the angular speed magnitude ``|omega|(t)``
    of the moving body (:func:`angular_speed`; equal for ``A`` and ``B`` since ``A_ij`` and
    ``B_ij = X^-1 A_ij X`` rotate by the same angle). The offset maximises the Pearson correlation
    of ``|omega_a|(t_b + offset)`` with ``|omega_b|(t_b)``, over a grid of offsets of step ``dt``
    in ``[-search, search]``; the peak is refined by fitting a parabola through the best grid
    point and its two neighbours (sub-step resolution).

    It needs the motion to speed up and slow down (a stop-and-go or varying trajectory); a
    constant angular speed has no feature to align. Check ``correlation`` (close to 1 when the
    streams agree).

    ``t_a``, ``poses_a``, ``t_b``, ``poses_b``: the two streams (times in s, poses ``(N, 4, 4)``).
    ``search``: largest offset magnitude tried (s).
    ``dt``: grid step (s); default the larger of the two median sampling intervals.
    ``horizon``: finite-difference horizon of the angular speed; default ``6 dt`` (0.2 s on
    the ethz data, where the camera poses are too noisy for a 2-sample difference).
    ``min_overlap``: fraction of ``b``'s samples that must overlap ``a`` at an offset for it to
    be scored.

    Returns :class:`TimeOffsetEstimate`.
    """
    t_a, T_a = check_stream(t_a, poses_a, "stream a")
    t_b, T_b = check_stream(t_b, poses_b, "stream b")
    if dt is None:
        dt = float(max(np.median(np.diff(t_a)), np.median(np.diff(t_b))))
    tau_a, w_a = angular_speed(t_a, T_a, dt, horizon)
    tau_b, w_b = angular_speed(t_b, T_b, dt, horizon)
    offsets = np.arange(-np.floor(search / dt), np.floor(search / dt) + 1) * dt
    ok_a = np.isfinite(w_a)
    corr = np.full(offsets.shape, -np.inf)
    for i, off in enumerate(offsets):
        tq = tau_b + off
        inside = (tq >= tau_a[0]) & (tq <= tau_a[-1]) & np.isfinite(w_b)
        if inside.sum() < max(3, min_overlap * tau_b.shape[0]):
            continue
        # linear interpolation of a's speed; a grid point next to a NaN (gap) is dropped
        wa = np.interp(tq[inside], tau_a[ok_a], w_a[ok_a])
        wb = w_b[inside]
        if wa.std() == 0 or wb.std() == 0:
            continue
        corr[i] = np.corrcoef(wa, wb)[0, 1]
    if not np.isfinite(corr).any():
        raise ValueError(
            f"cannot estimate the time offset: the streams span [{t_a[0]:.6f}, {t_a[-1]:.6f}] s "
            f"and [{t_b[0]:.6f}, {t_b[-1]:.6f}] s and overlap by less than {min_overlap:.0%} of "
            f"stream b for every offset in [-{search:g}, {search:g}] s, or do not rotate."
        )
    k = int(np.argmax(corr))
    best = float(offsets[k])
    if 0 < k < len(offsets) - 1 and np.isfinite(corr[k - 1]) and np.isfinite(corr[k + 1]):
        c0, c1, c2 = corr[k - 1], corr[k], corr[k + 1]
        denom = c0 - 2 * c1 + c2
        if denom < 0:
            best += 0.5 * dt * (c0 - c2) / denom
    return TimeOffsetEstimate(
        offset=best, correlation=float(corr[k]), offsets=offsets, correlations=corr
    )


class PoseSpline(eqx.Module):
    r"""A C1 interpolant of a pose stream on SE(3): cumulative cubic Hermite segments.

    Between samples ``T_k`` at ``t_k`` and ``T_{k+1}`` at ``t_{k+1}`` (``h = t_{k+1} - t_k``,
    ``s = (t - t_k) / h``), the cubic Bezier curve in the cumulative form of Kim, Kim & Shin
    (SIGGRAPH 1995, "A general construction scheme for unit quaternion curves"),

        T(t) = T_k exp(b1(s) w1) exp(b2(s) w2) exp(b3(s) w3),
        b1 = 1 - (1 - s)^3,  b2 = 3 s^2 - 2 s^3,  b3 = s^3,

    with the control twists ``w1 = h v_k / 3``, ``w3 = h v_{k+1} / 3`` and
    ``w2 = log(exp(w1)^-1 T_k^-1 T_{k+1} exp(w3)^-1)``. ``b1 = b2 = b3 = 1`` at ``s = 1`` makes
    ``T(t_{k+1}) = T_{k+1}``; at ``s = 0`` only ``b1' = 3`` and at ``s = 1`` only ``b3' = 3`` are
    nonzero, so the body velocity ``T^-1 dT/dt`` is ``v_k`` at ``t_k`` and ``v_{k+1}`` at
    ``t_{k+1}``, the same on both sides of a sample: the curve interpolates the samples and is
    C1. The knot velocities ``v_k`` are the three-point derivative of the body-frame chart,
    ``xi_+- = log(T_k^-1 T_{k+-1})`` at ``+h_k`` and ``-h_{k-1}``:
    ``v_k = (h_{k-1}^2 xi_+ - h_k^2 xi_-) / (h_{k-1} h_k (h_{k-1} + h_k))`` (exact for a constant
    twist, second order otherwise; one-sided at the two ends), so a smooth trajectory is
    reproduced to ``O(h^3)``. Cumulative B-splines on SE(3) (Lovegrove et al. 2013; Kalibr,
    Furgale et al. 2013) are C2 but approximate the samples instead of passing through them.

    A noisy fast stream can be smoothed first (:meth:`fit` with ``window > 1``: a local
    quadratic fit per knot, then the same curve through the smoothed knots).

    The segments are built once in numpy (:meth:`fit`); evaluation (``spline(t)``) is pure JAX,
    jit / vmap / grad friendly. Instants outside ``[t_0, t_last]`` are clamped to the ends.

    Attributes:
        t: ``(K,)`` segment start times (s); ``h``: ``(K,)`` segment lengths (s).
        T0: ``(K, 4, 4)`` pose at each segment start; ``w``: ``(K, 3, 6)`` control twists
            ``w1, w2, w3`` (jaxlie order: m, rad).
    """

    t: Float[Array, " K"]
    h: Float[Array, " K"]
    T0: Float[Array, "K 4 4"]
    w: Float[Array, "K 3 6"]

    @classmethod
    def fit(
        cls,
        t: Float[np.ndarray, " N"],
        poses: Float[np.ndarray, "N 4 4"],
        window: int = 1,
    ) -> PoseSpline:
        """The spline of the samples ``poses`` at strictly increasing times ``t`` (s).

        ``window = 1`` passes through the samples, with the three-point knot velocities of the
        class docstring. ``window = m > 1`` first smooths each knot by a local quadratic fit
        (Savitzky-Golay, in the chart ``log(T_k^-1 T_j)`` of the knot) over the ``2m + 1``
        samples around it: knot pose ``T_k exp(c0)``, velocity ``c1``. For a stream sampled much
        faster than it moves, with independent noise per sample (a robot controller's log), the
        finite-difference velocity of noisy samples is mostly noise (``sigma / h``); the
        quadratic fit cuts its standard deviation by about ``m^1.5 / 1.7`` and leaves motion
        below ``1 / (m h)`` Hz untouched to ``O((m h)^4)``.
        """
        t, T = check_stream(t, poses, "poses")
        if not isinstance(window, int | np.integer) or window < 1:
            raise ValueError(f"window must be an int >= 1 (samples each side), got {window!r}.")
        h = np.diff(t)
        n = T.shape[0]
        Tinv = numpy_inverse(T)
        if window == 1 or n < 3:
            fwd = numpy_log(Tinv[:-1] @ T[1:])  # xi_+ of knot k (k < N - 1)
            bwd = numpy_log(Tinv[1:] @ T[:-1])  # xi_- of knot k (k > 0)
            v = np.empty((n, 6), dtype=T.dtype)
            v[0], v[-1] = fwd[0] / h[0], -bwd[-1] / h[-1]
            a, b = h[:-1, None], h[1:, None]  # h_{k-1}, h_k of the inner knots
            v[1:-1] = (a**2 * fwd[1:] - b**2 * bwd[:-1]) / (a * b * (a + b))
        else:
            # normal equations of the weighted quadratic fit per knot, over the offsets d
            G = np.zeros((n, 3, 3))
            rhs = np.zeros((n, 3, 6))
            k = np.arange(n)
            for d in range(-window, window + 1):
                j = k + d
                ok = (j >= 0) & (j < n)
                kk, jj = k[ok], j[ok]
                tau = t[jj] - t[kk]
                basis = np.stack([np.ones_like(tau), tau, tau * tau], -1)  # (m, 3)
                G[kk] += basis[:, :, None] * basis[:, None, :]
                xi = np.zeros((kk.shape[0], 6)) if d == 0 else numpy_log(Tinv[kk] @ T[jj])
                rhs[kk] += basis[:, :, None] * xi[:, None, :]
            c = np.linalg.solve(G, rhs)  # (n, 3, 6): c0, c1, c2 per knot
            T = T @ numpy_exp(c[:, 0])
            Tinv = numpy_inverse(T)
            v = c[:, 1]
        w1 = h[:, None] * v[:-1] / 3.0
        w3 = h[:, None] * v[1:] / 3.0
        mid = numpy_inverse(numpy_exp(w1)) @ Tinv[:-1] @ T[1:] @ numpy_exp(-w3)
        w = np.stack([w1, numpy_log(mid), w3], axis=1)
        return cls(
            t=jnp.asarray(t[:-1]), h=jnp.asarray(h), T0=jnp.asarray(T[:-1]), w=jnp.asarray(w)
        )

    @property
    def span(self) -> tuple[float, float]:
        """``(t_0, t_last)`` of the samples (s)."""
        return float(self.t[0]), float(self.t[-1] + self.h[-1])

    def __call__(self, tq: Float[Array, " M"]) -> Float[Array, "M 4 4"]:
        """The poses at the instants ``tq`` (s, the stream's clock); differentiable in ``tq``."""
        tq = jnp.clip(tq, self.t[0], self.t[-1] + self.h[-1])
        k = jnp.clip(jnp.searchsorted(self.t, tq, side="right") - 1, 0, self.t.shape[0] - 1)
        s = (tq - self.t[k]) / self.h[k]
        b = jnp.stack([1 - (1 - s) ** 3, s * s * (3 - 2 * s), s**3], -1)  # (M, 3)
        w = self.w[k]
        R, p = self.T0[k, :3, :3], self.T0[k, :3, 3]
        for j in range(3):
            R, p = compose(R, p, *exp_rt(b[:, j, None] * w[:, j]))
        return pose(R, p)
