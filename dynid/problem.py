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
:mod:`dynid.friction` (default: viscous ``qd``, smoothed Coulomb ``tanh(qd / eps)`` with
``eps = 0.01`` rad/s, and a constant offset per joint). The stacked system has ``M = T n`` rows
(sample-major: all joints of sample 1, then sample 2...). The physically consistent estimate
works on the full vector ``[pi (10 n), Ia (n), friction]`` (``setup.full_names``), whose base
parameters are ``full_to_base(setup)`` times it.

Excitation check. Before estimating, the base regressor of the given samples is column-scaled
and its singular values computed: a zero column or a singular value below ``rcond`` times the
largest (``sqrt(machine eps)`` by default) means some base parameters are not excited by these
samples, and :class:`NotExcitedError` (a ``ValueError``) names them.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.base import base_parameters
from dynid.dynamics import regressor
from dynid.friction import NONNEGATIVE, FrictionModel, friction_model, friction_regressor
from dynid.robot import Robot

__all__ = [
    "NotExcitedError",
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
]

_CHUNK = 2048  # samples per regressor call: fixed shapes, one compilation per robot


class NotExcitedError(ValueError):
    """The samples do not excite some base parameters (their names are in the message)."""


# --------------------------------------------------------------------------------------------
# The identification model: which columns, and the base reduction


class IdentificationSetup(eqx.Module):
    """What identification needs besides the data: the robot, the rigid-body base projection
    ``K_rb`` (``n_b x 11 n``: inertial then armature entries of the full vector), the base
    columns of the robot's regressor (``W_rb p_rb = W[:, base_columns] K_rb p_rb``) and the
    friction model. ``names`` are the base parameters' names (rigid-body base, then friction)."""

    robot: Robot
    K_rb: Float[Array, "b r"]
    base_columns: tuple[int, ...] = eqx.field(static=True)
    friction: FrictionModel = eqx.field(static=True)
    rb_names: tuple[str, ...] = eqx.field(static=True)

    @property
    def friction_names(self) -> tuple[str, ...]:
        """Names of the friction parameters, per joint (per motor when the robot has a
        transmission: ``"motor_6.coulomb"``) then per friction column."""
        cols = self.friction.columns
        return tuple(f"{jn}.{c}" for jn in self.robot.motor_names for c in cols)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the base parameters: rigid-body base, then friction."""
        return self.rb_names + self.friction_names

    @property
    def n_base(self) -> int:
        """Number of base parameters (columns of the base regressor)."""
        return len(self.rb_names) + len(self.friction_names)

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
    q, qd, qdd = (jnp.asarray(x) for x in (q, qd, qdd))
    T = q.shape[0]
    L = _padded_length(T)
    out = []
    for s in range(0, T, L):
        k = min(L, T - s)

        def take(x, s=s, k=k):
            x = x[s : s + k]
            return jnp.concatenate([x, jnp.repeat(x[-1:], L - k, 0)]) if k < L else x

        out.append(_phi_chunk(setup.robot, take(q), take(qd), take(qdd), setup.friction)[:k])
    Phi = jnp.concatenate(out, axis=0)
    return Phi if full else Phi[..., jnp.asarray(base_selection(setup))]


def condition_number(Phi: Array) -> float:
    """Ratio of the largest to the smallest singular value of the stacked ``Phi (T, n, P)``."""
    s = jnp.linalg.svd(Phi.reshape(-1, Phi.shape[-1]), compute_uv=False)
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
            raise ValueError(
                f"{name} holds NaN or inf in {rows.size} samples (first: sample {rows[0]}); "
                "drop or repair them (dynid.preprocess interpolates gaps) before identifying"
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
