"""Denavit-Hartenberg loader: ``robot_from_dh(table, modified=False, inertials=None, ...)``
builds a :class:`dynid.model.robot.Robot`.

Table: one row per joint, columns ``(theta, d, a, alpha)`` (radians, metres); ``theta`` (or ``d``
for a prismatic joint) is the constant offset added to the joint variable.

* Standard DH (Denavit and Hartenberg 1955; Corke's ``Revolute``/``RevoluteDH``): the DH frame
  of link ``i`` is ``T_{i-1,i} = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; it sits at the
  distal end of the link, so the joint does not act about its own z axis. :class:`Robot` needs
  link frames through which the joint axis passes, so link ``i``'s model frame is the joint frame
  ``J_i = DH_{i-1} Rz(theta_i + q_i)`` (prismatic: ``Rz(theta_i) Tz(d_i + q_i)``, the fixed ``d_i``
  moved after the motion, same pose), and ``DH_i = J_i Tz(d_i) Tx(a_i) Rx(alpha_i)`` is kept as the
  extra frame ``"dh_i"``. Inertials given in the DH frame are moved to ``J_i``: the parameters in
  ``robot.parameters`` are about ``J_i``'s origin (as Pinocchio's joint frames would be).
* Modified DH (Craig 1986; Corke's ``RevoluteMDH``): row ``i`` holds ``alpha_{i-1}, a_{i-1}`` of
  the previous link with ``theta_i, d_i``: ``T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i +
  q_i) Tz(d_i)``; the DH frame is the joint frame (``"dh_i"`` is the identity offset).

Inertials per link (in the DH frame of that link): either an ``(n, 10)`` array of our parameters
about the DH frame origin, or a list of dicts ``{"mass", "com" (3,), "inertia_com" (3x3, about the
COM, DH-frame axes)}`` or with ``"inertia_corke": [Ixx, Iyy, Izz, Ixy, Iyz, Ixz]`` (Corke's order).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynid.model.inertia import check_inertia, inertial_from_com, transform_inertial
from dynid.model.robot import Robot

__all__ = ["robot_from_dh", "corke_inertia"]


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def _tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def _tx(a):
    T = np.eye(4)
    T[0, 3] = a
    return T


def corke_inertia(I6: Sequence[float]) -> np.ndarray:
    """3x3 tensor from Corke's ``[Ixx, Iyy, Izz, Ixy, Iyz, Ixz]``."""
    xx, yy, zz, xy, yz, xz = (float(v) for v in I6)
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _link_params(k: int, spec, check: bool) -> np.ndarray:
    if "inertia_com" in spec:
        I = np.asarray(spec["inertia_com"], dtype=float).reshape(3, 3)
    elif "inertia_corke" in spec:
        I = corke_inertia(spec["inertia_corke"])
    else:
        raise ValueError(f"inertials[{k}] needs 'inertia_com' (3x3) or 'inertia_corke' (6)")
    mass = float(spec["mass"])
    if check:
        check_inertia(f"link {k + 1} (DH row {k})", mass, I)
    return inertial_from_com(mass, spec.get("com", (0.0, 0.0, 0.0)), I)


def robot_from_dh(
    table,
    modified: bool = False,
    inertials=None,
    *,
    joint_types: str | Sequence[str] | None = None,
    joint_names: Sequence[str] | None = None,
    link_names: Sequence[str] | None = None,
    base: np.ndarray | None = None,
    tool: np.ndarray | None = None,
    armature=None,
    viscous=None,
    coulomb=None,
    offset=None,
    lower=None,
    upper=None,
    velocity_limit=None,
    effort_limit=None,
    acceleration_limit=None,
    gravity=(0.0, 0.0, -9.81),
    check_inertials: bool = True,
    friction_eps: float | None = None,
    name: str = "dh_robot",
) -> Robot:
    """Build a :class:`Robot` from a DH table (module docstring gives the conventions).

    ``joint_types``: ``"RRP..."`` or a list of ``"revolute"``/``"prismatic"`` (default all
    revolute). ``base``: ``T_world_dh0`` (default identity); ``tool``: the frame ``"tool"`` as
    ``T_dhn_tool``. ``inertials=None`` gives zero inertial parameters (kinematics only).
    ``check_inertials=False`` accepts non-physical published values (e.g. Corke's PUMA link 1,
    which has an inertia but no mass).
    """
    tab = np.asarray(table, dtype=float)
    if tab.ndim != 2 or tab.shape[1] != 4 or tab.shape[0] == 0:
        raise ValueError(
            f"DH table of shape {tab.shape}; expected (n, 4) columns theta, d, a, alpha"
        )
    n = tab.shape[0]
    if joint_types is None:
        types = ["revolute"] * n
    else:
        types = [{"R": "revolute", "P": "prismatic"}.get(t, t) for t in (list(joint_types))]
    if len(types) != n or any(t not in ("revolute", "prismatic") for t in types):
        raise ValueError(f"joint_types {joint_types!r}: need {n} entries of 'R'/'P'")
    base_T = np.eye(4) if base is None else np.asarray(base, dtype=float).reshape(4, 4)

    T_pj, F = [], []  # parent-to-joint at q = 0, and joint-to-DH-frame offsets
    F_prev = base_T
    for i, (theta, d, a, alpha) in enumerate(tab):
        if modified:
            T_pj.append(F_prev @ _rx(alpha) @ _tx(a) @ _rz(theta) @ _tz(d))
            F.append(np.eye(4))
        else:
            T_pj.append(F_prev @ _rz(theta))
            F.append(_tz(d) @ _tx(a) @ _rx(alpha))
        F_prev = F[i]

    if inertials is None:
        pi_dh = np.zeros((n, 10))
    elif isinstance(inertials, np.ndarray) or np.ndim(inertials) == 2:
        pi_dh = np.asarray(inertials, dtype=float)
        if pi_dh.shape != (n, 10):
            raise ValueError(f"inertials array of shape {pi_dh.shape}, expected ({n}, 10)")
    else:
        if len(inertials) != n:
            raise ValueError(f"{len(inertials)} inertials for {n} links")
        pi_dh = np.stack([_link_params(k, s, check_inertials) for k, s in enumerate(inertials)])
    # about the joint frame J_i: DH_i = J_i F_i
    inertial = np.stack([transform_inertial(pi_dh[i], F[i]) for i in range(n)])

    frame_names = [f"dh_{i + 1}" for i in range(n)]
    frame_parent = list(range(n))
    T_frames = list(F)
    if tool is not None:
        frame_names.append("tool")
        frame_parent.append(n - 1)
        T_frames.append(F[-1] @ np.asarray(tool, dtype=float).reshape(4, 4))
    return Robot.create(
        parent=list(range(-1, n - 1)),
        joint_types=types,
        T_parent_joint=np.stack(T_pj),
        axis=np.tile([0.0, 0.0, 1.0], (n, 1)),
        inertial=inertial,
        joint_names=joint_names,
        link_names=link_names,
        armature=armature,
        viscous=viscous,
        coulomb=coulomb,
        offset=offset,
        gravity=gravity,
        lower=lower,
        upper=upper,
        velocity_limit=velocity_limit,
        effort_limit=effort_limit,
        acceleration_limit=acceleration_limit,
        frame_names=frame_names,
        frame_parent=frame_parent,
        T_link_frame=np.stack(T_frames),
        base_name="base",
        friction_eps=friction_eps,
        name=name,
    )
