"""The rigid multibody robot model as a pytree: kinematic tree, inertial parameters, rotor
inertia, friction and limits, with checked methods for its kinematics, dynamics and regressor
``tau = W(q, qd, qdd) p``.

Model
-----
A :class:`Robot` is a kinematic tree of ``n`` moving joints (revolute or prismatic; fixed joints of
the source description are merged into their parent link). Joints are stored in topological
order, ``parent[i] < i`` (``-1`` is the fixed base). Link ``i`` is the body moved by joint ``i``;
its frame is the joint frame, so that

    T_parent_link(q_i) = T_parent_joint[i] @ motion(axis[i], q_i)

with ``motion`` a rotation about ``axis`` by ``q_i`` (revolute) or a translation along it
(prismatic); the axis is expressed in the link frame and passes through its origin. This is the
URDF convention (link frame = joint frame) and Pinocchio's joint frame.

Parameters
----------
Per link, about the LINK FRAME ORIGIN, in link-frame axes (Pinocchio's dynamic parameters)::

    pi_i = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

with ``I = I_com + m (|c|^2 1 - c c^T)`` (parallel axis). Per joint ``[Ia, fv, fc, fo]``: rotor
inertia (armature, reflected to the joint side), viscous and Coulomb friction and a torque offset.
The full vector is ``p = [pi_1, ..., pi_n, (Ia_1, fv_1, fc_1, fo_1), ..., (Ia_n, ..., fo_n)]``:
``10 n`` inertial entries first (link-major), then ``4 n`` joint entries (joint-major), so
``len(p) = 14 n``; :attr:`Robot.parameter_names` names every entry (``"link_3.m_cx"``,
``"joint_2.fv"``).

The joint torque is

    tau = RNEA(q, qd, qdd; pi) + Ia * qdd + fv * qd + fc * sgn(qd) + fo

where ``sgn`` is ``sign`` or, with ``friction_eps = eps`` set, the smooth ``tanh(qd / eps)``.
With a transmission (:meth:`Robot.with_transmission`, :mod:`dynid.model.transmission`: motor
velocities ``qd_m = T qd``) the four joint entries are each *motor's*, and

    tau = RNEA(q, qd, qdd; pi) + T^T (Ia * T qdd + fv * T qd + fc * sgn(C qd) + fo).

Layers
------
This module is the model only: it knows no file format (the loaders are functions that build a
:class:`Robot`: :func:`dynid.model.urdf.robot_from_urdf`, :func:`dynid.model.dh.robot_from_dh`,
:func:`dynid.model.tree.robot_from_tree`) and no algorithm. The algorithms sit below it and read a
robot through its fields: single-sample kernels in :mod:`dynid.dynamics.kernels`, the serial-chain
fast path in :mod:`dynid.dynamics.chain`, the batched, jitted functions in
:mod:`dynid.dynamics.batched`. The
methods of :class:`Robot` are their checked front end: they validate their input (shape, finiteness)
and accept one state ``(n,)`` or a batch ``(N, n)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.dynamics.batched import (
    check_states,
    coriolis,
    coriolis_matrix,
    forward_dynamics,
    forward_kinematics,
    frame_jacobian,
    gravity,
    inverse_dynamics,
    mass_matrix,
    regressor,
)
from dynid.model.transmission import Transmission

__all__ = ["Robot", "INERTIAL_NAMES", "JOINT_PARAMETER_NAMES", "REVOLUTE", "PRISMATIC"]

INERTIAL_NAMES = ("m", "m_cx", "m_cy", "m_cz", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
"""Names of the 10 inertial parameters of a link, in Pinocchio's order (docs/conventions.md)."""

JOINT_PARAMETER_NAMES = ("Ia", "fv", "fc", "fo")
"""Names of the 4 joint parameters: armature, viscous, Coulomb friction, torque offset."""

REVOLUTE = "revolute"
"""Joint type of a rotation about the joint axis."""

PRISMATIC = "prismatic"
"""Joint type of a translation along the joint axis."""


class Robot(eqx.Module):
    """A robot as a pytree: kinematic tree, inertial parameters, rotor inertia, friction, limits.

    Array fields (pytree leaves; ``n`` moving joints, ``m`` extra fixed frames):

    * ``T_parent_joint (n, 4, 4)``: fixed transform from the parent link frame (or the base) to
      the link frame of joint ``i`` at ``q_i = 0``.
    * ``axis (n, 3)``: unit joint axis in the link frame.
    * ``inertial (n, 10)``: link inertial parameters about the link origin (module docstring).
    * ``armature, viscous, coulomb, offset (n,)``: joint-side rotor inertia and friction.
    * ``gravity (3,)``: gravity in the base frame (default ``(0, 0, -9.81)``, as Pinocchio).
    * ``lower, upper, velocity_limit, effort_limit, acceleration_limit (n,)``: limits
      (``+-inf`` where the source gives none).
    * ``T_link_frame (m, 4, 4)``: extra named frames (merged fixed links such as ``tool0``, DH
      frames) rigidly attached to link ``frame_parent[k]`` (``-1``: the base).
    * ``friction_eps ()``: ``0``: Coulomb term ``sign(qd)``; ``eps > 0``: ``tanh(qd / eps)``. A
      leaf, so that changing it (even under ``jit``) reuses the compiled functions.
    * ``transmission``: ``None`` (motor = joint), or a
    :class:`dynid.model.transmission.Transmission`
      (:meth:`with_transmission`): then ``armature``, ``viscous``, ``coulomb`` and ``offset`` are
      the motors' (motor side: kg m^2, N m s/rad, N m), acting through ``T^T``, and the joint
      parameters are named after the motors.

    Static fields (part of the tree structure): ``parent``, ``joint_types`` (``"revolute"`` or
    ``"prismatic"``), ``joint_names``, ``link_names``, ``base_name``, ``frame_names``,
    ``frame_parent``.
    """

    T_parent_joint: Float[Array, "n 4 4"]
    axis: Float[Array, "n 3"]
    inertial: Float[Array, "n 10"]
    armature: Float[Array, " n"]
    viscous: Float[Array, " n"]
    coulomb: Float[Array, " n"]
    offset: Float[Array, " n"]
    gravity_vector: Float[Array, " 3"]
    lower: Float[Array, " n"]
    upper: Float[Array, " n"]
    velocity_limit: Float[Array, " n"]
    effort_limit: Float[Array, " n"]
    acceleration_limit: Float[Array, " n"]
    T_link_frame: Float[Array, "m 4 4"]
    parent: tuple[int, ...] = eqx.field(static=True)
    joint_types: tuple[str, ...] = eqx.field(static=True)
    joint_names: tuple[str, ...] = eqx.field(static=True)
    link_names: tuple[str, ...] = eqx.field(static=True)
    base_name: str = eqx.field(static=True, default="base")
    frame_names: tuple[str, ...] = eqx.field(static=True, default=())
    frame_parent: tuple[int, ...] = eqx.field(static=True, default=())
    friction_eps: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(0.0))
    name: str = eqx.field(static=True, default="robot")
    transmission: Transmission | None = None

    # ---------------------------------------------------------------- construction
    @classmethod
    def create(
        cls,
        *,
        parent: Sequence[int],
        joint_types: Sequence[str],
        T_parent_joint: np.ndarray,
        axis: np.ndarray,
        inertial: np.ndarray,
        joint_names: Sequence[str] | None = None,
        link_names: Sequence[str] | None = None,
        armature=None,
        viscous=None,
        coulomb=None,
        offset=None,
        gravity=(0.0, 0.0, -9.81),
        lower=None,
        upper=None,
        velocity_limit=None,
        effort_limit=None,
        acceleration_limit=None,
        frame_names: Sequence[str] = (),
        frame_parent: Sequence[int] = (),
        T_link_frame: np.ndarray | None = None,
        base_name: str = "base",
        friction_eps: float | None = None,
        name: str = "robot",
    ) -> Robot:
        """Build and validate a robot from plain arrays (see the class docstring for fields)."""
        parent = tuple(int(i) for i in parent)
        n = len(parent)
        if n == 0:
            raise ValueError("a robot needs at least one moving joint")
        for i, pa in enumerate(parent):
            if not -1 <= pa < i:
                raise ValueError(
                    f"parent[{i}] = {pa}: joints must be in topological order (-1 <= parent[i] < i)"
                )
        joint_types = tuple(str(t) for t in joint_types)
        for i, t in enumerate(joint_types):
            if t not in (REVOLUTE, PRISMATIC):
                raise ValueError(f"joint {i}: type {t!r} unsupported (revolute or prismatic)")
        if len(joint_types) != n:
            raise ValueError(f"joint_types has {len(joint_types)} entries, expected {n}")
        joint_names = (
            tuple(joint_names) if joint_names else tuple(f"joint_{i + 1}" for i in range(n))
        )
        link_names = tuple(link_names) if link_names else tuple(f"link_{i + 1}" for i in range(n))
        if len(joint_names) != n or len(link_names) != n:
            raise ValueError(f"joint_names and link_names need {n} entries each")
        if len(set(joint_names)) != n or len(set(link_names)) != n:
            raise ValueError("joint and link names must be unique")

        def vec(x, default):
            if x is None:
                return np.full(n, default, dtype=float)
            x = np.asarray(x, dtype=float).reshape(-1)
            if x.shape != (n,):
                raise ValueError(f"per-joint array of shape {x.shape}, expected ({n},)")
            return x

        T = np.asarray(T_parent_joint, dtype=float)
        ax = np.asarray(axis, dtype=float)
        inert = np.asarray(inertial, dtype=float)
        if T.shape != (n, 4, 4) or ax.shape != (n, 3) or inert.shape != (n, 10):
            raise ValueError(
                f"T_parent_joint {T.shape}, axis {ax.shape}, inertial {inert.shape}: expected "
                f"({n}, 4, 4), ({n}, 3), ({n}, 10)"
            )
        norms = np.linalg.norm(ax, axis=1)
        if np.any(norms < 1e-12):
            bad = joint_names[int(np.argmin(norms))]
            raise ValueError(f"joint {bad!r} has a zero axis")
        ax = ax / norms[:, None]
        frame_names = tuple(frame_names)
        frame_parent = tuple(int(i) for i in frame_parent)
        if T_link_frame is None:
            T_link_frame = np.zeros((0, 4, 4))
        T_link_frame = np.asarray(T_link_frame, dtype=float).reshape(-1, 4, 4)
        if not len(frame_names) == len(frame_parent) == T_link_frame.shape[0]:
            raise ValueError("frame_names, frame_parent and T_link_frame differ in length")
        return cls(
            T_parent_joint=jnp.asarray(T),
            axis=jnp.asarray(ax),
            inertial=jnp.asarray(inert),
            armature=jnp.asarray(vec(armature, 0.0)),
            viscous=jnp.asarray(vec(viscous, 0.0)),
            coulomb=jnp.asarray(vec(coulomb, 0.0)),
            offset=jnp.asarray(vec(offset, 0.0)),
            gravity_vector=jnp.asarray(np.asarray(gravity, dtype=float).reshape(3)),
            lower=jnp.asarray(vec(lower, -np.inf)),
            upper=jnp.asarray(vec(upper, np.inf)),
            velocity_limit=jnp.asarray(vec(velocity_limit, np.inf)),
            effort_limit=jnp.asarray(vec(effort_limit, np.inf)),
            acceleration_limit=jnp.asarray(vec(acceleration_limit, np.inf)),
            T_link_frame=jnp.asarray(T_link_frame),
            parent=parent,
            joint_types=joint_types,
            joint_names=joint_names,
            link_names=link_names,
            base_name=base_name,
            frame_names=frame_names,
            frame_parent=frame_parent,
            friction_eps=jnp.asarray(0.0 if friction_eps is None else float(friction_eps)),
            name=name,
        )

    # ---------------------------------------------------------------- parameters
    @property
    def n_joints(self) -> int:
        """Number ``n`` of moving joints (and links)."""
        return len(self.parent)

    @property
    def n_parameters(self) -> int:
        """Length ``14 n`` of the full parameter vector."""
        return 14 * self.n_joints

    @property
    def prismatic(self) -> np.ndarray:
        """``(n,)`` booleans: which joints are prismatic (the others are revolute)."""
        return np.array([t == PRISMATIC for t in self.joint_types])

    @property
    def subtree_mask(self) -> np.ndarray:
        """``mask[j, i] = 1`` when link ``i`` is joint ``j``'s child link or a descendant."""
        n = self.n_joints
        mask = np.eye(n)
        for i in range(n):
            a = self.parent[i]
            while a >= 0:
                mask[a, i] = 1.0
                a = self.parent[a]
        return mask

    @property
    def is_chain(self) -> bool:
        """Serial chain in order: joint ``i``'s parent is joint ``i - 1`` (the first: the base)."""
        return all(pa == i - 1 for i, pa in enumerate(self.parent))

    @property
    def motor_names(self) -> tuple[str, ...]:
        """Who carries the rotor inertia and friction: the transmission's motors, else the
        joints (their names)."""
        return self.joint_names if self.transmission is None else self.transmission.motor_names

    @property
    def parameters(self) -> Float[Array, " p"]:
        """Full parameter vector ``[pi_1..pi_n (10 each), (Ia, fv, fc, fo) per joint]``."""
        joint = jnp.stack([self.armature, self.viscous, self.coulomb, self.offset], axis=-1)
        return jnp.concatenate([self.inertial.reshape(-1), joint.reshape(-1)])

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Name of every entry of :attr:`parameters` (``"link_3.m_cx"``, ``"joint_2.fv"``; with a
        transmission ``"motor_6.Ia"``: :attr:`motor_names`)."""
        inert = [f"{ln}.{k}" for ln in self.link_names for k in INERTIAL_NAMES]
        joint = [f"{jn}.{k}" for jn in self.motor_names for k in JOINT_PARAMETER_NAMES]
        return tuple(inert + joint)

    def parameter_kinds(self) -> np.ndarray:
        """Per entry of :attr:`parameters`: ``"inertial"``, ``"armature"``, ``"friction"``
        (viscous, Coulomb) or ``"offset"``."""
        kinds = ["inertial"] * (10 * self.n_joints)
        kinds += ["armature", "friction", "friction", "offset"] * self.n_joints
        return np.array(kinds)

    def with_parameters(self, p) -> Robot:
        """A copy with the full parameter vector replaced (same layout as :attr:`parameters`)."""
        n = self.n_joints
        p = jnp.asarray(p)
        if p.shape != (14 * n,):
            raise ValueError(
                f"parameter vector of shape {p.shape}, expected ({14 * n},) = 10 inertial per "
                f"link + 4 (Ia, fv, fc, fo) per joint for {n} joints"
            )
        inert = p[: 10 * n].reshape(n, 10)
        joint = p[10 * n :].reshape(n, 4)
        return eqx.tree_at(
            lambda r: (r.inertial, r.armature, r.viscous, r.coulomb, r.offset),
            self,
            (inert, joint[:, 0], joint[:, 1], joint[:, 2], joint[:, 3]),
        )

    def with_transmission(
        self, transmission: Transmission | None, armature=None, viscous=None, coulomb=None,
        offset=None,
    ) -> Robot:  # fmt: skip
        """A copy driven through ``transmission`` (``None``: motor = joint again).

        The rotor inertia and friction become the motors' (motor side, module docstring of
        :mod:`dynid.model.transmission`): ``armature``, ``viscous``, ``coulomb``, ``offset``
        ``(n,)`` give them (kg m^2, N m s/rad, N m, N m; default: zero, since joint-side values do
        not carry over to motors).
        """
        n = self.n_joints
        if transmission is not None:
            if not isinstance(transmission, Transmission):
                raise TypeError(
                    "transmission must be a dynid.Transmission (dynid.Transmission.create("
                    f"ratios, coupling)), got {type(transmission).__name__}"
                )
            if transmission.n_motors != n:
                raise ValueError(
                    f"the transmission has {transmission.n_motors} motors but {self.name!r} has "
                    f"{n} joints: one motor per joint"
                )
            transmission = jax.tree_util.tree_map(
                lambda x: jnp.asarray(x, self.gravity_vector.dtype), transmission
            )
        dt = self.gravity_vector.dtype

        def vec(x, name):
            if x is None:
                return jnp.zeros(n, dt)
            x = jnp.asarray(x, dt).reshape(-1)
            if x.shape != (n,):
                raise ValueError(f"{name} has shape {x.shape}, expected ({n},): one per motor")
            return x

        out = dataclasses.replace(self, transmission=transmission)
        return eqx.tree_at(
            lambda r: (r.armature, r.viscous, r.coulomb, r.offset),
            out,
            tuple(
                vec(x, k)
                for x, k in (
                    (armature, "armature"), (viscous, "viscous"), (coulomb, "coulomb"),
                    (offset, "offset"),
                )
            ),
        )  # fmt: skip

    def with_friction_eps(self, eps: float | None) -> Robot:
        """A copy whose Coulomb term is ``tanh(qd / eps)`` (``None``: ``sign(qd)``)."""
        e = jnp.asarray(0.0 if eps is None else eps, dtype=self.gravity_vector.dtype)
        return eqx.tree_at(lambda r: r.friction_eps, self, e)

    def without_friction(self) -> Robot:
        """A copy with armature, friction and offset set to zero (a pure rigid-body model)."""
        z = jnp.zeros_like(self.armature)
        return eqx.tree_at(
            lambda r: (r.armature, r.viscous, r.coulomb, r.offset), self, (z, z, z, z)
        )

    def with_gravity(self, g) -> Robot:
        """A copy with the gravity vector ``g`` (base frame) replaced."""
        g = jnp.asarray(g, dtype=self.gravity_vector.dtype)
        return eqx.tree_at(lambda r: r.gravity_vector, self, g)

    def link_index(self, link: str | int) -> tuple[int, Array | None]:
        """Resolve a link or frame name (or index) to ``(link index, T_link_frame or None)``."""
        if isinstance(link, int | np.integer):
            if not 0 <= int(link) < self.n_joints:
                raise ValueError(f"link index {link} out of range 0..{self.n_joints - 1}")
            return int(link), None
        if link in self.link_names:
            return self.link_names.index(link), None
        if link in self.frame_names:
            k = self.frame_names.index(link)
            return self.frame_parent[k], self.T_link_frame[k]
        raise ValueError(
            f"unknown link or frame {link!r}; links: {self.link_names}, frames: {self.frame_names}"
        )

    # ---------------------------------------------------------------- user-facing methods
    def forward_kinematics(self, q) -> Float[Array, "*N n 4 4"]:
        """``T_base_link`` of every link, ``(n, 4, 4)`` or ``(N, n, 4, 4)``."""
        (q,), single = check_states(self, q=q)
        out = forward_kinematics(self, q)
        return out[0] if single else out

    def frame_pose(self, q, frame: str | int) -> Float[Array, "*N 4 4"]:
        """``T_base_frame`` of one link or extra frame (e.g. ``"tool0"``, ``"flange"``)."""
        (q,), single = check_states(self, q=q)
        i, T_lf = self.link_index(frame)
        if i < 0:
            out = jnp.broadcast_to(T_lf, (q.shape[0], 4, 4))
        else:
            T = forward_kinematics(self, q)[:, i]
            out = T if T_lf is None else T @ T_lf
        return out[0] if single else out

    def jacobian(self, q, link: str | int = -1) -> Float[Array, "*N 6 n"]:
        """Geometric Jacobian of a link or frame origin, ``[v; omega]`` in base axes.

        ``J = [dp/dq; omega/qd]``: rows 0-2 the linear velocity of the frame origin, rows 3-5 the
        angular velocity, both in base coordinates (pytorch-kinematics' convention). ``link=-1``
        is the last link.
        """
        (q,), single = check_states(self, q=q)
        if isinstance(link, int | np.integer) and link < 0:
            link = self.n_joints + int(link)
        i, T_lf = self.link_index(link)
        if T_lf is None:
            T_lf = jnp.eye(4, dtype=self.T_parent_joint.dtype)
        out = frame_jacobian(self, q, jnp.asarray(i), T_lf)
        return out[0] if single else out

    def inverse_dynamics(self, q, qd, qdd) -> Float[Array, "*N n"]:
        """Joint torques ``tau`` (RNEA + armature + friction + offset), batched."""
        (q, qd, qdd), single = check_states(self, q=q, qd=qd, qdd=qdd)
        out = inverse_dynamics(self, q, qd, qdd)
        return out[0] if single else out

    def regressor(self, q, qd, qdd) -> Float[Array, "*N n p"]:
        """The regressor ``W (n, 14 n)`` with ``tau = W @ robot.parameters``, batched."""
        (q, qd, qdd), single = check_states(self, q=q, qd=qd, qdd=qdd)
        out = regressor(self, q, qd, qdd)
        return out[0] if single else out

    def mass_matrix(self, q) -> Float[Array, "*N n n"]:
        """Joint-space inertia matrix ``M(q)`` including armature."""
        (q,), single = check_states(self, q=q)
        out = mass_matrix(self, q)
        return out[0] if single else out

    def gravity(self, q) -> Float[Array, "*N n"]:
        """Gravity torques ``g(q)`` (no friction, no offset)."""
        (q,), single = check_states(self, q=q)
        out = gravity(self, q)
        return out[0] if single else out

    def coriolis(self, q, qd, matrix: bool = False):
        """Coriolis and centrifugal torques ``C(q, qd) qd``; with ``matrix=True`` the matrix
        ``C(q, qd)`` built from the Christoffel symbols of ``M`` (so ``M_dot - 2 C`` is
        skew-symmetric)."""
        (q, qd), single = check_states(self, q=q, qd=qd)
        out = coriolis_matrix(self, q, qd) if matrix else coriolis(self, q, qd)
        return out[0] if single else out

    def forward_dynamics(self, q, qd, tau) -> Float[Array, "*N n"]:
        """Joint accelerations ``qdd = M^-1 (tau - h(q, qd))``, friction and offset included."""
        (q, qd, tau), single = check_states(self, q=q, qd=qd, tau=tau)
        out = forward_dynamics(self, q, qd, tau)
        return out[0] if single else out

    def __repr__(self) -> str:  # compact: arrays are long
        types = "".join("R" if t == REVOLUTE else "P" for t in self.joint_types)
        return f"Robot({self.name!r}, n_joints={self.n_joints}, joints={types})"
