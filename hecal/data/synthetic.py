"""Synthetic hand-eye / robot-world problems with a known truth, pure JAX (jit / vmap friendly).

Noise convention, shared by the whole package (``hecal.NoiseModel`` uses the same): a measured pose
is the true pose perturbed on the right by a Gaussian tangent vector,

   T_measured = T_true @ exp(xi),  xi = (rho, omega),  rho ~ N(0, s_t^2 I3),  omega ~ N(0, s_r^2 I3)

(jaxlie order: translation first). Robot poses ``A_i = T_r_h(i)`` and tracker poses
``B_i = T_c_e(i) = Z^-1 A_i X`` are generated so that ``A_i X = Z B_i`` holds exactly before noise.

The default scene is the seed's rig: a TX90 flange about 0.7 m from the base, a marker cluster
about 0.15 m from the flange, a Polaris about 1.5 m from the robot base.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from robocal.lie import inverse
from robocal.se3 import exp  # the lean matrix forms: fuse under vmap (same maps as jaxlie)
from robocal.se3 import mm as _mm

__all__ = [
    "SyntheticProblem",
    "random_pose",
    "perturb",
    "sample_problem",
    "SyntheticStreams",
    "STREAM_MOTIONS",
    "sample_streams",
]


class SyntheticProblem(NamedTuple):
    """Measured and true poses of one problem. Shapes: ``A, B, A_true, B_true`` ``(N, 4, 4)``."""

    A: Float[Array, "N 4 4"]
    B: Float[Array, "N 4 4"]
    X: Float[Array, "4 4"]
    Z: Float[Array, "4 4"]
    A_true: Float[Array, "N 4 4"]
    B_true: Float[Array, "N 4 4"]


def _ball_rotation_vectors(key: PRNGKeyArray, n: int, max_angle) -> Float[Array, "n 3"]:
    """Rotation vectors with uniformly random axes and angles uniform in ``[0, max_angle]``."""
    k1, k2 = jax.random.split(key)
    axis = jax.random.normal(k1, (n, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    angle = jax.random.uniform(k2, (n, 1)) * max_angle
    return axis * angle


def random_pose(
    key: PRNGKeyArray, max_angle=jnp.pi, trans_scale=1.0, shape: tuple[int, ...] = ()
) -> Float[Array, "... 4 4"]:
    """Random rigid transforms: angle uniform in [0, max_angle], translation N(0, scale^2)."""
    n = int(jnp.prod(jnp.array(shape))) if shape else 1
    k1, k2 = jax.random.split(key)
    w = _ball_rotation_vectors(k1, n, max_angle)
    t = trans_scale * jax.random.normal(k2, (n, 3))
    # exp((t, w)) would couple t to w through the SE(3) Jacobian; set the translation directly.
    T = exp(jnp.concatenate([jnp.zeros_like(t), w], axis=-1))
    T = T.at[:, :3, 3].set(t)
    return T.reshape(shape + (4, 4)) if shape else T[0]


def perturb(key: PRNGKeyArray, T: Float[Array, "... 4 4"], rot_std, trans_std):
    """Right-perturb poses: ``T @ exp(xi)``, ``xi = (N(0, trans_std^2), N(0, rot_std^2))``.

    ``rot_std`` and ``trans_std`` are scalars or arrays broadcastable to ``T.shape[:-2]``.
    """
    xi = jax.random.normal(key, T.shape[:-2] + (6,))
    scale = jnp.concatenate(
        [
            jnp.broadcast_to(jnp.asarray(trans_std)[..., None], T.shape[:-2] + (3,)),
            jnp.broadcast_to(jnp.asarray(rot_std)[..., None], T.shape[:-2] + (3,)),
        ],
        axis=-1,
    )
    return _mm(T, exp(xi * scale))


def sample_problem(
    key: PRNGKeyArray,
    n_poses: int,
    rot_range=0.5236,  # 30 deg
    trans_range=0.2,
    rot_A=0.0,
    trans_A=0.0,
    rot_B=0.0,
    trans_B=0.0,
    X: Float[Array, "4 4"] | None = None,
    Z: Float[Array, "4 4"] | None = None,
) -> SyntheticProblem:
    """One synthetic problem of the seed's rig.

    Robot poses: a nominal flange pose 0.7 m in front of the base, right-multiplied by rotations of
    angle uniform in ``[0, rot_range]`` about random axes and translations uniform in a cube of
    side ``2 * trans_range`` (m). ``X`` (hand to markers) and ``Z`` (base to tracker) are random
    unless given. Noise as in the module docstring, on A (robot) and B (tracker).
    """
    kX, kZ, kR, kT, kA, kB = jax.random.split(key, 6)
    if X is None:
        X = random_pose(kX, jnp.pi, 0.1)
    if Z is None:
        Z = random_pose(kZ, jnp.pi, 0.0)
        Z = Z.at[:3, 3].set(jnp.array([1.5, 0.3, 0.4]))
    nominal = jnp.eye(4).at[:3, 3].set(jnp.array([0.7, 0.0, 0.5]))
    w = _ball_rotation_vectors(kR, n_poses, rot_range)
    t = trans_range * jax.random.uniform(kT, (n_poses, 3), minval=-1.0, maxval=1.0)
    motion = exp(jnp.concatenate([jnp.zeros_like(t), w], axis=-1)).at[:, :3, 3].set(t)
    A_true = _mm(nominal, motion)
    B_true = _mm(_mm(inverse(Z), A_true), X)
    A = perturb(kA, A_true, rot_A, trans_A)
    B = perturb(kB, B_true, rot_B, trans_B)
    return SyntheticProblem(A=A, B=B, X=X, Z=Z, A_true=A_true, B_true=B_true)


# ------------------------------------------------------------------------ timestamped streams


class SyntheticStreams(NamedTuple):
    """Two timestamped pose streams of the seed's rig with a known clock relation.

    ``t_robot (M,)``, ``T_base_gripper (M, 4, 4)``: the robot stream (robot clock);
    ``t_sensor (N,)``, ``T_sensor (N, 4, 4)``: the tracker's ``T_cam_target`` stamped on its own
    clock, ``t_sensor = t + time_offset + clock_drift (t - t_robot[0])`` for the robot-clock
    instant ``t`` (``t_true``) at which each was taken; ``X = T_gripper_target``,
    ``Z = T_base_cam`` (eye-to-hand).
    """

    t_robot: np.ndarray
    T_base_gripper: np.ndarray
    t_sensor: np.ndarray
    T_sensor: np.ndarray
    t_true: np.ndarray
    X: np.ndarray
    Z: np.ndarray
    time_offset: float
    clock_drift: float


#: the motions :func:`sample_streams` simulates
STREAM_MOTIONS = ("varying", "stop_and_go", "constant_speed")


def sample_streams(
    seed: int,
    duration: float = 30.0,
    robot_rate: float = 250.0,
    sensor_rate: float = 20.0,
    sensor_jitter: float = 0.002,
    time_offset: float = 0.05,
    clock_drift: float = 0.0,
    rot_A: float = 0.0,
    trans_A: float = 0.0,
    rot_B: float = 0.0,
    trans_B: float = 0.0,
    rot_range: float = 0.1745,
    trans_range: float = 0.05,
    motion: str = "varying",
    margin: float = 1.0,
) -> SyntheticStreams:
    """Simulated robot and tracker streams of the knee rig (numpy, for the time model's studies).

    The flange moves about the nominal pose of :func:`sample_problem` by
    ``exp(xi(t))``; ``motion``:

    * ``"varying"``: each of the six tangent components a sum of three sines of random phase at
      0.05-0.4 Hz, scaled to ``rot_range`` (rad) and ``trans_range`` (m): the angular speed
      speeds up and slows down;
    * ``"stop_and_go"``: rests of 1.5 s at random poses of that range, joined by 1.5 s smoothstep
      moves; the tracker keeps only the samples taken at rest (0.2 s clear of each move);
    * ``"constant_speed"``: a constant body twist (0.3 rad/s, 0.02 m/s).

    The robot samples at ``robot_rate`` (Hz) over ``[-margin, duration + margin]`` s of its
    clock; the tracker at ``sensor_rate`` over ``(0, duration)``, each instant off its nominal
    grid point by ``N(0, sensor_jitter^2)`` (s; the instants are irregular, their stamps exact on
    the tracker's clock), stamped by the clock relation of :class:`SyntheticStreams`. Noise: right
    perturbations of std ``rot_*`` (rad) and ``trans_*`` (m) per axis, A on the robot poses, B on
    the tracker's, as ``hecal.NoiseModel`` states them.
    """
    if motion not in STREAM_MOTIONS:
        raise ValueError(f"motion={motion!r}; use one of {', '.join(STREAM_MOTIONS)}.")
    from robocal.se3 import numpy_exp, numpy_inverse

    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    kX, kZ = jax.random.split(key)
    X = np.array(random_pose(kX, jnp.pi, 0.1), np.float64)
    Z = np.array(random_pose(kZ, jnp.pi, 0.0), np.float64)
    Z[:3, 3] = [1.5, 0.3, 0.4]
    nominal = np.eye(4)
    nominal[:3, 3] = [0.7, 0.0, 0.5]
    scale = np.array([trans_range] * 3 + [rot_range] * 3)

    if motion == "varying":
        f = rng.uniform(0.05, 0.4, (3, 6))
        ph = rng.uniform(0, 2 * np.pi, (3, 6))
        amp = scale / 3.0

        def xi(t):
            return (amp * np.sin(2 * np.pi * f * t[:, None, None] + ph)).sum(1)

    elif motion == "stop_and_go":
        n_st = int(np.ceil((duration + 2 * margin) / 3.0)) + 2
        stations = rng.uniform(-1, 1, (n_st, 6)) * scale
        t_st = -margin + 3.0 * np.arange(n_st)  # each rest starts here, its move 1.5 s later

        def xi(t):
            k = np.clip(np.floor((t - t_st[0]) / 3.0).astype(int), 0, n_st - 2)
            u = np.clip((t - t_st[k] - 1.5) / 1.5, 0.0, 1.0)
            u = u * u * (3 - 2 * u)
            return stations[k] + u[:, None] * (stations[k + 1] - stations[k])

    else:
        twist = np.array([0.02, 0.0, 0.0, 0.0, 0.3, 0.0])

        def xi(t):
            return t[:, None] * twist

    def trajectory(t):
        return nominal @ numpy_exp(xi(t))

    t_robot = np.arange(-margin, duration + margin, 1.0 / robot_rate)
    t0 = t_robot[0]
    n_s = int(round(duration * sensor_rate))
    # a fixed count for a given duration and rate (the shapes of a Monte Carlo stay the same)
    t_true = np.sort(np.arange(1, n_s) / sensor_rate + rng.normal(0, sensor_jitter, n_s - 1))
    if motion == "stop_and_go":
        phase = np.mod(t_true - t_st[0], 3.0)
        t_true = t_true[(phase > 0.2) & (phase < 1.3)]
    A_true = trajectory(t_robot)
    B_true = numpy_inverse(Z) @ trajectory(t_true) @ X

    def noisy(T, rot, trans):
        sd = np.array([trans] * 3 + [rot] * 3)
        return T @ numpy_exp(rng.normal(size=(T.shape[0], 6)) * sd)

    return SyntheticStreams(
        t_robot=t_robot,
        T_base_gripper=noisy(A_true, rot_A, trans_A),
        t_sensor=t_true + time_offset + clock_drift * (t_true - t0),
        T_sensor=noisy(B_true, rot_B, trans_B),
        t_true=t_true,
        X=X,
        Z=Z,
        time_offset=float(time_offset),
        clock_drift=float(clock_drift),
    )
