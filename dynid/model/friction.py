"""Joint friction models that are linear in their coefficients (the identification's columns).

Per joint ``j`` the friction torque is a sum of basis functions of the joint velocity, each with
its own coefficient:

    tau_f,j = f_v,j qd_j + f_c,j tanh(qd_j / eps) + f_o,j

- ``viscous``: ``qd``; ``coulomb``: ``tanh(qd / eps)``, a smoothed ``sign(qd)`` (eps in rad/s; the
  default ``eps = 0.01`` rad/s is below the velocity noise of a typical joint log yet wide enough
  that the column is not a step at the reversals, where positions are filtered and velocity
  estimates lag), or ``sign(qd)`` itself with ``eps = 0`` (right where the velocities are
  resolved: a joint creeping at ``|qd| << 0.01`` rad/s keeps its full holding torque, which the
  smoothed step scales by ``tanh(|qd| / eps)``; :mod:`dynid.identification.selection` chooses
  between them from the data); ``offset``: a constant (torque-sensor or motor-current offset, also
  absorbs the asymmetry of Coulomb friction between the two directions);
- ``stribeck``: ``tanh(qd / eps_s) - tanh(qd / eps)`` with ``eps_s = 10 eps``, a second smooth
  step that lets the fit bend the friction curve near zero velocity (linear-in-parameters stand-in
  for Gaz et al.'s sigmoid, RA-L 2019, eq. (11)).

A model is named by a ``+``-joined string such as ``"viscous+coulomb"`` (the default),
``"none"``, ``"viscous"``, ``"viscous+coulomb+stribeck"``. The physically consistent estimator
keeps the viscous and Coulomb coefficients non-negative; ``stribeck`` and ``offset`` are signed.

Logs without time (rows of positions and torques in time order, a quasi-static log:
:mod:`dynid.identification.quasistatic`) have no velocity, only the position change between
consecutive rows, ``dq_t = q_t - q_(t-1)``. There the Coulomb column is a *friction state* ``s_t``
in ``[-1, 1]`` (:func:`friction_state`), ``tau_f = f_c s_t``:

- a joint moves at row ``t`` when ``|dq_t| > threshold``; the default threshold
  (:func:`motion_threshold`) is 100 times the position resolution, the smallest non-zero
  ``|dq|`` of the joint in the log (its encoder's step when the positions are quantised). A
  position-controlled joint held still dithers by a few steps, while slow motion moves
  thousands per row: on the KUKA Med 7 log of ``validation/dynid_med7.py`` (steps of 6e-8
  rad) 24-28 % of each joint's position changes are zero and 10-15 % 1 to 10 steps (held
  still), 1-5 % 10 to 1,000 steps (settling, starting, reversing) and the rest 10^3 to 10^6
  steps (moving). The factor lies between dither and motion, and the held-out error there
  changes little for thresholds from 30 to 3,000 steps;
- moving: ``s_t = sign(dq_t)`` (Coulomb), or with a pre-sliding length ``x0 > 0`` (rad) Dahl's
  model, ``df / dq = sigma (1 - f sign(dq) / f_c)`` with ``x0 = f_c / sigma``, integrated
  exactly over the step: ``s_t = sign(dq_t) + (s_(t-1) - sign(dq_t)) exp(-|dq_t| / x0)``.
  The friction then builds up over a displacement ``~x0`` after a reversal instead of
  jumping; it is rate-independent, so it needs no time (P. R. Dahl, "A solid friction model",
  Aerospace Corp. TOR-0158(3107-18)-1, 1968; Armstrong-Helouvry, Dupont and Canudas de Wit,
  "A survey of models, analysis tools and compensation methods for the control of machines
  with friction", Automatica 30(7), 1994, section 3);
- at rest: ``"zero"``, no Coulomb term (``s_t = 0``: the friction of a joint at rest is
  anywhere within its stiction band, so the row says nothing about ``f_c``), or ``"hold"``, the
  state of the last motion kept (``s_t = s_(t-1)``: stiction keeps the torque that the sliding
  friction had when the joint stopped, as a position-controlled joint shows).
  The first row has no previous one: state 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.model.transmission import Transmission, motor_columns

__all__ = [
    "FrictionModel",
    "friction_model",
    "friction_regressor",
    "gaz_friction",
    "AT_REST",
    "MOTION_THRESHOLD_STEPS",
    "position_resolution",
    "motion_threshold",
    "friction_state",
]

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

    With a ``transmission`` the friction is the motors' (:mod:`dynid.model.transmission`): the
    viscous basis is motor ``k``'s velocity ``(T qd)_k``, the Coulomb (and Stribeck) smoothing acts
    on its speed seen from its joint, ``(C qd)_k`` (so ``eps`` stays in joint rad/s), and each
    motor's torque reaches the joints through ``T^T``
    (:func:`dynid.model.transmission.motor_columns`); the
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


# --------------------------------------------------------------------------------------------
# Logs without time: the friction state from the position changes (module docstring)

AT_REST = ("zero", "hold")
"""The Coulomb term of a joint at rest in a log without time: none, or the last motion's."""

MOTION_THRESHOLD_STEPS = 100.0
"""Default motion threshold in position-resolution steps (module docstring)."""


def position_resolution(q: Float[Array, "T n"]) -> np.ndarray:
    """The position resolution of each joint of a log ``q (T, n)`` (rad): the smallest non-zero
    ``|q_t - q_(t-1)|``, the encoder's step when the positions are quantised; ``inf`` for a joint
    whose position never changes."""
    dq = np.abs(np.diff(np.asarray(q, dtype=np.float64), axis=0))
    return np.where(dq > 0, dq, np.inf).min(axis=0, initial=np.inf)


def motion_threshold(q: Float[Array, "T n"], steps: float = MOTION_THRESHOLD_STEPS) -> np.ndarray:
    """The position change (rad, per joint) above which a joint counts as moving between two
    rows: ``steps`` times its :func:`position_resolution` (module docstring). Positions that
    are not quantised (filtered, simulated) have no resolution to read: pass a threshold."""
    return steps * position_resolution(q)


def friction_state(
    q: Float[Array, "T n"],
    threshold,
    at_rest: str = "zero",
    presliding: float = 0.0,
) -> np.ndarray:
    """The friction state ``s (T, n)`` in ``[-1, 1]`` of rows of positions ``q (T, n)`` in time
    order (module docstring): ``threshold`` (rad, scalar or per joint) the position change
    of a moving joint, ``at_rest`` one of :data:`AT_REST`, ``presliding`` Dahl's ``x0`` (rad;
    0: Coulomb's ``sign``). The Coulomb torque of joint ``j`` at row ``t`` is ``f_c,j s_tj``."""
    if at_rest not in AT_REST:
        raise ValueError(f"at_rest must be one of {AT_REST}, got {at_rest!r}")
    if not presliding >= 0:
        raise ValueError(f"presliding (Dahl's x0, rad) must be >= 0, got {presliding}")
    q = np.asarray(q, dtype=np.float64)
    T, n = q.shape
    thr = np.broadcast_to(np.asarray(threshold, dtype=np.float64), (n,))
    if np.any(np.isnan(thr)) or np.any(thr < 0):
        raise ValueError(f"threshold must be >= 0 rad per joint, got {thr.tolist()}")
    dq = np.zeros((T, n))
    dq[1:] = np.diff(q, axis=0)
    moving = np.abs(dq) > thr
    step = np.sign(dq)
    if presliding == 0.0:
        if at_rest == "zero":
            return np.where(moving, step, 0.0)
        # the last moving row's sign, carried forward (0 before the first motion)
        last = np.where(moving, np.arange(T)[:, None], -1)
        last = np.maximum.accumulate(last, axis=0)
        held = np.take_along_axis(step, np.maximum(last, 0), axis=0)
        return np.where(last >= 0, held, 0.0)
    decay = np.exp(-np.abs(dq) / presliding)
    s = np.zeros((T, n))
    cur = np.zeros(n)
    for t in range(T):  # a recursion over rows: Dahl's state after each step
        new = step[t] + (cur - step[t]) * decay[t]
        cur = np.where(moving[t], new, cur if at_rest == "hold" else 0.0)
        s[t] = cur
    return s
