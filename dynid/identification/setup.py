"""The identification model: which regressor columns, the base reduction, the stacked
regressor ``Phi`` of some samples, and the checks made before estimating.

For the samples ``s`` (rows of a preprocessed log) the joint torques are linear in the
parameters,

    tau_s = Phi(q_s, qd_s, qdd_s) beta,   Phi = [W_b, F(qd)],

where ``W_rb`` are the rigid-body and armature columns of the full regressor
(``dynid.Robot.regressor``: 10 inertial parameters per link, then the rotor inertia ``Ia`` of
each joint), whose base parameters are ``beta_rb = K_rb p_rb``
(Gautier's numerical base set, ``dynid.base_parameters``: ``W_rb p_rb = W_b K_rb p_rb`` on
every state, ``W_b`` the base columns of ``W_rb``) and ``F`` holds the friction columns of
:mod:`dynid.model.friction` (default: viscous ``qd``, smoothed Coulomb ``tanh(qd / eps)`` with
``eps = 0.01`` rad/s, and a constant offset per joint). The stacked system has ``M = T n`` rows
(sample-major: all joints of sample 1, then sample 2...). The physically consistent estimate
works on the full vector ``[pi (10 n), Ia (n), friction]`` (``setup.full_names``), whose base
parameters are ``full_to_base(setup)`` times it.

Logs without time (quasi-static, :mod:`dynid.identification.quasistatic`). For rows of positions
and torques with no time stamps the setup carries a :class:`StaticModel` (``setup.static``) and the
regressor of a sequence of positions is :func:`static_regressor`,

    tau_t = [W_g(q_t), kappa_col(q), S(q), 1] beta,

with ``W_g`` the base columns of the gravity regressor ``W(q, 0, 0)`` (the base set of
``dynid.base_parameters(robot, static=True)``: masses and first moments only), optionally
the robot's nominal inertial and Coriolis torque computed with the per-row position changes
(``kappa`` times it: ``inertia=True``, below), the Coulomb column of the friction state ``S``
(:func:`dynid.model.friction.friction_state`: the sign of the position change, a threshold from the
position resolution, the rule at rest) and an offset per joint. Nominal inertia: with a
constant sample interval ``dt``, ``qd dt`` and ``qdd dt^2`` are the central differences
``v_t = (q_(t+1) - q_(t-1)) / 2`` and ``a_t = q_(t+1) - 2 q_t + q_(t-1)`` (rad per row and
per row^2), and the inertial and Coriolis torque ``M(q) qdd + C(q, qd) qd`` is homogeneous of
degree 2 in ``1 / dt``: it equals ``(M(q) a + C(q, v) v) / dt^2`` exactly. So the nominal
model's torque at ``(q, v, a)`` times one coefficient ``kappa = 1 / dt^2`` (s^-2) is its
inertial torque, and the fit estimates the unknown sample interval ``dt = |kappa|^(-1/2)``.

Excitation check. Before estimating, the base regressor of the given samples is column-scaled
and its singular values computed: a zero column or a singular value below ``rcond`` times the
largest (``sqrt(machine eps)`` by default) means some base parameters are not excited by these
samples, and :class:`NotExcitedError` (a ``ValueError``) names them.

Unit check. Torques in the wrong unit (mN m where N m is expected, motor currents in mA, a
drive gain in the wrong unit) fit exactly as well as right ones: least squares scales every
parameter by the same factor and the relative error does not change. Only the model knows the
scale: the gravity torques ``g(q) = W(q, 0, 0) pi_0`` of the robot's nominal inertials ``pi_0``
at the logged positions. :func:`check_torque_scale` takes, on every joint ``j`` where gravity
matters (RMS gravity torque at least 10 % of the largest joint's), the ratio

    r_j = RMS_t(tau_j) / RMS_t(g_j),

and their median ``r``. For right units ``tau = g + M qdd + c + friction`` and ``r`` is about
1: at most 10 if the nominal masses are within an order of magnitude of the truth, times at
most 3 for the inertial and friction share of an identification trajectory on gravity-loaded
joints. So ``r`` outside ``[1 / 30, 30]`` (:data:`TORQUE_SCALE_LIMIT`) is refused with
:class:`TorqueUnitError`, naming the likely factor; a unit prefix error (1000, 0.001) lies 33
times beyond the limit, and the median is robust to one or two joints whose nominal model is
poor (a heavy tool not in the URDF). A model without gravity torques (a horizontal arm) cannot
be checked and passes. Pass ``check_units=False`` to :func:`dynid.identify` when the nominal
inertials are known to be far off.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.dynamics.batched import regressor
from dynid.model.base import base_parameters
from dynid.model.friction import (
    AT_REST,
    NONNEGATIVE,
    FrictionModel,
    friction_model,
    friction_regressor,
    friction_state,
    motion_threshold,
)
from dynid.model.robot import Robot
from dynid.model.transmission import motor_columns

__all__ = [
    "NotExcitedError",
    "TorqueUnitError",
    "TORQUE_SCALE_LIMIT",
    "check_torque_scale",
    "torque_scale",
    "nominal_gravity_torques",
    "IdentificationSetup",
    "identification_setup",
    "identification_regressor",
    "rigid_body_columns",
    "full_regressor_rows",
    "base_selection",
    "condition_number",
    "check_excitation",
    "full_layout",
    "full_to_base",
    "check_sample_states",
    "sample_arrays",
    "StaticModel",
    "static_setup",
    "static_regressor",
    "row_differences",
]

_CHUNK = 2048  # samples per regressor call: fixed shapes, one compilation per robot


class NotExcitedError(ValueError):
    """The samples do not excite some base parameters (their names are in the message)."""


class TorqueUnitError(ValueError):
    """The torques (or currents times drive gains) are not on the scale of the model's gravity
    torques: most likely a unit error (the factor is in the message; module docstring)."""


TORQUE_SCALE_LIMIT = 30.0
"""Largest accepted ratio (either way) of measured to nominal gravity torques: 10 for nominal
masses within an order of magnitude, times 3 for the dynamic and friction share."""


# --------------------------------------------------------------------------------------------
# The identification model: which columns, and the base reduction


class StaticModel(NamedTuple):
    """The model of a log without time (module docstring, :mod:`dynid.identification.quasistatic`):
    ``threshold`` the position change (rad, per joint) of a moving joint, ``at_rest`` the
    Coulomb term at rest (:data:`dynid.model.friction.AT_REST`), ``presliding`` Dahl's pre-sliding
    length (rad; 0: Coulomb's sign), ``inertia`` whether the nominal inertial torque enters,
    scaled by a fitted ``kappa = 1 / dt^2`` (s^-2)."""

    threshold: tuple[float, ...]
    at_rest: str = "zero"
    presliding: float = 0.0
    inertia: bool = False

    @property
    def extra_names(self) -> tuple[str, ...]:
        """Names of the parameters beside the gravity base and the friction."""
        return ("inertia.kappa",) if self.inertia else ()

    def to_dict(self) -> dict:
        return {
            "threshold": [float(x) for x in self.threshold],
            "at_rest": self.at_rest,
            "presliding": self.presliding,
            "inertia": self.inertia,
        }

    @classmethod
    def from_dict(cls, d: dict) -> StaticModel:
        return cls(
            tuple(float(x) for x in d["threshold"]),
            str(d["at_rest"]),
            float(d["presliding"]),
            bool(d["inertia"]),
        )


class IdentificationSetup(eqx.Module):
    """What identification needs besides the data: the robot, the rigid-body base projection
    ``K_rb`` (``n_b x 11 n``: inertial then armature entries of the full vector), the base
    columns of the robot's regressor (``W_rb p_rb = W[:, base_columns] K_rb p_rb``) and the
    friction model. ``names`` are the base parameters' names (rigid-body base, then friction).
    ``static``: for a log without time, its :class:`StaticModel` (the rigid-body base is then
    the gravity base, the regressor :func:`static_regressor`); ``None`` otherwise."""

    robot: Robot
    K_rb: Float[Array, "b r"]
    base_columns: tuple[int, ...] = eqx.field(static=True)
    friction: FrictionModel = eqx.field(static=True)
    rb_names: tuple[str, ...] = eqx.field(static=True)
    static: StaticModel | None = eqx.field(static=True, default=None)

    @property
    def friction_names(self) -> tuple[str, ...]:
        """Names of the friction parameters, per joint (per motor when the robot has a
        transmission: ``"motor_6.coulomb"``) then per friction column."""
        cols = self.friction.columns
        return tuple(f"{jn}.{c}" for jn in self.robot.motor_names for c in cols)

    @property
    def extra_names(self) -> tuple[str, ...]:
        """Names of the parameters between the rigid-body base and the friction (a static
        setup's ``inertia.kappa``; none otherwise)."""
        return () if self.static is None else self.static.extra_names

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the base parameters: rigid-body base, then friction."""
        return self.rb_names + self.extra_names + self.friction_names

    @property
    def n_base(self) -> int:
        """Number of base parameters (columns of the base regressor)."""
        return len(self.names)

    @property
    def full_names(self) -> tuple[str, ...]:
        """Names of the full vector of the physical estimate: inertial, armature, friction."""
        r = self.robot
        pn = r.parameter_names
        n = r.n_joints
        rb = tuple(pn[: 10 * n]) + tuple(pn[10 * n + 4 * j] for j in range(n))
        return rb + self.friction_names


def rigid_body_columns(n: int) -> np.ndarray:
    """Indices, in the robot's full vector, of the inertial (10 n) then armature (n) entries."""
    return np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])


def identification_setup(
    robot: Robot,
    friction: str | FrictionModel = "viscous+coulomb",
    eps: float = 0.01,
    offsets: bool = True,
    base=None,
) -> IdentificationSetup:
    """Build the identification model of ``robot`` (see the module docstring).

    ``base`` is the result of ``dynid.base_parameters(robot, include=("inertial", "armature"))``
    (computed here when ``None``); its base parameters that are inertial or armature entries
    make the rigid-body base set (friction and offsets come from the friction model instead).
    """
    if not isinstance(robot, Robot):
        raise TypeError(f"robot must be a dynid.Robot, got {type(robot).__name__}")
    model = friction_model(friction, eps=eps, offset=offsets)
    if base is None:
        base = base_parameters(robot, include=("inertial", "armature"))
    K = np.asarray(base.projection, dtype=np.float64)
    n = robot.n_joints
    if K.shape[1] != 14 * n:
        raise ValueError(f"base projection has {K.shape[1]} columns, expected 14 n = {14 * n}")
    rb = rigid_body_columns(n)
    idx = np.asarray(base.indices)
    rows = np.nonzero(np.isin(idx, rb))[0]
    K_rb = K[np.ix_(rows, rb)]
    names = tuple(np.asarray(base.names)[rows].tolist())
    dtype = robot.T_parent_joint.dtype
    return IdentificationSetup(
        robot, jnp.asarray(K_rb, dtype), tuple(int(i) for i in idx[rows]), model, names
    )


def full_regressor_rows(robot: Robot, q, qd, qdd, model: FrictionModel) -> Array:
    """``[W_rb, F] (N, n, 11 n + n m)`` of states ``(N, n)``: the rigid-body and rotor-inertia
    columns of the robot's regressor and the friction columns of ``model`` (both the motors'
    when the robot has a transmission). Unchecked, traceable."""
    n = q.shape[-1]
    W = regressor(robot, q, qd, qdd)
    F = friction_regressor(qd, model, robot.transmission)
    return jnp.concatenate([W[..., jnp.asarray(rigid_body_columns(n))], F], axis=-1)


_phi_chunk = jax.jit(full_regressor_rows, static_argnames=("model",))


def _padded_length(T: int) -> int:
    # few distinct shapes: powers of two up to the chunk size, then whole chunks
    if T >= _CHUNK:
        return _CHUNK
    return max(64, 1 << (T - 1).bit_length())


def base_selection(setup: IdentificationSetup) -> np.ndarray:
    """Positions of the base columns in the full identification regressor."""
    n = setup.robot.n_joints
    pos = {int(c): k for k, c in enumerate(rigid_body_columns(n))}
    rb = [pos[c] for c in setup.base_columns]
    return np.asarray(rb + list(range(11 * n, 11 * n + len(setup.friction_names))))


def identification_regressor(
    setup: IdentificationSetup, q, qd, qdd, full: bool = False
) -> Float[Array, "T n P"]:
    """``Phi (T, n, P)``: the base regressor (``full=False``, columns ``setup.names``) or the full
    one (``full=True``, columns ``setup.full_names``), computed in fixed-size chunks (one
    compilation serves every sample count)."""
    Phi = _full_rows(setup.robot, setup.friction, q, qd, qdd)
    return Phi if full else Phi[..., jnp.asarray(base_selection(setup))]


def _full_rows(robot: Robot, model: FrictionModel, q, qd, qdd) -> Array:
    # fixed-size chunks: one compiled program per (robot, friction model, chunk length)
    q, qd, qdd = (jnp.asarray(x) for x in (q, qd, qdd))
    T = q.shape[0]
    L = _padded_length(T)
    out = []
    for s in range(0, T, L):
        k = min(L, T - s)

        def take(x, s=s, k=k):
            x = x[s : s + k]
            return jnp.concatenate([x, jnp.repeat(x[-1:], L - k, 0)]) if k < L else x

        out.append(_phi_chunk(robot, take(q), take(qd), take(qdd), model)[:k])
    return jnp.concatenate(out, axis=0)


def condition_number(Phi: Array) -> float:
    """Ratio of the largest to the smallest singular value of the stacked ``Phi (T, n, P)``.

    The singular values of ``Phi = Q R`` are those of the ``P x P`` factor ``R`` (``Q`` has
    orthonormal columns), so the SVD runs on ``R``: jaxlib (0.9.2 to 0.12.1) allocates an
    ``(T n) x (T n)`` workspace for the singular values of a tall matrix on the CPU (121 GB for
    a 20,544-sample log of six joints; ``docs/known-issues.md``), which ``R`` avoids.
    """
    R = jnp.linalg.qr(Phi.reshape(-1, Phi.shape[-1]), mode="r")
    s = jnp.linalg.svd(R, compute_uv=False)
    return float(s[0] / s[-1])


def check_excitation(Phi: Array, names: tuple[str, ...], rcond: float | None) -> None:
    """Refuse a regressor ``Phi (T, n, P)`` that leaves base parameters unexcited.

    A zero column, or a singular value of the column-scaled regressor below ``rcond`` times the
    largest (``sqrt(machine eps)`` for ``None``), raises :class:`NotExcitedError` naming the
    parameters (``names``, one per column) and the directions the data do not see.
    """
    A = np.asarray(Phi, dtype=np.float64).reshape(-1, Phi.shape[-1])
    eps = float(jnp.finfo(Phi.dtype).eps)
    rcond = math.sqrt(eps) if rcond is None else rcond
    norms = np.linalg.norm(A, axis=0)
    scale = max(norms.max(), np.finfo(np.float64).tiny)
    zero = norms <= rcond * scale
    if zero.any():
        bad = [names[i] for i in np.nonzero(zero)[0]]
        raise NotExcitedError(
            f"the samples do not excite {len(bad)} base parameter(s): {', '.join(bad)} (their "
            "regressor columns vanish on this data). Move those joints (at non-zero velocity for "
            "friction terms), e.g. with a trajectory from dynid.optimize_excitation, or identify "
            "with a model that leaves them out (friction='none', offsets=False)."
        )
    As = A / norms
    _, s, Vt = np.linalg.svd(As, full_matrices=False)
    small = s <= rcond * s[0]
    if small.any():
        bad: list[str] = []
        groups = []
        for v in Vt[small]:
            idx = np.nonzero(np.abs(v) > 0.1 * np.abs(v).max())[0]
            groups.append(" + ".join(f"{v[i]:+.2f} {names[i]}" for i in idx))
            bad += [names[i] for i in idx if names[i] not in bad]
        raise NotExcitedError(
            f"the samples do not excite {int(small.sum())} combination(s) of base parameters "
            f"(scaled regressor condition number {s[0] / s[-1]:.3g} > 1 / rcond = {1 / rcond:.3g})"
            f"; involved: {', '.join(bad)}. Directions not seen: {'; '.join(groups)}. Use a "
            "richer trajectory (dynid.optimize_excitation) or more samples."
        )


def nominal_gravity_torques(robot: Robot, q, model: FrictionModel | None = None) -> np.ndarray:
    """``g(q) (T, n)`` (N m) of the robot's nominal inertials at positions ``q (T, n)``: the
    inertial columns of the regressor at zero velocity and acceleration times ``robot.inertial``.
    Through the chunked regressor with friction ``model`` (default: none), so that with the
    model :func:`dynid.identify` uses it runs the program identification compiles anyway."""
    model = friction_model("none", offset=False) if model is None else model
    q = jnp.asarray(q)
    z = jnp.zeros_like(q)
    n = robot.n_joints
    W = np.asarray(_full_rows(robot, model, q, z, z)[..., : 10 * n], dtype=np.float64)
    return W @ np.asarray(robot.inertial, dtype=np.float64).reshape(-1)


def torque_scale(robot: Robot, q, tau, model: FrictionModel | None = None):
    """``(r, r_j, loaded)``: the median ratio of RMS measured to RMS nominal gravity torque over
    the joints where gravity matters, the per-joint ratios ``(n,)`` and those joints' mask (module
    docstring). ``r`` is NaN where the model has no gravity torque to compare with. At most
    ``2048`` rows, evenly spaced, are used: a median of RMS ratios needs no more."""
    q = np.asarray(q, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64)
    T = q.shape[0]
    if T > _CHUNK:
        rows = np.unique(np.round(np.linspace(0, T - 1, _CHUNK)).astype(int))
        q, tau = q[rows], tau[rows]
    g = nominal_gravity_torques(robot, jnp.asarray(q, robot.inertial.dtype), model)
    g_rms = np.sqrt(np.mean(g * g, axis=0))
    tau_rms = np.sqrt(np.mean(tau * tau, axis=0))
    # Gravity is numerically absent (a horizontal arm, massless links) when no joint's torque
    # reaches the links' weight on a 1 um lever: rounding, not a scale to compare with.
    weight = float(np.sum(np.abs(np.asarray(robot.inertial, np.float64)[:, 0])))
    weight *= float(np.linalg.norm(np.asarray(robot.gravity_vector, np.float64)))
    ratio = tau_rms / np.where(g_rms > 0, g_rms, np.inf)
    if not g_rms.max() > 1e-6 * weight:
        return float("nan"), ratio, np.zeros(robot.n_joints, bool)
    loaded = g_rms >= 0.1 * g_rms.max()
    return float(np.median(ratio[loaded])), ratio, loaded


def _unit_prefix(r: float) -> float | None:
    # the power of 1000 (not 1) within a factor 10 of r: a unit prefix error, else None
    if not r > 0:
        return None
    k = round(math.log10(r) / 3)
    return 1000.0**k if k != 0 and abs(math.log10(r) - 3 * k) < 1 else None


_STORIES = {
    (False, 1000.0): "torques in mN m given for N m",
    (False, 0.001): "torques in kN m given for N m",
    (False, 1e6): "torques in uN m given for N m",
    (True, 1000.0): "currents in mA given for A, or gains in N m / mA given for N m / A",
    (True, 0.001): "gains in mN m / A given for N m / A, or currents in kA given for A",
}


def check_torque_scale(
    robot: Robot,
    q,
    tau,
    model: FrictionModel | None = None,
    *,
    currents: bool = False,
    where: str = "",
) -> float:
    """Refuse torques ``tau (T, n)`` at positions ``q (T, n)`` whose scale is not that of the
    robot's nominal gravity torques (module docstring, :func:`torque_scale`): the median ratio
    ``r`` outside ``[1 / 30, 30]`` raises :class:`TorqueUnitError` naming the likely factor and
    the fix. ``currents``: the torques are motor currents times the stated drive gains (the
    message then blames those). ``where`` prefixes the message (``"log 2 of 3: "``). Returns
    ``r`` (NaN: not checkable, passes)."""
    r, ratio, loaded = torque_scale(robot, q, tau, model)
    if not np.isfinite(r) or 1.0 / TORQUE_SCALE_LIMIT <= r <= TORQUE_SCALE_LIMIT:
        return r
    what = "the currents times gains=" if currents else "the torques"
    per_joint = ", ".join(f"{robot.joint_names[j]} {ratio[j]:.3g}" for j in np.nonzero(loaded)[0])
    prefix = _unit_prefix(r)
    if r == 0:
        cause = "they vanish where gravity must be carried: a missing or unconnected column"
    elif prefix is not None:
        story = _STORIES.get((currents, prefix), "a unit prefix error")
        cause = f"likely factor {prefix:g}: {story}"
    else:
        cause = (
            f"not a unit prefix ({r:.3g} is not near a power of 1000): perhaps motor-side values "
            "without the gear ratio (dynid.JointLog.from_motor), the log of another robot, or "
            "a nominal model far from the truth"
        )
    fix = (
        "Convert the currents (A) or the gains (N m / A at the motor)"
        if currents
        else ("Convert the torques to N m")
    )
    if prefix is not None:
        fix += f" (divide by {prefix:g})"
    raise TorqueUnitError(
        f"{where}{what} are {r:.3g} times the gravity torques of {robot.name!r}'s nominal "
        f"inertials at the logged positions (median over the joints where gravity matters; "
        f"per joint: {per_joint}), beyond the factor {TORQUE_SCALE_LIMIT:g} either way that "
        f"right units and nominal masses within an order of magnitude allow; {cause}. {fix}, "
        "or, if the nominal inertials are known to be far off, pass check_units=False to "
        "dynid.identify."
    )


def full_layout(setup: IdentificationSetup):
    """``(n, m, nonneg)`` of the full physical vector ``[pi (10 n), Ia (n), friction (n m)]``:
    joints, friction columns per joint and which friction entries are non-negative."""
    n = setup.robot.n_joints
    m = len(setup.friction.columns)
    nonneg = np.array([c in NONNEGATIVE for c in setup.friction.columns] * n)
    return n, m, nonneg


def full_to_base(setup: IdentificationSetup) -> np.ndarray:
    """``K_full`` with ``beta = K_full [p_rb, friction]`` (rigid-body block, identity after)."""
    K_rb = np.asarray(setup.K_rb, dtype=np.float64)
    nf = len(setup.friction_names)
    out = np.zeros((K_rb.shape[0] + nf, K_rb.shape[1] + nf))
    out[: K_rb.shape[0], : K_rb.shape[1]] = K_rb
    out[K_rb.shape[0] :, K_rb.shape[1] :] = np.eye(nf)
    return out


def check_sample_states(robot: Robot, **arrays) -> tuple[Array, ...]:
    """Validate named sample arrays for ``robot``: present, ``(T, n)`` (``(n,)`` is one sample),
    floating, finite, the same ``T``. Returns them as ``(T, n)`` arrays, in order."""
    n = robot.n_joints
    out = []
    T = None
    for name, x in arrays.items():
        if x is None:
            raise ValueError(
                f"samples have no {name}: pass preprocessed samples (dynid.preprocess(log)) "
                "with q, qd, qdd and tau"
            )
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(robot.T_parent_joint.dtype)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != n:
            raise ValueError(
                f"{name} has shape {tuple(x.shape)} but {robot.name!r} has {n} joints "
                f"({', '.join(robot.joint_names)}): expected (T, {n}) (a joint-count mismatch: "
                "is this the log of another robot?)"
            )
        if T is not None and x.shape[0] != T:
            raise ValueError(f"{name} has {x.shape[0]} samples, the others {T}")
        T = x.shape[0]
        finite = np.isfinite(np.asarray(x))
        if not finite.all():
            rows = np.unique(np.nonzero(~finite)[0])
            k, j = (int(i[0]) for i in np.nonzero(~finite))  # row-major: the first bad row
            raise ValueError(
                f"{name} holds NaN or inf in {rows.size} samples (first: sample {k}, column "
                f"{name}{j + 1} = {np.asarray(x)[k, j]}, joint {robot.joint_names[j]}); drop or "
                "repair them (dynid.preprocess interpolates gaps) before identifying"
            )
        out.append(x)
    return tuple(out)


def sample_arrays(samples) -> tuple[Any, Any, Any, Any]:
    """``(q, qd, qdd, tau)`` of a samples object (``dynid.preprocess(log)``), or a ``TypeError``."""
    try:
        return samples.q, samples.qd, samples.qdd, samples.tau
    except AttributeError:
        raise TypeError(
            "samples must have q, qd, qdd and tau arrays (T, n), e.g. dynid.preprocess(log); a "
            f"raw JointLog has no accelerations. Got {type(samples).__name__}."
        ) from None


# --------------------------------------------------------------------------------------------
# Logs without time (module docstring)


def row_differences(q: Float[Array, "T n"]) -> tuple[np.ndarray, np.ndarray]:
    """``(v, a)`` per row of positions ``q (T, n)`` in time order: the central differences
    ``v_t = (q_(t+1) - q_(t-1)) / 2`` (rad per row) and ``a_t = q_(t+1) - 2 q_t + q_(t-1)``
    (rad per row^2), one-sided ``v`` and the neighbour's ``a`` at the two ends (``qd dt`` and
    ``qdd dt^2`` for a constant sample interval ``dt``)."""
    q = np.asarray(q, dtype=np.float64)
    T = q.shape[0]
    v, a = np.zeros_like(q), np.zeros_like(q)
    if T < 3:
        return v, a
    v[1:-1] = 0.5 * (q[2:] - q[:-2])
    v[0], v[-1] = q[1] - q[0], q[-1] - q[-2]
    a[1:-1] = q[2:] - 2.0 * q[1:-1] + q[:-2]
    a[0], a[-1] = a[1], a[-2]
    return v, a


def static_setup(
    robot: Robot,
    q,
    *,
    coulomb: bool = True,
    offsets: bool = True,
    at_rest: str = "zero",
    presliding: float = 0.0,
    inertia: bool = False,
    threshold=None,
    base=None,
) -> IdentificationSetup:
    """The identification model of a log without time (module docstring) for ``robot``.

    ``q (T, n)``: the log's positions (rad), which give the default ``threshold`` (rad, per
    joint: :func:`dynid.model.friction.motion_threshold`, 100 position-resolution steps); a scalar
    or ``(n,)`` threshold replaces it. ``coulomb``/``offsets``: the friction columns (a Coulomb
    coefficient on the friction state, an offset per joint); ``at_rest``, ``presliding``:
    the friction state's rule at rest and Dahl's length
    (:func:`dynid.model.friction.friction_state`);
    ``inertia``: the nominal inertial torque scaled by ``kappa``. ``base``: a precomputed
    ``dynid.base_parameters(robot, static=True)``.
    """
    if not isinstance(robot, Robot):
        raise TypeError(f"robot must be a dynid.Robot, got {type(robot).__name__}")
    if at_rest not in AT_REST:
        raise ValueError(f"at_rest must be one of {AT_REST}, got {at_rest!r}")
    if not presliding >= 0:
        raise ValueError(f"presliding (Dahl's x0, rad) must be >= 0, got {presliding}")
    if robot.transmission is not None:
        raise ValueError(
            "a log without time is identified joint-side: pass the robot without its "
            "transmission (robot.with_transmission(None)) and joint torques"
        )
    n = robot.n_joints
    (q,) = check_sample_states(robot, q=q)
    if threshold is None:
        thr = motion_threshold(q)
    else:
        thr = np.broadcast_to(np.asarray(threshold, dtype=np.float64), (n,)).copy()
        if np.any(np.isnan(thr)) or np.any(thr < 0):
            raise ValueError(f"threshold must be >= 0 rad per joint, got {thr.tolist()}")
    if base is None:
        base = base_parameters(robot, include=("inertial",), static=True)
    elif not getattr(base, "static", False):
        raise ValueError(
            "base must be the gravity base, dynid.base_parameters(robot, static=True): the base "
            "set of moving states has inertia parameters a log at rest does not determine"
        )
    setup = identification_setup(
        robot,
        friction_model("coulomb" if coulomb else "none", eps=0.0, offset=offsets),
        eps=0.0,
        offsets=offsets,
        base=base,
    )
    model = StaticModel(tuple(float(x) for x in thr), at_rest, float(presliding), bool(inertia))
    return dataclasses.replace(setup, static=model)


def static_regressor(setup: IdentificationSetup, q) -> Float[Array, "T n P"]:
    """``Phi (T, n, P)`` (columns ``setup.names``) of a static setup for positions ``q (T, n)``
    (rad) in time order: the gravity base columns, the nominal inertial torque per
    ``kappa`` (with ``inertia``), the Coulomb column of the friction state and the offsets
    (module docstring). The friction state and the differences of each row come from its
    neighbours: pass the whole sequence, then take the rows wanted."""
    model = setup.static
    if model is None:
        raise ValueError(
            "static_regressor takes a static setup (dynid.identification.setup.static_setup)"
        )
    robot = setup.robot
    (q,) = check_sample_states(robot, q=q)
    T, n = q.shape
    dt = q.dtype
    none = friction_model("none", offset=False)
    zero = jnp.zeros_like(q)
    W0 = _full_rows(robot, none, q, zero, zero)
    pos = {int(c): k for k, c in enumerate(rigid_body_columns(n))}
    cols = [W0[..., jnp.asarray([pos[c] for c in setup.base_columns], dtype=jnp.int32)]]
    if model.inertia:
        v, a = row_differences(q)
        W1 = _full_rows(robot, none, q, jnp.asarray(v, dt), jnp.asarray(a, dt))
        p_rb = jnp.concatenate([robot.inertial.reshape(-1), robot.armature]).astype(dt)
        # W(q, v, a) - W(q, 0, 0): the inertial and Coriolis torque per kappa (module docstring)
        cols.append(jnp.einsum("tjp,p->tj", W1 - W0, p_rb)[..., None])
    basis = []  # per joint, in the friction model's column order (setup.friction_names)
    if "coulomb" in setup.friction.terms:
        state = friction_state(q, model.threshold, model.at_rest, model.presliding)
        basis.append(jnp.asarray(state, dt))
    if setup.friction.offset:
        basis.append(jnp.ones((T, n), dt))
    if basis:
        cols.append(motor_columns(jnp.stack(basis, -1), None))
    return jnp.concatenate(cols, axis=-1)
