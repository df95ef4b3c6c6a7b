"""Transmissions between motors and joints: gear ratios and coupling (e.g. a coupled wrist).

A robot's motors drive its joints through gears, and on some arms through each other: on Staubli
arms (RX and TX families, the TX90 among them) the motor of axis 6 is mounted before axis 5, so it
turns when joint 5 moves. Positions, velocities and accelerations map linearly,

    qd_m = T qd,    T = diag(r) C,                                       (motor rad/s)

with ``r`` the gear ratio of each motor (motor turns per turn of its own joint) and ``C`` the unit-
diagonal coupling matrix: ``(C qd)_k`` is motor ``k``'s speed seen from its own joint (rad/s),
``C[k, j]`` the turns of joint ``j`` that make it turn as one turn of its own joint. The power
balance ``tau^T qd = tau_m^T qd_m`` gives the torques,

    tau = T^T tau_m,    tau_m = T^-T tau.                                  (joint N m, motor N m)

Rotor inertia and friction act at the motor. Motor ``k`` with rotor inertia ``J_k`` (kg m^2 at the
motor) adds ``T^T e_k e_k^T T qdd J_k`` to the joint torques, its friction
``T^T e_k f_k((T qd)_k)`` (Khalil and Dombre, "Modeling, identification and control of robots",
2002, sec. 9.3 on transmissions; Gautier and Khalil's identification models use the same motor
terms). These are the columns :func:`motor_columns` maps from per-motor bases; without a
transmission (``T = 1``) they are the usual joint-side rotor inertia and friction columns.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["Transmission", "motor_columns"]


class Transmission(eqx.Module):
    """Gear ratios and coupling of the motors of an ``n``-joint robot (module docstring).

    * ``ratios (n,)``: motor turns per turn of its own joint (signed: a negative ratio turns the
      motor the other way);
    * ``coupling (n, n)``: unit diagonal; ``coupling[k, j]`` (``j != k``) couples joint ``j``'s
      motion into motor ``k``;
    * ``motor_names``: the names that reports and parameter names give the motors.

    Build with :meth:`create` (validated). :attr:`matrix` is ``T = diag(ratios) coupling``.
    """

    ratios: Float[Array, " n"]
    coupling: Float[Array, "n n"]
    motor_names: tuple[str, ...] = eqx.field(static=True)

    @classmethod
    def create(
        cls, ratios, coupling=None, motor_names: Sequence[str] | None = None
    ) -> Transmission:
        """Validate and build: ``ratios (n,)`` non-zero and finite, ``coupling (n, n)`` with a
        unit diagonal (default: none, the identity), ``T`` invertible; ``motor_names`` default
        ``motor_1 .. motor_n``."""
        r = np.asarray(ratios, dtype=np.float64).reshape(-1)
        n = r.size
        if n == 0 or not np.all(np.isfinite(r)) or np.any(r == 0):
            raise ValueError(f"ratios must be n finite non-zero gear ratios, got {r.tolist()}")
        C = np.eye(n) if coupling is None else np.asarray(coupling, dtype=np.float64)
        if C.shape != (n, n) or not np.all(np.isfinite(C)):
            raise ValueError(f"coupling must be a finite ({n}, {n}) matrix, got shape {C.shape}")
        if not np.allclose(np.diag(C), 1.0):
            raise ValueError(
                "coupling must have a unit diagonal (each motor's own joint: ratio 1; the gear "
                f"ratio goes in ratios), got diagonal {np.diag(C).tolist()}: pass "
                "ratios=r * diag(C) and coupling=C / diag(C)[:, None]"
            )
        T = r[:, None] * C
        if np.linalg.cond(T) > 1e12:
            raise ValueError("the transmission matrix diag(ratios) coupling is singular")
        names = tuple(motor_names) if motor_names else tuple(f"motor_{k + 1}" for k in range(n))
        if len(names) != n or len(set(names)) != n:
            raise ValueError(f"motor_names needs {n} unique names, got {names}")
        return cls(jnp.asarray(r), jnp.asarray(C), names)

    @property
    def n_motors(self) -> int:
        """Number of motors (= joints)."""
        return len(self.motor_names)

    @property
    def matrix(self) -> Float[Array, "n n"]:
        """``T = diag(ratios) coupling``: ``qd_m = T qd``."""
        return self.ratios[:, None] * self.coupling

    def motor_motion(self, x: Float[Array, "*N n"]) -> Float[Array, "*N n"]:
        """Motor positions, velocities or accelerations ``T x`` of joint ones (rad, ...)."""
        return jnp.asarray(x) @ self.matrix.T

    def joint_motion(self, x_m: Float[Array, "*N n"]) -> Float[Array, "*N n"]:
        """Joint positions, velocities or accelerations ``T^-1 x_m`` of motor ones."""
        return jnp.linalg.solve(self.matrix, jnp.asarray(x_m).T).T

    def joint_side_speed(self, qd: Float[Array, "*N n"]) -> Float[Array, "*N n"]:
        """``C qd``: each motor's speed divided by its ratio (rad/s at its joint), the argument
        of the Coulomb smoothing ``tanh(. / eps)`` (so that ``eps`` keeps joint-side units)."""
        return jnp.asarray(qd) @ self.coupling.T

    def joint_torque(self, tau_m: Float[Array, "*N n"]) -> Float[Array, "*N n"]:
        """Joint torques ``T^T tau_m`` of motor torques (N m)."""
        return jnp.asarray(tau_m) @ self.matrix

    def motor_torque(self, tau: Float[Array, "*N n"]) -> Float[Array, "*N n"]:
        """Motor torques ``T^-T tau`` of joint torques (N m)."""
        return jnp.linalg.solve(self.matrix.T, jnp.asarray(tau).T).T


def motor_columns(
    basis: Float[Array, "*N n m"], transmission: Transmission | None
) -> Float[Array, "*N n nm"]:
    """Joint-side regressor columns of per-motor basis functions.

    ``basis[s, k, c]`` is basis function ``c`` of motor ``k`` at sample ``s`` (motor-side torque
    per unit coefficient); the columns are ``out[s, j, k m + c] = T[k, j] basis[s, k, c]``
    (``T^T e_k`` times it: motor-major, all coefficients of motor 1 first). Without a
    transmission ``T = 1``: column ``(k, c)`` acts on joint ``k`` alone.
    """
    n, m = basis.shape[-2], basis.shape[-1]
    if transmission is None:
        T = jnp.eye(n, dtype=basis.dtype)
    else:
        T = transmission.matrix.astype(basis.dtype)
    # out[..., j, k, c] = T[k, j] * basis[..., k, c]
    out = T.T[:, :, None] * basis[..., None, :, :]
    return out.reshape(*basis.shape[:-2], n, n * m)
