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
from jaxtyping import Array, Float, PRNGKeyArray

from .lie import inverse
from .se3 import exp  # the lean matrix forms: fuse under vmap (same maps as jaxlie)
from .se3 import mm as _mm

__all__ = ["SyntheticProblem", "random_pose", "perturb", "sample_problem"]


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
