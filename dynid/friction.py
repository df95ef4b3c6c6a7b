"""Joint friction models that are linear in their coefficients (the identification's columns).

Per joint ``j`` the friction torque is a sum of basis functions of the joint velocity, each with
its own coefficient:

    tau_f,j = f_v,j qd_j + f_c,j tanh(qd_j / eps) + f_o,j

- ``viscous``: ``qd``; ``coulomb``: ``tanh(qd / eps)``, a smoothed ``sign(qd)`` (eps in rad/s; the
  default ``eps = 0.01`` rad/s is below the velocity noise of a typical joint log yet wide enough
  that the column is not a step at the reversals, where positions are filtered and velocity
  estimates lag), or ``sign(qd)`` itself with ``eps = 0`` (right where the velocities are
  resolved: a joint creeping at ``|qd| << 0.01`` rad/s keeps its full holding torque, which the
  smoothed step scales by ``tanh(|qd| / eps)``; :mod:`dynid.selection` chooses between them
  from the data); ``offset``: a constant (torque-sensor or motor-current offset, also absorbs the
  asymmetry of Coulomb friction between the two directions);
- ``stribeck``: ``tanh(qd / eps_s) - tanh(qd / eps)`` with ``eps_s = 10 eps``, a second smooth
  step that lets the fit bend the friction curve near zero velocity (linear-in-parameters stand-in
  for Gaz et al.'s sigmoid, RA-L 2019, eq. (11)).

A model is named by a ``+``-joined string such as ``"viscous+coulomb"`` (the default),
``"none"``, ``"viscous"``, ``"viscous+coulomb+stribeck"``. The physically consistent estimator
keeps the viscous and Coulomb coefficients non-negative; ``stribeck`` and ``offset`` are signed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from dynid.transmission import Transmission, motor_columns

__all__ = ["FrictionModel", "friction_model", "friction_regressor", "gaz_friction"]

_TERMS = ("viscous", "coulomb", "stribeck")
#: terms whose coefficient is non-negative for a dissipative joint
NONNEGATIVE = ("viscous", "coulomb")


class FrictionModel(NamedTuple):
    """Which basis functions per joint (``terms``, in this order), the Coulomb smoothing ``eps``
    (rad/s; ``0``: ``sign(qd)``) and whether a constant ``offset`` per joint is fitted."""

    terms: tuple[str, ...] = ("viscous", "coulomb")
    eps: float = 0.01
    offset: bool = True

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the per-joint coefficients, in column order."""
        return self.terms + (("offset",) if self.offset else ())

    def to_dict(self) -> dict:
        return {"terms": list(self.terms), "eps": self.eps, "offset": self.offset}

    @classmethod
    def from_dict(cls, d: dict) -> FrictionModel:
        return cls(tuple(d["terms"]), float(d["eps"]), bool(d["offset"]))


def friction_model(
    spec: str | FrictionModel = "viscous+coulomb", eps: float = 0.01, offset: bool = True
) -> FrictionModel:
    """Parse ``"viscous+coulomb"``-style names (see the module docstring) into a model."""
    if isinstance(spec, FrictionModel):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"friction must be a string like 'viscous+coulomb', got {type(spec)}.")
    if not (eps >= 0):
        raise ValueError(f"the Coulomb smoothing eps must be >= 0 rad/s (0: sign), got {eps}.")
    spec = spec.strip().lower()
    terms: tuple[str, ...] = () if spec in ("", "none") else tuple(spec.split("+"))
    unknown = [t for t in terms if t not in _TERMS]
    if unknown or len(set(terms)) != len(terms):
        raise ValueError(
            f"unknown or repeated friction terms {unknown or terms} in {spec!r}; combine "
            f"{', '.join(_TERMS)} with '+' (e.g. 'viscous+coulomb') or pass 'none'."
        )
    if "stribeck" in terms and "coulomb" not in terms:
        raise ValueError("the 'stribeck' term bends the Coulomb step: use it with 'coulomb'.")
    if "stribeck" in terms and eps == 0:
        raise ValueError("the 'stribeck' term needs a smooth Coulomb step: eps > 0.")
    ordered = tuple(t for t in _TERMS if t in terms)
    return FrictionModel(ordered, float(eps), bool(offset))


def friction_regressor(
    qd: Float[Array, "T n"], model: FrictionModel, transmission: Transmission | None = None
) -> Float[Array, "T n k"]:
    """Friction columns: ``out[s, j, k * m + c]`` is basis ``c`` of joint (or motor) ``k`` at
    sample ``s`` acting on joint ``j``, with ``m = len(model.columns)`` (joint-major: all
    coefficients of joint 1, then joint 2...).

    With a ``transmission`` the friction is the motors' (:mod:`dynid.transmission`): the viscous
    basis is motor ``k``'s velocity ``(T qd)_k``, the Coulomb (and Stribeck) smoothing acts on its
    speed seen from its joint, ``(C qd)_k`` (so ``eps`` stays in joint rad/s), and each motor's
    torque reaches the joints through ``T^T`` (:func:`dynid.transmission.motor_columns`); the
    coefficients are motor-side (N m s/rad, N m). Without one, motor = joint."""
    qd = jnp.asarray(qd)
    if transmission is None:
        v = speed = qd
    else:
        v, speed = transmission.motor_motion(qd), transmission.joint_side_speed(qd)
    basis = []
    for term in model.terms:
        if term == "viscous":
            basis.append(v)
        elif term == "coulomb":
            basis.append(jnp.tanh(speed / model.eps) if model.eps > 0 else jnp.sign(speed))
        elif term == "stribeck":
            basis.append(jnp.tanh(speed / (10.0 * model.eps)) - jnp.tanh(speed / model.eps))
    if model.offset:
        basis.append(jnp.ones_like(qd))
    if not basis:
        return jnp.zeros((*qd.shape, 0), qd.dtype)
    return motor_columns(jnp.stack(basis, -1), transmission)


def gaz_friction(
    qd: Float[Array, "T n"],
    phi1: Float[Array, " n"],
    phi2: Float[Array, " n"],
    phi3: Float[Array, " n"],
) -> Float[Array, "T n"]:
    """Gaz et al.'s sigmoid friction (RA-L 2019, eq. (11)), zero at rest:

    ``tau_f = phi1 / (1 + exp(-phi2 (qd + phi3))) - phi1 / (1 + exp(-phi2 phi3))``.
    """
    qd = jnp.asarray(qd)
    return phi1 / (1.0 + jnp.exp(-phi2 * (qd + phi3))) - phi1 / (1.0 + jnp.exp(-phi2 * phi3))
