"""URDF loader: ``Robot.from_urdf(path)``.

The URDF is parsed with the parser bundled in pytorch-kinematics
(``pytorch_kinematics.urdf_parser_py``), which keeps the ``<inertial>`` elements that
pytorch-kinematics' own ``Chain`` drops. Conversion rules:

* Joint types: ``revolute`` and ``prismatic`` map to themselves, ``continuous`` is a revolute joint
  without position limits, ``fixed`` joints are merged: the child link's inertia is moved into the
  nearest moving ancestor (or dropped if that is the fixed base), and the child becomes a named
  extra frame (``tool0``, ``flange``...). ``floating``, ``planar`` and mimic joints are refused.
* Link frames are URDF link frames (= joint frames). Each ``<inertial>`` (mass, COM origin
  ``xyz``/``rpy``, inertia about the COM in the rotated axes) becomes the 10 parameters about the
  link origin (parallel-axis theorem after rotating the tensor into link axes).
* ``<limit lower upper velocity effort>`` and ``<dynamics damping friction>`` (viscous and Coulomb
  friction) are kept; the URDF has no armature, so it starts at zero.
* Refused with a message naming the link or joint: closed loops (a link with two parent joints, or
  a cycle), several roots, unsupported joint types, a moving link without any ``<inertial>``, and
  non-physical inertials (negative mass, an inertia tensor about the COM that is not positive
  semi-definite or violates the triangle inequality ``I_a + I_b >= I_c`` of its principal moments).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dynid.robot import Robot, inertial_from_com, pose_np, rpy_matrix, transform_inertial

__all__ = ["robot_from_urdf", "robot_from_tree", "robot_to_urdf", "urdf_to_tree", "check_inertia"]

_SUPPORTED = ("revolute", "continuous", "prismatic", "fixed")


def _import_parser():
    try:
        from pytorch_kinematics.urdf_parser_py.urdf import URDF
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "Robot.from_urdf needs pytorch-kinematics (its bundled URDF parser); install it with "
            "`pip install 'robocal[urdf]'`"
        ) from e
    return URDF


def check_inertia(where: str, mass: float, inertia_com: np.ndarray, rtol: float = 1e-9) -> None:
    """Refuse a non-physical inertial: negative mass, non-PSD tensor, triangle inequality.

    ``where`` names the link in the message. A massless, inertia-free inertial (an empty
    placeholder) is accepted; a massless link with a non-zero tensor is not.
    """
    I = np.asarray(inertia_com, dtype=float)
    if not np.all(np.isfinite(I)) or not np.isfinite(mass):
        raise ValueError(f"{where}: inertial has non-finite values")
    if mass < 0:
        raise ValueError(f"{where}: negative mass {mass}")
    scale = max(float(np.max(np.abs(I))), 1e-300)
    eig = np.linalg.eigvalsh(0.5 * (I + I.T))
    if eig[0] < -rtol * scale:
        raise ValueError(
            f"{where}: inertia tensor about the COM is not positive semi-definite "
            f"(principal moments {eig.tolist()})"
        )
    if mass == 0 and np.max(np.abs(I)) > 0:
        raise ValueError(f"{where}: zero mass with a non-zero inertia tensor is non-physical")
    a, b, c = eig
    if a + b < c - rtol * scale - 1e-12 * scale:
        raise ValueError(
            f"{where}: principal moments {eig.tolist()} violate the triangle inequality "
            "I_1 + I_2 >= I_3 (no rigid body has this inertia)"
        )


def _pose_of(origin) -> tuple[list[float], list[float]]:
    if origin is None:
        return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    xyz = list(origin.xyz) if origin.xyz is not None else [0.0, 0.0, 0.0]
    rpy = list(origin.rpy) if origin.rpy is not None else [0.0, 0.0, 0.0]
    return [float(v) for v in xyz], [float(v) for v in rpy]


def urdf_to_tree(urdf) -> dict:
    """A parsed URDF (``urdf_parser_py`` Robot) as the plain tree description of
    :func:`robot_from_tree` (the same schema as the shipped JSON models)."""
    links: dict[str, dict | None] = {}
    for link in urdf.links:
        inert = link.inertial
        if inert is None:
            links[link.name] = None
            continue
        xyz, rpy = _pose_of(inert.origin)
        I = inert.inertia
        links[link.name] = {
            "mass": float(inert.mass) if inert.mass is not None else 0.0,
            "com_xyz": xyz,
            "com_rpy": rpy,
            "inertia_com": {k: float(getattr(I, k)) if I is not None else 0.0 for k in _IKEYS},
        }
    joints = []
    for j in urdf.joints:
        xyz, rpy = _pose_of(j.origin)
        d = {
            "name": j.name,
            "type": j.type,
            "parent": j.parent,
            "child": j.child,
            "origin_xyz": xyz,
            "origin_rpy": rpy,
            "mimic": j.mimic is not None,
        }
        if j.axis is not None:
            d["axis"] = [float(v) for v in j.axis]
        if j.limit is not None:
            d["limit"] = {
                k: (None if getattr(j.limit, k) is None else float(getattr(j.limit, k)))
                for k in ("lower", "upper", "velocity", "effort")
            }
        if j.dynamics is not None:
            d["viscous"] = float(j.dynamics.damping or 0.0)
            d["coulomb"] = float(j.dynamics.friction or 0.0)
        joints.append(d)
    return {"name": urdf.name or "robot", "links": links, "joints": joints}


_IKEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _inertial_params(name: str, rec: dict | None, check: bool = True) -> np.ndarray | None:
    """10 parameters of one link about its own frame, or None when it has no inertial."""
    if rec is None:
        return None
    I6 = rec.get("inertia_com", {})
    ixx, ixy, ixz, iyy, iyz, izz = (float(I6.get(k, 0.0)) for k in _IKEYS)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    mass = float(rec.get("mass", 0.0))
    if check:
        check_inertia(f"link {name!r}", mass, I)
    return inertial_from_com(
        mass, rec.get("com_xyz", (0, 0, 0)), I, rpy_matrix(rec.get("com_rpy", (0, 0, 0)))
    )


def robot_from_urdf(
    path: str | os.PathLike,
    *,
    gravity=(0.0, 0.0, -9.81),
    friction_eps: float | None = None,
    check_inertials: bool = True,
) -> Robot:
    """Load a URDF file (or a URDF string starting with ``<``) into a :class:`Robot`.

    Joints are ordered depth-first from the root, children in file order (Pinocchio's order for
    the URDFs it reads). See the module docstring for the conversion and the refusals.
    """
    URDF = _import_parser()
    text = str(path)
    if not text.lstrip().startswith("<"):
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"URDF file {p} does not exist")
        text = p.read_text()
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    where = f" {path}" if len(str(path)) < 200 else ""
    messages: list[str] = []
    saved, core.on_error = core.on_error, messages.append
    try:
        # bytes: lxml refuses str input that carries an encoding declaration
        urdf = URDF.from_xml_string(text.encode())
    except Exception as e:  # the parser raises bare exceptions / assertion errors
        raise ValueError(f"could not parse URDF{where}: {e}") from e
    finally:
        core.on_error = saved
    # unknown tags and attributes (gazebo, safety extras) are normal; duplicates are not
    dup = [m for m in messages if "multiple times" in m]
    if dup:
        raise ValueError(f"URDF{where}: {dup[0]}")
    return robot_from_tree(
        urdf_to_tree(urdf),
        gravity=gravity,
        friction_eps=friction_eps,
        check_inertials=check_inertials,
    )


def robot_from_tree(
    doc: dict, *, gravity=None, friction_eps: float | None = None, check_inertials: bool = True
) -> Robot:
    """Build a :class:`Robot` from a plain tree description (URDF semantics).

    ``doc = {"name", "links": {name: None | {"mass", "com_xyz", "com_rpy", "inertia_com":
    {"ixx", ...}}}, "joints": [{"name", "type", "parent", "child", "origin_xyz", "origin_rpy",
    "axis", "limit": {"lower", "upper", "velocity", "effort", "acceleration"}, "viscous",
    "coulomb", "armature", "offset"}], "gravity"}``. Joints are numbered depth-first from the
    root, children in list order. ``check_inertials=False`` skips the physical-consistency
    checks (for published models that are knowingly not physical, e.g. Corke's PUMA link 1).
    """
    links = doc["links"]
    children: dict[str, list] = {}
    parent_joint: dict[str, dict] = {}
    for j in doc["joints"]:
        jname, jtype = j["name"], j["type"]
        if jtype not in _SUPPORTED:
            raise ValueError(
                f"joint {jname!r} has type {jtype!r}: only revolute, continuous, prismatic and "
                "fixed joints are supported (a floating or planar joint is not a fixed-base arm)"
            )
        if j.get("mimic"):
            raise ValueError(f"joint {jname!r} is a mimic joint, which is not supported")
        for ln in (j["parent"], j["child"]):
            if ln not in links:
                raise ValueError(f"joint {jname!r} refers to link {ln!r}, which is not defined")
        if j["child"] in parent_joint:
            other = parent_joint[j["child"]]["name"]
            raise ValueError(
                f"link {j['child']!r} is the child of two joints ({other!r} and {jname!r}): "
                "closed kinematic loops are not supported"
            )
        parent_joint[j["child"]] = j
        children.setdefault(j["parent"], []).append(j)
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        if not roots:
            raise ValueError("the joints form a closed loop: no link is the root")
        raise ValueError(f"several root links {roots}: the model must be one connected tree")
    root = roots[0]
    if doc.get("base") not in (None, root):
        raise ValueError(f"base {doc['base']!r} is not the root link {root!r}")

    parent_idx, types, T_pj, axes, jnames, lnames = [], [], [], [], [], []
    lims: dict[str, list] = {
        k: [] for k in ("lower", "upper", "velocity", "effort", "acceleration")
    }
    joint_terms: dict[str, list] = {k: [] for k in ("armature", "viscous", "coulomb", "offset")}
    inertial: list[np.ndarray] = []
    has_inertial: list[bool] = []
    frame_names, frame_parent, T_frames = [], [], []
    visited: set[str] = set()

    def visit(name: str, body: int, T_bl: np.ndarray) -> None:
        # depth-first pre-order, children in file order (Pinocchio's numbering)
        if name in visited:
            raise ValueError(f"link {name!r} is reached twice: closed loop")
        visited.add(name)
        for j in children.get(name, []):
            T_origin = T_bl @ pose_np(
                j.get("origin_xyz", (0, 0, 0)), j.get("origin_rpy", (0, 0, 0))
            )
            child_pi = _inertial_params(j["child"], links[j["child"]], check_inertials)
            if j["type"] == "fixed":
                if body >= 0 and child_pi is not None:
                    inertial[body] = inertial[body] + transform_inertial(child_pi, T_origin)
                    has_inertial[body] = True
                frame_names.append(j["child"])
                frame_parent.append(body)
                T_frames.append(T_origin)
                visit(j["child"], body, T_origin)
                continue
            idx = len(parent_idx)
            parent_idx.append(body)
            types.append("prismatic" if j["type"] == "prismatic" else "revolute")
            T_pj.append(T_origin)
            ax = np.array(j.get("axis", (1.0, 0.0, 0.0)), dtype=float)
            if ax.shape != (3,) or np.linalg.norm(ax) < 1e-12:
                raise ValueError(f"joint {j['name']!r} has a zero or malformed axis {ax}")
            axes.append(ax / np.linalg.norm(ax))
            jnames.append(j["name"])
            lnames.append(j["child"])
            lim = j.get("limit") or {}
            if j["type"] == "continuous" or not lim:
                lo, hi = -np.inf, np.inf
            else:
                lo, hi = float(lim.get("lower") or 0.0), float(lim.get("upper") or 0.0)
                if lo > hi:
                    raise ValueError(f"joint {j['name']!r}: lower limit {lo} > upper limit {hi}")
            lims["lower"].append(lo)
            lims["upper"].append(hi)
            for k in ("velocity", "effort", "acceleration"):
                lims[k].append(float(lim[k]) if lim.get(k) else np.inf)
            for k in joint_terms:
                joint_terms[k].append(float(j.get(k) or 0.0))
            has_inertial.append(child_pi is not None)
            inertial.append(np.zeros(10) if child_pi is None else child_pi)
            visit(j["child"], idx, np.eye(4))

    visit(root, -1, np.eye(4))
    if len(visited) != len(links):
        raise ValueError(f"links {sorted(set(links) - visited)} are not connected to {root!r}")
    if not parent_idx:
        raise ValueError("the model has no moving (revolute, continuous or prismatic) joint")
    for i, ok in enumerate(has_inertial):
        if not ok:
            raise ValueError(
                f"link {lnames[i]!r} (moved by joint {jnames[i]!r}) has no <inertial> element, "
                "nor has any link fixed to it: add its mass, centre of mass and inertia"
            )
    if gravity is None:
        gravity = doc.get("gravity", (0.0, 0.0, -9.81))
    return Robot.create(
        parent=parent_idx,
        joint_types=types,
        T_parent_joint=np.stack(T_pj),
        axis=np.stack(axes),
        inertial=np.stack(inertial),
        joint_names=jnames,
        link_names=lnames,
        gravity=gravity,
        lower=lims["lower"],
        upper=lims["upper"],
        velocity_limit=lims["velocity"],
        effort_limit=lims["effort"],
        acceleration_limit=lims["acceleration"],
        frame_names=frame_names,
        frame_parent=frame_parent,
        T_link_frame=np.stack(T_frames) if T_frames else None,
        base_name=root,
        friction_eps=friction_eps,
        name=doc.get("name") or "robot",
        **joint_terms,
    )


def _rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`dynid.robot.rpy_matrix` (``R = Rz(y) Ry(p) Rx(r)``)."""
    sp = -R[2, 0]
    if abs(sp) < 1.0 - 1e-12:
        p = np.arcsin(sp)
        r = np.arctan2(R[2, 1], R[2, 2])
        y = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: only r - y (or r + y) is defined; put it all in r
        p = np.pi / 2 * np.sign(sp)
        y = 0.0
        r = np.arctan2(R[0, 1] * np.sign(sp), R[1, 1])
    return np.array([r, p, y])


def robot_to_urdf(robot: Robot) -> str:
    """A URDF string of the robot's kinematics, inertials and limits (rotor inertia and
    friction are not URDF fields: ``<dynamics damping friction>`` carry fv and fc only).

    Each link's inertial is written at its centre of mass (``I_com = I_O - m (|c|^2 1 - c c^T)``);
    a massless link keeps its tensor about the link origin. Extra frames become fixed links.
    Used to compare DH-built models with Pinocchio (``pin.buildModelFromXML``). Revolute joints
    without position limits are written as ``continuous`` (Pinocchio then parametrises them by
    ``(cos q, sin q)``, two configuration entries per joint).
    """
    fmt = "{:.17g}".format

    def vec(v):
        return " ".join(fmt(float(x)) for x in v)

    lines = [
        f'<?xml version="1.0"?>\n<robot name="{robot.name}">',
        f'  <link name="{robot.base_name}"/>',
    ]
    P = np.asarray(robot.inertial)
    for i in range(robot.n_joints):
        m = float(P[i, 0])
        c = P[i, 1:4] / m if m > 0 else np.zeros(3)
        xx, xy, yy, xz, yz, zz = P[i, 4:]
        I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        Ic = I - m * (c @ c * np.eye(3) - np.outer(c, c))
        lines += [
            f'  <link name="{robot.link_names[i]}">',
            "    <inertial>",
            f'      <origin xyz="{vec(c)}" rpy="0 0 0"/>',
            f'      <mass value="{fmt(m)}"/>',
            f'      <inertia ixx="{fmt(Ic[0, 0])}" ixy="{fmt(Ic[0, 1])}" ixz="{fmt(Ic[0, 2])}" '
            f'iyy="{fmt(Ic[1, 1])}" iyz="{fmt(Ic[1, 2])}" izz="{fmt(Ic[2, 2])}"/>',
            "    </inertial>",
            "  </link>",
        ]
    for i in range(robot.n_joints):
        T = np.asarray(robot.T_parent_joint[i])
        pa = robot.parent[i]
        parent = robot.base_name if pa < 0 else robot.link_names[pa]
        lo, hi = float(robot.lower[i]), float(robot.upper[i])
        eff, vel = float(robot.effort_limit[i]), float(robot.velocity_limit[i])
        bounded = np.isfinite(lo) and np.isfinite(hi)
        jtype = (
            robot.joint_types[i] if bounded or robot.joint_types[i] == "prismatic" else "continuous"
        )
        lim = (
            f'    <limit lower="{fmt(lo if bounded else 0.0)}" '
            f'upper="{fmt(hi if bounded else 0.0)}" '
            f'effort="{fmt(eff if np.isfinite(eff) else 1e6)}" '
            f'velocity="{fmt(vel if np.isfinite(vel) else 1e6)}"/>'
        )
        lines += [
            f'  <joint name="{robot.joint_names[i]}" type="{jtype}">',
            f'    <origin xyz="{vec(T[:3, 3])}" rpy="{vec(_rpy_from_matrix(T[:3, :3]))}"/>',
            f'    <parent link="{parent}"/>',
            f'    <child link="{robot.link_names[i]}"/>',
            f'    <axis xyz="{vec(np.asarray(robot.axis[i]))}"/>',
            lim,
            f'    <dynamics damping="{fmt(float(robot.viscous[i]))}" '
            f'friction="{fmt(float(robot.coulomb[i]))}"/>',
            "  </joint>",
        ]
    for k, fname in enumerate(robot.frame_names):
        pa = robot.frame_parent[k]
        parent = robot.base_name if pa < 0 else robot.link_names[pa]
        T = np.asarray(robot.T_link_frame[k])
        lines += [
            f'  <link name="{fname}"/>',
            f'  <joint name="{fname}_fixed" type="fixed">',
            f'    <origin xyz="{vec(T[:3, 3])}" rpy="{vec(_rpy_from_matrix(T[:3, :3]))}"/>',
            f'    <parent link="{parent}"/>',
            f'    <child link="{fname}"/>',
            "  </joint>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
