"""Physically consistent inertial parameters: pseudo-inertia and its log-Cholesky chart.

A rigid body's ten inertial parameters about the link frame origin, in the order of
docs/conventions.md, ``pi = [m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with
``h = m c``, are physically realisable (a non-negative mass density exists that has them) if
and only if the 4x4 *pseudo-inertia*

    J = [[Sigma, h], [h^T, m]],   Sigma = 1/2 tr(I) 1_3 - I   (the second moment of the density)

is positive (semi)definite (Wensing, Kim and Slotine, RA-L 2018). Rucker and Wensing
(RA-L 2022, "Smooth parameterization of rigid-body inertia") write every positive definite J as

    J = U U^T,  U = e^alpha [[e^d1, s12, s13, t1],
                             [0,    e^d2, s23, t2],
                             [0,    0,    e^d3, t3],
                             [0,    0,    0,    1 ]]

with ``theta = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3)`` free in R^10: a smooth bijection
between R^10 and the PD pseudo-inertias (the mass is ``e^(2 alpha)``). An unconstrained
optimiser over theta therefore only ever sees physically consistent bodies.

Conventions: ``theta`` is stored in that order (the paper's), inertial vectors in Pinocchio's
order above. Non-negative friction coefficients use ``softplus`` (smooth, linear for large
arguments, so the least-squares problem keeps its scale).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "pseudo_inertia",
    "inertial_from_pseudo_inertia",
    "log_cholesky_to_inertial",
    "inertial_to_log_cholesky",
    "pseudo_inertia_eigenvalues",
    "is_physically_consistent",
    "softplus",
    "softplus_inverse",
]


def pseudo_inertia(pi: Float[Array, "... 10"]) -> Float[Array, "... 4 4"]:
    """The pseudo-inertia ``J = [[1/2 tr(I) 1 - I, h], [h^T, m]]`` of inertial vectors ``pi``."""
    pi = jnp.asarray(pi)
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = jnp.moveaxis(pi, -1, 0)
    half_trace = 0.5 * (ixx + iyy + izz)
    row0 = jnp.stack([half_trace - ixx, -ixy, -ixz, hx], -1)
    row1 = jnp.stack([-ixy, half_trace - iyy, -iyz, hy], -1)
    row2 = jnp.stack([-ixz, -iyz, half_trace - izz, hz], -1)
    row3 = jnp.stack([hx, hy, hz, m], -1)
    return jnp.stack([row0, row1, row2, row3], -2)


def inertial_from_pseudo_inertia(J: Float[Array, "... 4 4"]) -> Float[Array, "... 10"]:
    """Inverse of :func:`pseudo_inertia`.

    ``I = tr(Sigma) 1 - Sigma``, ``h = J[:3, 3]``, ``m = J[3, 3]``.
    """
    J = jnp.asarray(J)
    sigma = J[..., :3, :3]
    tr = jnp.trace(sigma, axis1=-2, axis2=-1)
    inertia = tr[..., None, None] * jnp.eye(3, dtype=J.dtype) - sigma
    return jnp.stack(
        [
            J[..., 3, 3],
            J[..., 0, 3],
            J[..., 1, 3],
            J[..., 2, 3],
            inertia[..., 0, 0],
            inertia[..., 0, 1],
            inertia[..., 1, 1],
            inertia[..., 0, 2],
            inertia[..., 1, 2],
            inertia[..., 2, 2],
        ],
        -1,
    )


def _upper_factor(theta: Float[Array, "... 10"]) -> Float[Array, "... 4 4"]:
    alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3 = jnp.moveaxis(jnp.asarray(theta), -1, 0)
    zero = jnp.zeros_like(alpha)
    one = jnp.ones_like(alpha)
    U = jnp.stack(
        [
            jnp.stack([jnp.exp(d1), s12, s13, t1], -1),
            jnp.stack([zero, jnp.exp(d2), s23, t2], -1),
            jnp.stack([zero, zero, jnp.exp(d3), t3], -1),
            jnp.stack([zero, zero, zero, one], -1),
        ],
        -2,
    )
    return jnp.exp(alpha)[..., None, None] * U


def log_cholesky_to_inertial(theta: Float[Array, "... 10"]) -> Float[Array, "... 10"]:
    """Inertial vector of the body whose pseudo-inertia is ``U(theta) U(theta)^T`` (always PD)."""
    U = _upper_factor(theta)
    return inertial_from_pseudo_inertia(U @ jnp.swapaxes(U, -1, -2))


def inertial_to_log_cholesky(pi: Float[Array, "... 10"]) -> Float[Array, "... 10"]:
    """Log-Cholesky coordinates of a body with positive definite pseudo-inertia.

    The upper-triangular factor of ``J = U U^T`` is the lower Cholesky factor of ``J`` with rows
    and columns reversed: with the exchange matrix ``P``, ``P J P = L L^T`` gives ``U = P L P``.
    A pseudo-inertia that is not PD gives NaN (check :func:`is_physically_consistent` first; the
    user-facing callers do).
    """
    J = pseudo_inertia(pi)
    Jr = J[..., ::-1, ::-1]
    L = jnp.linalg.cholesky(Jr)
    U = L[..., ::-1, ::-1]
    u44 = U[..., 3, 3]
    alpha = jnp.log(u44)
    V = U / u44[..., None, None]
    return jnp.stack(
        [
            alpha,
            jnp.log(V[..., 0, 0]),
            jnp.log(V[..., 1, 1]),
            jnp.log(V[..., 2, 2]),
            V[..., 0, 1],
            V[..., 1, 2],
            V[..., 0, 2],
            V[..., 0, 3],
            V[..., 1, 3],
            V[..., 2, 3],
        ],
        -1,
    )


def pseudo_inertia_eigenvalues(pi: Float[Array, "... 10"]) -> Float[Array, "... 4"]:
    """Eigenvalues (ascending) of each pseudo-inertia; all > 0 means physically consistent."""
    return jnp.linalg.eigvalsh(pseudo_inertia(pi))


def is_physically_consistent(pi: Float[Array, "... 10"], rtol: float = 0.0) -> Array:
    """True where the pseudo-inertia is positive definite.

    ``rtol`` asks the smallest eigenvalue to exceed ``rtol`` times the largest (0: strictly > 0).
    """
    ev = pseudo_inertia_eigenvalues(pi)
    return ev[..., 0] > rtol * ev[..., -1]


def softplus(x: Array) -> Array:
    """``log(1 + e^x)``, the smooth map R -> (0, inf) used for friction coefficients."""
    return jax.nn.softplus(x)


def softplus_inverse(y: Array) -> Array:
    """Inverse of :func:`softplus` for ``y > 0``: ``log(expm1(y))``, stable for large ``y``."""
    y = jnp.asarray(y)
    return y + jnp.log(-jnp.expm1(-y))
