"""Rigid multibody robot models as pytrees: kinematics, recursive Newton-Euler dynamics and the
dynamic regressor ``tau = W(q, qd, qdd) p``.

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

Spatial algebra follows Featherstone, *Rigid Body Dynamics Algorithms* (2008): motion vectors
``[omega; v_O]``, force vectors ``[n_O; f]``, angular part first. Gravity enters as a fictitious
base acceleration ``-g``. The regressor is the classic one (Atkeson, An and Hollerbach 1986; Khalil
and Dombre 2002): each link's wrench is linear in its ``pi_i``, ``f_i = Y_i pi_i``; all wrenches are
moved to the base frame and projected on the joint screws, ``W[j, i] = S_j^0 . Y_i^0`` for every
link ``i`` in the subtree of joint ``j``.

All heavy functions are module-level, jitted, and take the robot as a pytree argument: a robot
with new parameter values (:meth:`Robot.with_parameters`) reuses the compiled code. The methods of
:class:`Robot` validate their input (shape, finiteness) and accept one state ``(n,)`` or a batch
``(N, n)``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "Robot",
    "NormalEquations",
    "INERTIAL_NAMES",
    "JOINT_PARAMETER_NAMES",
    "forward_kinematics",
    "inverse_dynamics",
    "regressor",
    "mass_matrix",
    "gravity",
    "coriolis",
    "coriolis_matrix",
    "forward_dynamics",
    "jacobian",
    "regressor_normal_equations",
    "inertial_from_com",
    "check_state",
]

INERTIAL_NAMES = ("m", "m_cx", "m_cy", "m_cz", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
"""Names of the 10 inertial parameters of a link, in DESIGN.md / Pinocchio order."""

JOINT_PARAMETER_NAMES = ("Ia", "fv", "fc", "fo")
"""Names of the 4 joint parameters: armature, viscous, Coulomb friction, torque offset."""

REVOLUTE = "revolute"
PRISMATIC = "prismatic"


# --------------------------------------------------------------------------------------------
# small numpy helpers used by the loaders (concrete values, float64)


def inertial_from_com(
    mass: float,
    com: Sequence[float],
    inertia_com: np.ndarray,
    R_link_inertia: np.ndarray | None = None,
) -> np.ndarray:
    """10 inertial parameters about the link origin from mass, COM and the inertia about the COM.

    ``com`` is the centre of mass in link coordinates; ``inertia_com`` (3x3) is expressed in the
    axes of a frame rotated by ``R_link_inertia`` from the link axes (URDF's inertial ``rpy``;
    identity if ``None``). Returns ``[m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with
    ``I = R I_com R^T + m (|c|^2 1 - c c^T)``.
    """
    c = np.asarray(com, dtype=float).reshape(3)
    Ic = np.asarray(inertia_com, dtype=float).reshape(3, 3)
    if R_link_inertia is not None:
        Ic = R_link_inertia @ Ic @ R_link_inertia.T
    I = Ic + mass * (c @ c * np.eye(3) - np.outer(c, c))
    return np.array(
        [mass, *(mass * c), I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]], dtype=float
    )


def transform_inertial(pi: np.ndarray, T_a_b: np.ndarray) -> np.ndarray:
    """Express the inertial parameters ``pi`` (about the origin of frame b) about frame a."""
    m = pi[0]
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    I_b = _sym_np(pi[4:])
    if m > 0:
        c_b = pi[1:4] / m
        Ic_b = I_b - m * (c_b @ c_b * np.eye(3) - np.outer(c_b, c_b))
        return inertial_from_com(m, R @ c_b + t, R @ Ic_b @ R.T)
    # massless: inertia about any point is the same rotated tensor (and h = 0)
    I_a = R @ I_b @ R.T
    return np.array(
        [0.0, 0, 0, 0, I_a[0, 0], I_a[0, 1], I_a[1, 1], I_a[0, 2], I_a[1, 2], I_a[2, 2]]
    )


def _sym_np(v: np.ndarray) -> np.ndarray:
    xx, xy, yy, xz, yz, zz = v
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], dtype=float)


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose_np(xyz: Sequence[float] = (0, 0, 0), rpy: Sequence[float] = (0, 0, 0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


# --------------------------------------------------------------------------------------------
# the model


class NormalEquations(NamedTuple):
    """Accumulated least-squares normal equations of ``tau = W p``.

    ``WtW = sum W^T W``, ``Wty = sum W^T tau``, ``yty = sum |tau|^2``, ``n_rows`` the number of
    scalar equations (samples x joints). The least-squares estimate solves ``WtW p = Wty`` and
    the residual sum of squares is ``yty - 2 p.Wty + p.WtW p``.
    """

    WtW: Float[Array, "p p"]
    Wty: Float[Array, " p"]
    yty: Float[Array, ""]
    n_rows: Float[Array, ""]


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

    @classmethod
    def from_urdf(cls, path, **kwargs) -> Robot:
        """Load a URDF file (see :func:`dynid.urdf.robot_from_urdf`)."""
        from dynid.urdf import robot_from_urdf

        return robot_from_urdf(path, **kwargs)

    @classmethod
    def from_dh(cls, table, modified: bool = False, inertials=None, **kwargs) -> Robot:
        """Build from a Denavit-Hartenberg table (see :func:`dynid.dh.robot_from_dh`)."""
        from dynid.dh import robot_from_dh

        return robot_from_dh(table, modified=modified, inertials=inertials, **kwargs)

    # ---------------------------------------------------------------- parameters
    @property
    def n_joints(self) -> int:
        return len(self.parent)

    @property
    def n_parameters(self) -> int:
        return 14 * self.n_joints

    @property
    def parameters(self) -> Float[Array, " p"]:
        """Full parameter vector ``[pi_1..pi_n (10 each), (Ia, fv, fc, fo) per joint]``."""
        joint = jnp.stack([self.armature, self.viscous, self.coulomb, self.offset], axis=-1)
        return jnp.concatenate([self.inertial.reshape(-1), joint.reshape(-1)])

    @property
    def parameter_names(self) -> tuple[str, ...]:
        inert = [f"{ln}.{k}" for ln in self.link_names for k in INERTIAL_NAMES]
        joint = [f"{jn}.{k}" for jn in self.joint_names for k in JOINT_PARAMETER_NAMES]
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
        (q,), single = _boundary(self, q=q)
        out = forward_kinematics(self, q)
        return out[0] if single else out

    def frame_pose(self, q, frame: str | int) -> Float[Array, "*N 4 4"]:
        """``T_base_frame`` of one link or extra frame (e.g. ``"tool0"``, ``"flange"``)."""
        (q,), single = _boundary(self, q=q)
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
        (q,), single = _boundary(self, q=q)
        if isinstance(link, int | np.integer) and link < 0:
            link = self.n_joints + int(link)
        i, T_lf = self.link_index(link)
        if T_lf is None:
            T_lf = jnp.eye(4, dtype=self.T_parent_joint.dtype)
        out = _jacobian_batch(self, q, jnp.asarray(i), T_lf)
        return out[0] if single else out

    def inverse_dynamics(self, q, qd, qdd) -> Float[Array, "*N n"]:
        """Joint torques ``tau`` (RNEA + armature + friction + offset), batched."""
        (q, qd, qdd), single = _boundary(self, q=q, qd=qd, qdd=qdd)
        out = inverse_dynamics(self, q, qd, qdd)
        return out[0] if single else out

    def regressor(self, q, qd, qdd) -> Float[Array, "*N n p"]:
        """The regressor ``W (n, 14 n)`` with ``tau = W @ robot.parameters``, batched."""
        (q, qd, qdd), single = _boundary(self, q=q, qd=qd, qdd=qdd)
        out = regressor(self, q, qd, qdd)
        return out[0] if single else out

    def mass_matrix(self, q) -> Float[Array, "*N n n"]:
        """Joint-space inertia matrix ``M(q)`` including armature."""
        (q,), single = _boundary(self, q=q)
        out = mass_matrix(self, q)
        return out[0] if single else out

    def gravity(self, q) -> Float[Array, "*N n"]:
        """Gravity torques ``g(q)`` (no friction, no offset)."""
        (q,), single = _boundary(self, q=q)
        out = gravity(self, q)
        return out[0] if single else out

    def coriolis(self, q, qd, matrix: bool = False):
        """Coriolis and centrifugal torques ``C(q, qd) qd``; with ``matrix=True`` the matrix
        ``C(q, qd)`` built from the Christoffel symbols of ``M`` (so ``M_dot - 2 C`` is
        skew-symmetric)."""
        (q, qd), single = _boundary(self, q=q, qd=qd)
        out = coriolis_matrix(self, q, qd) if matrix else coriolis(self, q, qd)
        return out[0] if single else out

    def forward_dynamics(self, q, qd, tau) -> Float[Array, "*N n"]:
        """Joint accelerations ``qdd = M^-1 (tau - h(q, qd))``, friction and offset included."""
        (q, qd, tau), single = _boundary(self, q=q, qd=qd, tau=tau)
        out = forward_dynamics(self, q, qd, tau)
        return out[0] if single else out

    def __repr__(self) -> str:  # compact: arrays are long
        types = "".join("R" if t == REVOLUTE else "P" for t in self.joint_types)
        return f"Robot({self.name!r}, n_joints={self.n_joints}, joints={types})"


# --------------------------------------------------------------------------------------------
# boundary checks


def check_state(robot: Robot, name: str, x) -> tuple[Array, bool]:
    """Validate one state array: ``(n,)`` or ``(N, n)``, finite. Returns ``(x (N, n), single)``."""
    n = robot.n_joints
    if isinstance(x, jax.core.Tracer):
        x = jnp.asarray(x)
    else:
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(robot.T_parent_joint.dtype)
    if x.ndim not in (1, 2) or x.shape[-1] != n:
        raise ValueError(
            f"{name} has shape {x.shape}; expected ({n},) or (N, {n}) for the {n} joints of "
            f"{robot.name!r} ({', '.join(robot.joint_names)})"
        )
    if not isinstance(x, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(x))):
        bad = np.argwhere(~np.isfinite(np.asarray(x)))[0]
        raise ValueError(
            f"{name} contains NaN or inf (first at index {tuple(int(b) for b in bad)}); remove or "
            "interpolate those samples before calling"
        )
    single = x.ndim == 1
    return (x[None] if single else x), single


def _boundary(robot: Robot, **arrays) -> tuple[tuple[Array, ...], bool]:
    out, singles, lens = [], [], []
    for name, x in arrays.items():
        x2, single = check_state(robot, name, x)
        out.append(x2)
        singles.append(single)
        lens.append(x2.shape[0])
    if len(set(lens)) > 1:
        shapes = ", ".join(f"{k} {o.shape}" for k, o in zip(arrays, out, strict=True))
        raise ValueError(f"state arrays have different numbers of samples: {shapes}")
    return tuple(out), all(singles)


# --------------------------------------------------------------------------------------------
# single-sample kernels (pure JAX)


def _skew_cross(a, b):
    return jnp.cross(a, b)


def _joint_transforms(robot: Robot, q: Float[Array, " n"]):
    """Parent-to-link rotations ``R (n, 3, 3)`` and translations ``p (n, 3)`` at ``q``."""
    T0 = robot.T_parent_joint
    R0, p0 = T0[:, :3, :3], T0[:, :3, 3]
    a = robot.axis
    prism = np.array([t == PRISMATIC for t in robot.joint_types])
    theta = jnp.where(prism, 0.0, q)
    # Rodrigues: exact for a unit axis
    K = jnp.zeros((a.shape[0], 3, 3), dtype=a.dtype)
    K = K.at[:, 0, 1].set(-a[:, 2]).at[:, 0, 2].set(a[:, 1])
    K = K.at[:, 1, 0].set(a[:, 2]).at[:, 1, 2].set(-a[:, 0])
    K = K.at[:, 2, 0].set(-a[:, 1]).at[:, 2, 1].set(a[:, 0])
    s, c = jnp.sin(theta)[:, None, None], jnp.cos(theta)[:, None, None]
    eye = jnp.eye(3, dtype=a.dtype)
    Rq = eye + s * K + (1 - c) * _mm(K, K)
    R = _mm(R0, Rq)
    d = jnp.where(prism, q, 0.0)
    p = p0 + _mv(R0, a * d[:, None])
    return R, p


def _mv(A, x):
    # elementwise form of A @ x: inside scans under nested forward-mode derivatives, XLA:CPU's
    # dot emitter can hit an unsupported layout (a hard abort), which broadcasting avoids
    return jnp.sum(A * x[..., None, :], axis=-1)


def _mm(A, B):
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _parent_index(robot: Robot):
    """Parent indices as an int array (``-1``: base) for use inside ``lax.scan``."""
    return jnp.asarray(np.array(robot.parent, dtype=np.int32))


def _fk_single(robot: Robot, q):
    """World rotations ``(n, 3, 3)`` and positions ``(n, 3)`` of every link frame.

    A ``lax.scan`` over the joints in topological order (trees included: each step reads its
    parent's pose from the carried buffer), so that the compiled program does not grow with n.
    """
    R, p = _joint_transforms(robot, q)
    n = robot.n_joints
    eye = jnp.eye(3, dtype=R.dtype)

    def step(carry, xs):
        Rw, pw = carry
        i, pa, Ri, pi = xs
        root = pa < 0
        pa_ = jnp.maximum(pa, 0)
        Rp = jnp.where(root, eye, Rw[pa_])
        pp = jnp.where(root, 0.0, pw[pa_])
        Rw = Rw.at[i].set(_mm(Rp, Ri))
        pw = pw.at[i].set(pp + _mv(Rp, pi))
        return (Rw, pw), None

    init = (jnp.zeros((n, 3, 3), R.dtype), jnp.zeros((n, 3), R.dtype))
    (Rw, pw), _ = jax.lax.scan(step, init, (jnp.arange(n), _parent_index(robot), R, p))
    return Rw, pw


def _motion_subspace(robot: Robot):
    """Joint screws in the link frame: angular part ``(n, 3)`` and linear part ``(n, 3)``."""
    prism = np.array([t == PRISMATIC for t in robot.joint_types])[:, None]
    Sw = jnp.where(prism, 0.0, robot.axis)
    Sv = jnp.where(prism, robot.axis, 0.0)
    return Sw, Sv


def _kinematics_recursion(robot: Robot, q, qd, qdd, g):
    """Forward pass of RNEA: link-frame ``w, v, dw, dv`` (each ``(n, 3)``) and ``R, p``.

    Base: ``v_0 = 0``, ``a_0 = [0; -g]`` so gravity appears as an upward acceleration.
    """
    R, p = _joint_transforms(robot, q)
    Sw, Sv = _motion_subspace(robot)
    n = robot.n_joints
    dt = R.dtype

    def step(carry, xs):
        i, pa, Ri, pi, sw_, sv_, qdi, qddi = xs
        root = pa < 0
        pa_ = jnp.maximum(pa, 0)
        w_p = jnp.where(root, 0.0, carry[0][pa_])
        v_p = jnp.where(root, 0.0, carry[1][pa_])
        dw_p = jnp.where(root, 0.0, carry[2][pa_])
        dv_p = jnp.where(root, -g, carry[3][pa_])
        Rt = Ri.T
        # X_{i <- parent} applied to motion vectors
        w = _mv(Rt, w_p)
        v = _mv(Rt, v_p + jnp.cross(w_p, pi))
        dw = _mv(Rt, dw_p)
        dv = _mv(Rt, dv_p + jnp.cross(dw_p, pi))
        sw, sv = sw_ * qdi, sv_ * qdi
        w = w + sw
        v = v + sv
        # a_i = X a_p + S qdd + v_i x (S qd)   (spatial cross product, Featherstone eq. 2.31)
        dw = dw + sw_ * qddi + jnp.cross(w, sw)
        dv = dv + sv_ * qddi + jnp.cross(w, sv) + jnp.cross(v, sw)
        new = tuple(c.at[i].set(x) for c, x in zip(carry, (w, v, dw, dv), strict=True))
        return new, None

    init = tuple(jnp.zeros((n, 3), dt) for _ in range(4))
    xs = (jnp.arange(n), _parent_index(robot), R, p, Sw, Sv, qd, qdd)
    (W, V, DW, DV), _ = jax.lax.scan(step, init, xs)
    return (W, V, DW, DV), (R, p), (Sw, Sv)


def _sym(v):
    xx, xy, yy, xz, yz, zz = v[0], v[1], v[2], v[3], v[4], v[5]
    return jnp.stack([jnp.stack([xx, xy, xz]), jnp.stack([xy, yy, yz]), jnp.stack([xz, yz, zz])])


def _link_wrench(pi, w, v, dw, dv):
    """Wrench ``[n_O; f]`` on a link about its origin: ``I a + v x* I v`` (linear in ``pi``)."""
    m, h, I = pi[0], pi[1:4], _sym(pi[4:10])
    Iv_n = _mv(I, w) + jnp.cross(h, v)
    Iv_f = m * v - jnp.cross(h, w)
    Ia_n = _mv(I, dw) + jnp.cross(h, dv)
    Ia_f = m * dv - jnp.cross(h, dw)
    n = Ia_n + jnp.cross(w, Iv_n) + jnp.cross(v, Iv_f)
    f = Ia_f + jnp.cross(w, Iv_f)
    return jnp.concatenate([n, f])


def _cross_matrix(x):
    """``[x]_x`` with ``[x]_x y = x cross y``, batched over leading axes."""
    z = jnp.zeros_like(x[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -x[..., 2], x[..., 1]], -1),
            jnp.stack([x[..., 2], z, -x[..., 0]], -1),
            jnp.stack([-x[..., 1], x[..., 0], z], -1),
        ],
        -2,
    )


def _link_regressor(w, v, dw, dv):
    """``Y (..., 6, 10)`` with ``_link_wrench(pi, w, v, dw, dv) = Y pi`` (closed form).

    From ``n = I dw + w x I w + h x dv + w x (h x v) - v x (h x w)`` and
    ``f = m (dv + w x v) - h x dw - w x (h x w)``: the ``h`` blocks are
    ``-[dv] - [w][v] + [v][w]`` (moment) and ``[dw] + [w][w]`` (force), the inertia block is
    ``L(dw) + [w] L(w)`` with ``I x = L(x) (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``.
    """
    Wx, Vx, DWx, DVx = (_cross_matrix(x) for x in (w, v, dw, dv))
    z = jnp.zeros_like(w[..., 0])

    def L(x):
        x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
        return jnp.stack(
            [
                jnp.stack([x0, x1, z, x2, z, z], -1),
                jnp.stack([z, x0, x1, z, x2, z], -1),
                jnp.stack([z, z, z, x0, x1, x2], -1),
            ],
            -2,
        )

    N_h = -DVx - _mm(Wx, Vx) + _mm(Vx, Wx)
    F_h = DWx + _mm(Wx, Wx)
    N_I = L(dw) + _mm(Wx, L(w))
    F_m = (dv + jnp.cross(w, v))[..., :, None]
    zeros3 = jnp.zeros(w.shape[:-1] + (3, 1), w.dtype)
    zeros36 = jnp.zeros(w.shape[:-1] + (3, 6), w.dtype)
    top = jnp.concatenate([zeros3, N_h, N_I], axis=-1)
    bottom = jnp.concatenate([F_m, F_h, zeros36], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def _friction(robot: Robot, qd):
    eps = robot.friction_eps
    smooth = eps > 0
    safe = jnp.where(smooth, eps, 1.0)  # no 0/0 in the branch that is not taken (nor its grad)
    return jnp.where(smooth, jnp.tanh(qd / safe), jnp.sign(qd))


def _rnea_single(robot: Robot, q, qd, qdd, g, joint_terms: bool = True):
    (W, V, DW, DV), (R, p), (Sw, Sv) = _kinematics_recursion(robot, q, qd, qdd, g)
    wrench = jax.vmap(_link_wrench)(robot.inertial, W, V, DW, DV)  # (n, 6)
    n = robot.n_joints

    def step(f, xs):
        # backward pass: joint torque, then the wrench moved to the parent (X*_{parent <- i})
        i, pa, Ri, pi, sw, sv = xs
        tau_i = jnp.sum(sw * f[i, :3]) + jnp.sum(sv * f[i, 3:])
        fR = _mv(Ri, f[i, 3:])
        nR = _mv(Ri, f[i, :3]) + jnp.cross(pi, fR)
        add = jnp.where(pa < 0, 0.0, jnp.concatenate([nR, fR]))
        f = f.at[jnp.maximum(pa, 0)].add(add)
        return f, tau_i

    xs = (jnp.arange(n), _parent_index(robot), R, p, Sw, Sv)
    _, tau = jax.lax.scan(step, wrench, xs, reverse=True)
    if joint_terms:
        tau = (
            tau
            + robot.armature * qdd
            + robot.viscous * qd
            + robot.coulomb * _friction(robot, qd)
            + robot.offset
        )
    return tau


def _subtree_mask(robot: Robot) -> np.ndarray:
    """``mask[j, i] = 1`` when link ``i`` is joint ``j``'s child link or one of its descendants."""
    n = robot.n_joints
    mask = np.eye(n)
    for i in range(n):
        a = robot.parent[i]
        while a >= 0:
            mask[a, i] = 1.0
            a = robot.parent[a]
    return mask


def _regressor_single(robot: Robot, q, qd, qdd):
    n = robot.n_joints
    g = robot.gravity_vector
    (W, V, DW, DV), _, (Sw, Sv) = _kinematics_recursion(robot, q, qd, qdd, g)
    # Y_i = d f_i / d pi_i (6 x 10), f_i = Y_i pi_i
    Y = _link_regressor(W, V, DW, DV)
    # move every link wrench to the base frame (moment about the base origin)
    Rw, pw = _fk_single(robot, q)
    # broadcast-and-sum instead of einsum: under vmap an einsum becomes a batched dot of 3x3
    # blocks, which XLA:CPU runs one tiny matrix at a time
    Yf = _mm(Rw, Y[:, 3:])
    Yn = _mm(Rw, Y[:, :3]) + jnp.cross(pw[:, :, None], Yf, axis=1)
    # joint screws in the base frame: S^0 = [R s_w; p x (R s_w) + R s_v]
    Sw0 = _mv(Rw, Sw)
    Sv0 = jnp.cross(pw, Sw0) + _mv(Rw, Sv)
    Wi = jnp.sum(Sw0[:, None, :, None] * Yn[None], axis=2) + jnp.sum(
        Sv0[:, None, :, None] * Yf[None], axis=2
    )
    Wi = Wi * jnp.asarray(_subtree_mask(robot), dtype=Wi.dtype)[:, :, None]
    Wi = Wi.reshape(n, 10 * n)
    eye = jnp.eye(n, dtype=W.dtype)
    cols = jnp.stack([eye * qdd, eye * qd, eye * _friction(robot, qd), eye], axis=-1)  # (n, n, 4)
    return jnp.concatenate([Wi, cols.reshape(n, 4 * n)], axis=1)


# --------------------------------------------------------------------------------------------
# batch-minor kernels for serial chains (the fast path of the batched functions)
#
# Under ``jax.vmap`` of the single-sample kernels the sample axis is leading and the minor axes
# are 3 or 3x3, which XLA:CPU cannot vectorise. Here the sample axis is last: every 3-vector is a
# tuple of three arrays ``(B,)`` (or ``(n, B)`` for all links), every operation is elementwise,
# and the fusions run SIMD over the samples. Two XLA:CPU facts shape the code:
#
# * it has no sibling multi-output fusion: each output array recomputes everything it depends
#   on. Intermediates are therefore materialised at ``lax.scan`` boundaries (the ys and carry of
#   a scan over the joints of the chain), so that an output recomputes at most one joint's work;
# * a carried buffer updated at a dynamic index (``buf.at[i].set``) is copied every iteration.
#   Over a serial chain the carry is only the parent's state, and the per-link results leave as
#   ys.
#
# Trees (``parent[i] != i - 1``) use the vmapped single-sample kernels.


def _is_chain(robot: Robot) -> bool:
    """Serial chain in order: joint ``i``'s parent is joint ``i - 1`` (the first: the base)."""
    return all(pa == i - 1 for i, pa in enumerate(robot.parent))


def _t3(x, k0=0):
    return (x[k0], x[k0 + 1], x[k0 + 2])


def _tcross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _tadd(*vs):
    return tuple(functools.reduce(jnp.add, c) for c in zip(*vs, strict=True))


def _tscale(v, s):
    return tuple(x * s for x in v)


def _tmv(R, x):
    """``R x`` for a nested 3x3 tuple ``R``."""
    return tuple(R[r][0] * x[0] + R[r][1] * x[1] + R[r][2] * x[2] for r in range(3))


def _tmtv(R, x):
    """``R^T x``."""
    return tuple(R[0][c] * x[0] + R[1][c] * x[1] + R[2][c] * x[2] for c in range(3))


def _tsym(v):
    xx, xy, yy, xz, yz, zz = v
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


def _chain_constants(robot: Robot):
    """Per joint ``A, B, C (n, 3, 3)`` with ``R(q) = A + sin(q) B + (1 - cos q) C`` (Rodrigues
    after the fixed rotation: ``A = R0``, ``B = R0 [a]``, ``C = R0 [a]^2``), ``p0, R0 a (n, 3)``
    (``p(q) = p0 + R0 a q`` for a prismatic joint) and the screws ``Sw, Sv (n, 3)``."""
    T0 = robot.T_parent_joint
    R0, p0 = T0[:, :3, :3], T0[:, :3, 3]
    K = _cross_matrix(robot.axis)
    B = _mm(R0, K)
    Sw, Sv = _motion_subspace(robot)
    return R0, B, _mm(B, K), p0, _mv(R0, robot.axis), Sw, Sv


def _chain_angles(robot: Robot, qT):
    """``sin q``, ``1 - cos q`` (zero for prismatic joints) and the prismatic offsets, ``(n, B)``.

    Computed once outside the scans (as their xs they are materialised, not recomputed by every
    consumer)."""
    prism = np.array([t == PRISMATIC for t in robot.joint_types])[:, None]
    s = jnp.where(prism, 0.0, jnp.sin(qT))
    c1 = jnp.where(prism, 0.0, 1.0 - jnp.cos(qT))
    return s, c1, jnp.where(prism, qT, 0.0)


def _chain_step_transform(A, B, C, p0, Ra, s, c1, d):
    """Parent-to-link rotation (nested tuple) and offset of one joint, samples ``(B,)``."""
    R = tuple(tuple(A[r, c] + s * B[r, c] + c1 * C[r, c] for c in range(3)) for r in range(3))
    return R, tuple(p0[k] + Ra[k] * d for k in range(3))


def _chain_forward(robot: Robot, qT, qdT, qddT, g, transforms: bool = False):
    """Forward RNEA pass over the chain: link-frame ``w, v, dw, dv`` as 12 arrays ``(n, B)``;
    with ``transforms`` also the joint rotations (9, row-major) and offsets (3)."""
    n, nb = qT.shape
    dt = qT.dtype
    A, B, C, p0, Ra, Sw, Sv = _chain_constants(robot)
    s, c1, d = _chain_angles(robot, qT)

    def step(carry, xs):
        A_, B_, C_, p0_, Ra_, sw, sv, s_, c1_, d_, qd_, qdd_ = xs
        w_p, v_p, dw_p, dv_p = (_t3(carry, k) for k in (0, 3, 6, 9))
        R, p = _chain_step_transform(A_, B_, C_, p0_, Ra_, s_, c1_, d_)
        sw, sv = _t3(sw), _t3(sv)
        swq, svq = _tscale(sw, qd_), _tscale(sv, qd_)
        # v_i = X v_p + S qd,  a_i = X a_p + S qdd + v_i x (S qd)  (Featherstone eq. 2.31)
        w = _tadd(_tmtv(R, w_p), swq)
        v = _tadd(_tmtv(R, _tadd(v_p, _tcross(w_p, p))), svq)
        dw = _tadd(_tmtv(R, dw_p), _tscale(sw, qdd_), _tcross(w, swq))
        dv = _tadd(
            _tmtv(R, _tadd(dv_p, _tcross(dw_p, p))),
            _tscale(sv, qdd_),
            _tcross(w, svq),
            _tcross(v, swq),
        )
        new = w + v + dw + dv
        if not transforms:
            return new, new
        # many outputs a step: one stacked array each for the carry and the ys (fewer kernels)
        return jnp.stack(new), jnp.stack(new + R[0] + R[1] + R[2] + p)

    z = jnp.zeros((nb,), dt)
    init = (z,) * 9 + tuple(jnp.broadcast_to(-g[k], (nb,)) for k in range(3))
    xs = (A, B, C, p0, Ra, Sw, Sv, s, c1, d, qdT, qddT)
    if not transforms:
        return jax.lax.scan(step, init, xs)[1]
    ys = jax.lax.scan(step, jnp.stack(init), xs)[1]
    return tuple(ys[:, k] for k in range(ys.shape[1]))


def _chain_screws(robot: Robot, R, p):
    """The screw ``S_j`` of every joint ``j <= i`` in link ``i``'s frame (zero for ``j > i``):
    ``S_j^(i) = X_{i <- i-1} S_j^(i-1)`` (motion transform), ``S_i^(i)`` the joint's own.

    ``R`` (9) and ``p`` (3) are the joint transforms from :func:`_chain_forward` (materialised, so
    each of the ``6 n`` outputs of a step costs a few multiply-adds). Returns per joint ``j`` the
    pair ``u, s`` (angular, linear), each three arrays ``(n_i, B)``.
    """
    n = robot.n_joints
    _, _, _, _, _, Sw, Sv = _chain_constants(robot)
    onehot = jnp.eye(n, dtype=p[0].dtype)

    def step(carry, xs):
        Ri, pi, sw, sv, oh = (xs[0:3], xs[3:6], xs[6:9]), xs[9:12], xs[12], xs[13], xs[14]
        new = ()
        for j in range(n):
            u, sl = _t3(carry, 6 * j), _t3(carry, 6 * j + 3)
            u2 = _tmtv(Ri, u)
            s2 = _tmtv(Ri, _tadd(sl, _tcross(u, pi)))
            # the joint's own screw enters its slot (oh[j] is 1 there, 0 elsewhere)
            new += _tadd(u2, _tscale(_t3(sw), oh[j])) + _tadd(s2, _tscale(_t3(sv), oh[j]))
        new = jnp.stack(new)
        return new, new

    init = jnp.zeros((6 * n,) + p[0].shape[1:], p[0].dtype)
    _, ys = jax.lax.scan(step, init, (*R, *p, Sw, Sv, onehot))
    ys = tuple(ys[:, k] for k in range(6 * n))
    return [(_t3(ys, 6 * j), _t3(ys, 6 * j + 3)) for j in range(n)]


def _chain_rnea(robot: Robot, qT, qdT, qddT, g):
    """Rigid-body torques ``(n, B)`` of a serial chain (no joint terms)."""
    st = _chain_forward(robot, qT, qdT, qddT, g)
    w, v, dw, dv = (_t3(st, k) for k in (0, 3, 6, 9))
    pi = [robot.inertial[:, k : k + 1] for k in range(10)]
    m, h, I = pi[0], tuple(pi[1:4]), _tsym(pi[4:10])
    # link wrench I a + v x* I v about the link origin (as _link_wrench), all links at once
    Ivn = _tadd(_tmv(I, w), _tcross(h, v))
    Ivf = _tadd(_tscale(v, m), _tscale(_tcross(h, w), -1.0))
    Ian = _tadd(_tmv(I, dw), _tcross(h, dv))
    Iaf = _tadd(_tscale(dv, m), _tscale(_tcross(h, dw), -1.0))
    f_own = _tadd(Ian, _tcross(w, Ivn), _tcross(v, Ivf)) + _tadd(Iaf, _tcross(w, Ivf))
    A, B, C, p0, Ra, Sw, Sv = _chain_constants(robot)
    s, c1, d = _chain_angles(robot, qT)

    def step(f_child, xs):
        # backward pass: own wrench plus the child's (already in this frame), the torque, and
        # the total moved to the parent frame (X*_{parent <- i})
        A_, B_, C_, p0_, Ra_, sw, sv, s_, c1_, d_ = xs[:10]
        f = _tadd(xs[10:], f_child)
        nn, ff = f[:3], f[3:]
        tau = sum(sw[k] * nn[k] + sv[k] * ff[k] for k in range(3))
        R, p = _chain_step_transform(A_, B_, C_, p0_, Ra_, s_, c1_, d_)
        fR = _tmv(R, ff)
        return _tadd(_tmv(R, nn), _tcross(p, fR)) + fR, tau

    init = (jnp.zeros_like(qT[0]),) * 6
    _, tau = jax.lax.scan(step, init, (A, B, C, p0, Ra, Sw, Sv, s, c1, d) + f_own, reverse=True)
    return tau


def _pair_columns(u, s, w, v, dw, dv):
    """The 10 entries ``S_j . Y_i[:, c]`` of the regressor from joint ``j``'s screw in link ``i``'s
    frame ``(u, s)`` and link ``i``'s ``w, v, dw, dv`` (closed form of ``_link_regressor``).

    With ``a = dv + w x v``: mass ``s . a``; first moments ``a x u + s x dw + w x (w x s)``;
    inertia ``L(dw)^T u + L(w)^T (u x w)``, ``I x = L(x) (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``.
    """
    a = _tadd(dv, _tcross(w, v))
    out = [s[0] * a[0] + s[1] * a[1] + s[2] * a[2]]
    out += list(_tadd(_tcross(a, u), _tcross(s, dw), _tcross(w, _tcross(w, s))))

    def LT(x, y):
        x0, x1, x2 = x
        return [
            x0 * y[0],
            x1 * y[0] + x0 * y[1],
            x1 * y[1],
            x2 * y[0] + x0 * y[2],
            x2 * y[1] + x1 * y[2],
            x2 * y[2],
        ]

    out += [p + q for p, q in zip(LT(dw, u), LT(w, _tcross(u, w)), strict=True)]
    return out


def _chain_inertial_regressor(robot: Robot, qT, qdT, qddT) -> list:
    """Inertial part of the regressor of a serial chain: per joint row ``j``, ``Z_j (n, 10, B)``
    with ``Z_j[i, c] = W[j, 10 i + c]`` (exactly zero for ``i < j``: the screw slots are)."""
    ys = _chain_forward(robot, qT, qdT, qddT, robot.gravity_vector, transforms=True)
    kin = [_t3(ys, k) for k in (0, 3, 6, 9)]
    return [
        jnp.stack(_pair_columns(u, s, *kin), axis=1)
        for u, s in _chain_screws(robot, ys[12:21], ys[21:24])
    ]


def _joint_columns(robot: Robot, qT, qdT, qddT):
    """Armature and friction columns of joint ``j``'s row, ``[qdd, qd, sgn(qd), 1]``,
    ``(n, 4, B)``."""
    return jnp.stack([qddT, qdT, _friction(robot, qdT), jnp.ones_like(qT)], axis=1)


def _chain_regressor(robot: Robot, q, qd, qdd):
    """Full regressor ``(B, n, 14 n)`` of a serial chain for one chunk of samples."""
    nb, n = q.shape
    qT, qdT, qddT = q.T, qd.T, qdd.T
    Z = jnp.stack(_chain_inertial_regressor(robot, qT, qdT, qddT)).reshape(n, 10 * n, nb)
    eye = jnp.eye(n, dtype=q.dtype)[:, :, None, None]
    J = (eye * _joint_columns(robot, qT, qdT, qddT)[None]).reshape(n, 4 * n, nb)
    return jnp.transpose(jnp.concatenate([Z, J], axis=1), (2, 0, 1))


def _chain_inverse_dynamics(robot: Robot, q, qd, qdd):
    """Torques ``(B, n)`` of a serial chain for one chunk, joint terms included."""
    qT, qdT, qddT = q.T, qd.T, qdd.T
    tau = jnp.stack(_chain_rnea(robot, qT, qdT, qddT, robot.gravity_vector))
    tau = (
        tau
        + robot.armature[:, None] * qddT
        + robot.viscous[:, None] * qdT
        + robot.coulomb[:, None] * _friction(robot, qdT)
        + robot.offset[:, None]
    )
    return tau.T


_CHAIN_CHUNK = 4096  # samples per chunk: a chunk's arrays stay in cache


def _chunk_size(N: int, target: int = _CHAIN_CHUNK) -> int:
    """A chunk that divides ``N`` (no padding, no copy of a sliced output) when one between
    ``target / 4`` and ``target`` exists, else ``target`` (the input is padded)."""
    if N <= target:
        return max(N, 1)
    for c in range(target, target // 4 - 1, -1):
        if N % c == 0:
            return c
    return target


def _map_chunks(fn, *arrays):
    """``fn`` over fixed-size chunks of the leading (sample) axis with ``lax.map``."""
    N = arrays[0].shape[0]
    c = _chunk_size(N)
    n_chunks = -(-N // c)
    pad = n_chunks * c - N
    xs = tuple(
        jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)]) if pad else x for x in arrays
    )
    out = jax.lax.map(lambda a: fn(*a), tuple(x.reshape((n_chunks, c) + x.shape[1:]) for x in xs))
    out = out.reshape((n_chunks * c,) + out.shape[2:])
    return out[:N] if pad else out


# --------------------------------------------------------------------------------------------
# batched, jitted public functions (no input checks: call the Robot methods for those)


@jax.jit
def forward_kinematics(robot: Robot, q: Float[Array, "N n"]) -> Float[Array, "N n 4 4"]:
    """``T_base_link`` of every link for a batch of configurations."""

    def one(qi):
        R, p = _fk_single(robot, qi)
        top = jnp.concatenate([R, p[:, :, None]], axis=-1)
        bottom = jnp.broadcast_to(
            jnp.array([0.0, 0.0, 0.0, 1.0], dtype=R.dtype), (R.shape[0], 1, 4)
        )
        return jnp.concatenate([top, bottom], axis=-2)

    return jax.vmap(one)(q)


def _jacobian_single(robot: Robot, q, link, T_lf):
    # ``link`` is traced (one compiled program for every link and frame of a robot): the
    # ancestors of the link come from a row of the static subtree mask
    Rw, pw = _fk_single(robot, q)
    Sw, Sv = _motion_subspace(robot)
    p_target = pw[link] + Rw[link] @ T_lf[:3, 3]
    anc = jnp.asarray(_subtree_mask(robot), dtype=Rw.dtype)[:, link]
    w = jnp.einsum("nij,nj->ni", Rw, Sw)
    v = jnp.einsum("nij,nj->ni", Rw, Sv) + jnp.cross(w, p_target[None, :] - pw)
    return (jnp.concatenate([v, w], axis=1) * anc[:, None]).T


@jax.jit
def _jacobian_batch(robot: Robot, q, link, T_lf):
    return jax.vmap(_jacobian_single, in_axes=(None, 0, None, None))(robot, q, link, T_lf)


def jacobian(robot: Robot, q: Float[Array, "N n"], link: int) -> Float[Array, "N 6 n"]:
    """Geometric Jacobian ``[v; omega]`` (base axes) of link ``link``'s origin, batched."""
    return _jacobian_batch(
        robot, q, jnp.asarray(link), jnp.eye(4, dtype=robot.T_parent_joint.dtype)
    )


@jax.jit
def inverse_dynamics(robot: Robot, q, qd, qdd) -> Float[Array, "N n"]:
    """Batched RNEA torques including armature, friction and offset.

    Serial chains: batch-minor kernels over chunks of samples; trees: the vmapped single-sample
    kernel.
    """
    if _is_chain(robot):
        return _map_chunks(functools.partial(_chain_inverse_dynamics, robot), q, qd, qdd)
    return jax.vmap(_rnea_single, in_axes=(None, 0, 0, 0, None))(
        robot, q, qd, qdd, robot.gravity_vector
    )


@jax.jit
def regressor(robot: Robot, q, qd, qdd) -> Float[Array, "N n p"]:
    """Batched regressor ``W (N, n, 14 n)``, ``tau = W @ robot.parameters``.

    The stacked regressor is large (8 * 14 n^2 bytes a sample: 0.4 GB for 100,000 TX90 samples)
    and writing it is most of the cost; least squares needs only
    :func:`regressor_normal_equations`.
    """
    if _is_chain(robot):
        return _map_chunks(functools.partial(_chain_regressor, robot), q, qd, qdd)
    return jax.vmap(_regressor_single, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)


def _spatial_inertia_world(robot: Robot, Rw, pw):
    """Link spatial inertias about the base origin in base axes, ``(n, 6, 6)``.

    ``I^0 = X*_{0 i} I_i X_{i 0}`` with ``I_i = [[I_O, [h]], [[h]^T, m 1]]`` and
    ``X_{0 i} = [[R, 0], [[p] R, R]]`` (motion, angular part first).
    """
    pi = robot.inertial
    m, h, I = pi[:, 0], pi[:, 1:4], jax.vmap(_sym)(pi[:, 4:10])
    H = _cross_matrix(h)
    eye = jnp.eye(3, dtype=pi.dtype)
    Ii = jnp.concatenate(
        [
            jnp.concatenate([I, H], axis=-1),
            jnp.concatenate([jnp.swapaxes(H, -1, -2), m[:, None, None] * eye], axis=-1),
        ],
        axis=-2,
    )
    P = _cross_matrix(pw)
    Z = jnp.zeros_like(Rw)
    Rt = jnp.swapaxes(Rw, -1, -2)
    Xi0 = jnp.concatenate(
        [jnp.concatenate([Rt, Z], -1), jnp.concatenate([-_mm(Rt, P), Rt], -1)], -2
    )
    return jnp.einsum("nab,nbc,ncd->nad", jnp.swapaxes(Xi0, -1, -2), Ii, Xi0)


def _joint_screws_world(robot: Robot, Rw, pw):
    """Joint screws ``S^0 (n, 6)`` in base axes about the base origin."""
    Sw, Sv = _motion_subspace(robot)
    Sw0 = jnp.einsum("nij,nj->ni", Rw, Sw)
    Sv0 = jnp.cross(pw, Sw0) + jnp.einsum("nij,nj->ni", Rw, Sv)
    return jnp.concatenate([Sw0, Sv0], axis=-1)


def _mass_matrix_single(robot: Robot, q):
    # composite rigid bodies in the base frame (Featherstone's CRBA, vectorised over a tree):
    # M_jk = S_j . Ic_{deeper of j, k} S_k when one joint is an ancestor of the other, else 0
    Rw, pw = _fk_single(robot, q)
    I0 = _spatial_inertia_world(robot, Rw, pw)
    S = _joint_screws_world(robot, Rw, pw)
    mask = jnp.asarray(_subtree_mask(robot), dtype=I0.dtype)
    Ic = jnp.einsum("ji,iab->jab", mask, I0)
    A = jnp.einsum("ja,kab,kb->jk", S, Ic, S)  # Ic of k: k in the subtree of j
    M = jnp.where(mask > 0, A, 0.0)
    M = M + jnp.triu(M, 1).T
    return M + jnp.diag(robot.armature)


@jax.jit
def mass_matrix(robot: Robot, q) -> Float[Array, "N n n"]:
    """Batched joint-space inertia ``M(q)``, armature on the diagonal."""
    return jax.vmap(_mass_matrix_single, in_axes=(None, 0))(robot, q)


def _rigid(robot: Robot) -> Robot:
    """Same tree structure, joint terms zeroed: shares the compiled ``inverse_dynamics``."""
    return robot.without_friction()


def gravity(robot: Robot, q) -> Float[Array, "N n"]:
    """Batched gravity torques ``g(q) = RNEA(q, 0, 0)`` without friction or offset."""
    z = jnp.zeros_like(q)
    return inverse_dynamics(_rigid(robot), q, z, z)


def coriolis(robot: Robot, q, qd) -> Float[Array, "N n"]:
    """Batched ``C(q, qd) qd = RNEA(q, qd, 0)`` without gravity and joint terms."""
    z = jnp.zeros_like(q)
    r = _rigid(robot).with_gravity(jnp.zeros_like(robot.gravity_vector))
    return inverse_dynamics(r, q, qd, z)


def forward_dynamics(robot: Robot, q, qd, tau) -> Float[Array, "N n"]:
    """Batched joint accelerations ``M^-1 (tau - RNEA(q, qd, 0))`` (friction and offset included).

    Composed of the jitted :func:`mass_matrix` and :func:`inverse_dynamics` (so that it reuses
    their compiled code) and a Cholesky solve.
    """
    h = inverse_dynamics(robot, q, qd, jnp.zeros_like(q))
    M = mass_matrix(robot, q)
    return _cho_solve_batch(M, tau - h)


@jax.jit
def _cho_solve_batch(M, b):
    return jax.vmap(lambda A, y: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), y))(
        M, b
    )


def _coriolis_matrix_single(robot: Robot, q, qd):
    # Christoffel symbols of the first kind, contracted with qd:
    #   C = (M_dot + J - J^T) / 2,  M_dot = dM/dq . qd,  J = d(M(q) qd)/dq at fixed qd,
    # and M(q) qd = RNEA(q, 0, qd) without gravity and joint terms (linear in qdd).
    z = jnp.zeros_like(q)
    g0 = jnp.zeros(3, dtype=q.dtype)
    _, M_dot = jax.jvp(lambda x: _mass_matrix_single(robot, x), (q,), (qd,))
    # one jvp per column: a batched-tangent jacfwd here aborts XLA:CPU's dot emitter (jax 0.10)
    n = robot.n_joints
    eye = jnp.eye(n, dtype=q.dtype)
    J = jnp.stack(
        [
            jax.jvp(
                lambda x: _rnea_single(robot, x, z, qd, g0, joint_terms=False), (q,), (eye[j],)
            )[1]
            for j in range(n)
        ],
        axis=1,
    )
    return 0.5 * (M_dot + J - J.T)


@jax.jit
def coriolis_matrix(robot: Robot, q, qd) -> Float[Array, "N n n"]:
    """Batched Coriolis matrix from Christoffel symbols (``M_dot - 2 C`` skew-symmetric)."""
    return jax.vmap(_coriolis_matrix_single, in_axes=(None, 0, 0))(robot, q, qd)


def _chain_row_blocks(n: int) -> list[np.ndarray]:
    """Columns of the full regressor that can be non-zero in joint ``j``'s row of a serial chain:
    the inertial columns of links ``j..n-1`` and joint ``j``'s own 4 columns."""
    return [
        np.concatenate([np.arange(10 * j, 10 * n), 10 * n + 4 * j + np.arange(4)]) for j in range(n)
    ]


def _chain_normal_equations_chunk(robot: Robot, qT, qdT, qddT, tauT, wv):
    """Per joint row ``j`` of one chunk (inputs ``(n, B)``, rows weighted by ``wv (n, B)``) the
    augmented Gram matrix ``[Z_j; t_j] [Z_j; t_j]^T``: ``G_j = Z_j Z_j^T``, ``b_j = Z_j t_j`` and
    ``|t_j|^2`` from one matrix product.

    ``Z_j (P_j, B)`` holds the possibly non-zero columns of row ``j`` (:func:`_chain_row_blocks`):
    one product per joint, contracting over the samples, ``sum_j P_j^2`` instead of
    ``n (14 n)^2`` multiply-adds a sample.
    """
    n, nb = qT.shape
    Z = _chain_inertial_regressor(robot, qT, qdT, qddT)
    J = _joint_columns(robot, qT, qdT, qddT)
    t = tauT[:, None, :]
    out = []
    for j in range(n):
        Zj = jnp.concatenate([Z[j][j:].reshape(-1, nb), J[j], t[j]], axis=0) * wv[j]
        out.append(Zj @ Zj.T)
    return out


def _vmap_normal_equations_chunk(robot: Robot, q, qd, qdd, tau, wv):
    P = robot.n_parameters
    W = jax.vmap(_regressor_single, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)
    Wt = jnp.concatenate([W, tau[:, :, None]], axis=2) * wv.T[:, :, None]
    Wf = Wt.reshape(-1, P + 1)
    return [Wf.T @ Wf]


@functools.partial(jax.jit, static_argnames=("chunk",))
def _normal_equations(robot, q, qd, qdd, tau, w, chunk):
    N, n = q.shape
    n_chunks = -(-N // chunk)
    pad = n_chunks * chunk - N
    chain = _is_chain(robot)

    def padded(x):
        x = jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)])
        x = x.reshape((n_chunks, chunk) + x.shape[1:])
        # the chain kernels take samples last: transposed once here, not chunk by chunk
        return jnp.swapaxes(x, 1, 2) if chain and x.ndim == 3 else x

    valid = padded(jnp.ones(N, dtype=q.dtype))
    P = 14 * n
    if chain:
        chunk_fn, blocks = _chain_normal_equations_chunk, _chain_row_blocks(n)
    else:
        chunk_fn, blocks = _vmap_normal_equations_chunk, [np.arange(P)]

    def body(acc, xs):
        qc, qdc, qddc, tc, vc = xs
        wv = w[:, None] * vc[None, :]
        out = chunk_fn(robot, qc, qdc, qddc, tc, wv)
        return [a + g for a, g in zip(acc, out, strict=True)], None

    init = [jnp.zeros((len(c) + 1, len(c) + 1), q.dtype) for c in blocks]
    G, _ = jax.lax.scan(body, init, (padded(q), padded(qd), padded(qdd), padded(tau), valid))
    A = jnp.zeros((P, P), q.dtype)
    b = jnp.zeros(P, q.dtype)
    for cols, Gj in zip(blocks, G, strict=True):
        A = A.at[np.ix_(cols, cols)].add(Gj[:-1, :-1])
        b = b.at[cols].add(Gj[:-1, -1])
    return A, b, sum(Gj[-1, -1] for Gj in G)


def regressor_normal_equations(
    robot: Robot, q, qd, qdd, tau, chunk: int = 4096, joint_weights=None
) -> NormalEquations:
    """Accumulate ``W^T W`` and ``W^T tau`` over samples, chunk by chunk.

    Identification only needs these (``14 n x 14 n`` and ``14 n``), not the ``N x n x 14 n``
    stacked regressor: memory stays ``O(chunk)`` and the work is one pass of ``lax.scan``.
    ``joint_weights (n,)`` scales each joint's rows (e.g. ``1 / sigma_j`` for weighted least
    squares). The last chunk is zero-padded with zero weight.
    """
    (q, qd, qdd, tau), _ = _boundary(robot, q=q, qd=qd, qdd=qdd, tau=tau)
    n = robot.n_joints
    w = jnp.ones(n, q.dtype) if joint_weights is None else jnp.asarray(joint_weights, q.dtype)
    if w.shape != (n,):
        raise ValueError(f"joint_weights has shape {w.shape}, expected ({n},)")
    chunk = int(max(1, min(chunk, q.shape[0])))
    A, b, c = _normal_equations(robot, q, qd, qdd, tau, w, chunk)
    return NormalEquations(A, b, c, jnp.asarray(q.shape[0] * n, dtype=q.dtype))
