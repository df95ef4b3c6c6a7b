"""URDF files: :func:`robot_from_urdf` reads one into a :class:`dynid.model.robot.Robot`,
:func:`robot_to_urdf` writes one.

Reading. URDF is a small XML format, and a fixed-base arm needs only a few of its elements:
``<link name>`` with ``<inertial>`` (``<origin xyz rpy>``, ``<mass value>``, ``<inertia ixx ixy
ixz iyy iyz izz>``) and ``<joint name type>`` with ``<origin xyz rpy>``, ``<parent link>``,
``<child link>``, ``<axis xyz>``, ``<limit lower upper velocity effort>``, ``<dynamics damping
friction>`` and ``<mimic>``. They are read with :mod:`xml.etree.ElementTree` from the standard
library (:func:`parse_urdf`), so that the base install reads URDF without further dependencies.
The alternatives were weighed: the parser bundled in pytorch-kinematics (used before) pulls in
torch, gigabytes for an XML file; the maintained pure-Python URDF libraries of the package index
(urdfpy, yourdfpy) bring mesh and scene stacks (trimesh, networkx, lxml) for geometry this package
never reads; urdfdom's Python distribution is a compiled library. pytorch-kinematics stays as an
independent kinematics reference in the tests.

The reader follows the URDF specification (and urdf_parser_py's required attributes): a joint
needs ``name``, ``type``, ``<parent link>`` and ``<child link>``; an ``<inertial>`` needs
``<mass value>``; an ``<inertia>`` all six entries; a ``<limit>`` its ``effort`` and ``velocity``
(``lower``, ``upper`` default to 0); ``<origin>`` defaults to the identity and ``<axis>`` to
``1 0 0``. Other elements (visual, collision, transmission, gazebo, safety controller...) are
ignored. Refused with a ``ValueError``: malformed XML, a missing required attribute, a malformed
number list, an element that may appear once given several times, and two links or joints of
the same name. The conversion rules (fixed joints merged, continuous joints, the refusals of the
model) are those of :func:`dynid.model.tree.robot_from_tree`; ``<dynamics damping friction>`` are
the viscous and Coulomb friction, and the URDF has no armature, so it starts at zero.

Files written from a xacro that was only partly expanded (as URDFs found in the wild often are)
are read as they are where what is left is harmless: a name such as ``$(arg robot_name)_joint``
is a name like any other, and comments (where such leftovers often sit) are not read. What
cannot be read is refused, naming it: a ``${...}`` or ``$(...)`` substitution where a number
must be (the value exists only once xacro evaluates it) and a ``<xacro:...>`` element that
writes links or joints (a macro call, an include, a conditional), each with the fix, ``xacro
robot.urdf.xacro > robot.urdf``; the declarations ``<xacro:property>``, ``<xacro:arg>`` and
``<xacro:macro>`` write nothing by themselves and are ignored.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from dynid.model.inertia import rpy_from_matrix
from dynid.model.robot import Robot
from dynid.model.tree import INERTIA_KEYS, robot_from_tree

__all__ = ["robot_from_urdf", "robot_to_urdf", "parse_urdf"]


def _one(elem: ET.Element, tag: str, where: str) -> ET.Element | None:
    """The child ``<tag>`` of ``elem`` (``None`` if absent); refused if given several times."""
    found = elem.findall(tag)
    if len(found) > 1:
        raise ValueError(f"{where}: element <{tag}> given multiple times")
    return found[0] if found else None


def _attr(elem: ET.Element, key: str, where: str) -> str:
    value = elem.get(key)
    if value is None:
        raise ValueError(f"{where}: <{elem.tag}> needs the attribute {key!r}")
    return value


_XACRO_NS = "http://www.ros.org/wiki/xacro"
_EXPAND = "expand it first: xacro robot.urdf.xacro > robot.urdf"
# declarations write nothing by themselves (a use of them is a substitution, refused where read)
_XACRO_DECLARATIONS = frozenset({"property", "arg", "macro"})


def _not_a_number(elem: ET.Element, key: str, value: str, where: str) -> ValueError:
    if "${" in value or "$(" in value:
        return ValueError(
            f"{where}: <{elem.tag} {key}={value!r}> is an unexpanded xacro substitution, not a "
            f"number (the file was written from a xacro that was only partly expanded); "
            f"{_EXPAND}"
        )
    return ValueError(f"{where}: <{elem.tag} {key}={value!r}> is not a number")


def _float(elem: ET.Element, key: str, where: str, default: float | None = None) -> float | None:
    value = elem.get(key)
    if value is None:
        if default is None:
            _attr(elem, key, where)
        return default
    try:
        return float(value)
    except ValueError:
        raise _not_a_number(elem, key, value, where) from None


def _vector3(elem: ET.Element | None, key: str, where: str) -> list[float] | None:
    if elem is None or elem.get(key) is None:
        return None
    text = elem.get(key)
    try:
        v = [float(x) for x in text.split()]
    except ValueError:
        if "${" in text or "$(" in text:
            raise _not_a_number(elem, key, text, where) from None
        v = []
    if len(v) != 3:
        raise ValueError(f"{where}: <{elem.tag} {key}={text!r}> needs three numbers")
    return v


def _pose(elem: ET.Element, where: str) -> tuple[list[float], list[float]]:
    origin = _one(elem, "origin", where)
    xyz = _vector3(origin, "xyz", where) or [0.0, 0.0, 0.0]
    rpy = _vector3(origin, "rpy", where) or [0.0, 0.0, 0.0]
    return xyz, rpy


def _link_record(link: ET.Element, where: str) -> dict | None:
    inert = _one(link, "inertial", where)
    if inert is None:
        return None
    xyz, rpy = _pose(inert, where)
    mass = _one(inert, "mass", where)
    if mass is None:
        raise ValueError(f"{where}: <inertial> needs a <mass value=...> element")
    inertia = _one(inert, "inertia", where)
    return {
        "mass": _float(mass, "value", where),
        "com_xyz": xyz,
        "com_rpy": rpy,
        "inertia_com": {
            k: (_float(inertia, k, where) if inertia is not None else 0.0) for k in INERTIA_KEYS
        },
    }


def _joint_record(joint: ET.Element, where: str) -> dict:
    name = _attr(joint, "name", where)
    where = f"{where} joint {name!r}"
    links = {}
    for tag in ("parent", "child"):
        e = _one(joint, tag, where)
        if e is None:
            raise ValueError(f"{where}: needs a <{tag} link=...> element")
        links[tag] = _attr(e, "link", where)
    xyz, rpy = _pose(joint, where)
    d = {
        "name": name,
        "type": _attr(joint, "type", where),
        "parent": links["parent"],
        "child": links["child"],
        "origin_xyz": xyz,
        "origin_rpy": rpy,
        "mimic": _one(joint, "mimic", where) is not None,
    }
    axis = _vector3(_one(joint, "axis", where), "xyz", where)
    if axis is not None:
        d["axis"] = axis
    limit = _one(joint, "limit", where)
    if limit is not None:
        d["limit"] = {
            "lower": _float(limit, "lower", where, 0.0),
            "upper": _float(limit, "upper", where, 0.0),
            "velocity": _float(limit, "velocity", where),
            "effort": _float(limit, "effort", where),
        }
    dyn = _one(joint, "dynamics", where)
    if dyn is not None:
        d["viscous"] = _float(dyn, "damping", where, 0.0)
        d["coulomb"] = _float(dyn, "friction", where, 0.0)
    return d


def parse_urdf(text: str | bytes, where: str = "URDF") -> dict:
    """The tree description (:func:`dynid.model.tree.robot_from_tree`'s schema) of a URDF document.

    ``where`` prefixes the error messages (e.g. ``"URDF /path/robot.urdf"``).
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raw = text.decode(errors="replace") if isinstance(text, bytes) else text
        if "unbound prefix" in str(e) and "<xacro:" in raw:
            # a xacro element without the xacro namespace declared: not URDF yet
            raise ValueError(
                f"could not parse {where}: {e}: it holds <xacro:...> elements, a xacro file "
                f"rather than URDF; {_EXPAND}"
            ) from None
        raise ValueError(f"could not parse {where}: {e}") from None
    if root.tag != "robot":
        raise ValueError(f"{where}: the root element is <{root.tag}>, not <robot>")
    ns = f"{{{_XACRO_NS}}}"
    left = sorted(
        {e.tag[len(ns) :] for e in root.iter() if e.tag.startswith(ns)} - _XACRO_DECLARATIONS
    )
    if left:
        # macro calls, includes and conditionals stand for links and joints only xacro writes
        raise ValueError(
            f"{where}: unexpanded xacro elements {', '.join(f'<xacro:{t}>' for t in left)} (the "
            f"links and joints they stand for exist only once xacro runs); {_EXPAND}"
        )
    links: dict[str, dict | None] = {}
    for link in root.findall("link"):
        name = _attr(link, "name", where)
        if name in links:
            raise ValueError(f"{where}: link {name!r} is defined multiple times")
        links[name] = _link_record(link, f"{where} link {name!r}")
    joints, seen = [], set()
    for joint in root.findall("joint"):
        j = _joint_record(joint, where)
        if j["name"] in seen:
            raise ValueError(f"{where}: joint {j['name']!r} is defined multiple times")
        seen.add(j["name"])
        joints.append(j)
    return {"name": root.get("name") or "robot", "links": links, "joints": joints}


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
    text = str(path)
    if not text.lstrip().startswith("<"):
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"URDF file {p} does not exist")
        text = p.read_text()
    where = f"URDF {path}" if len(str(path)) < 200 else "URDF"
    # bytes: ElementTree refuses str input that carries an encoding declaration
    return robot_from_tree(
        parse_urdf(text.encode(), where),
        gravity=gravity,
        friction_eps=friction_eps,
        check_inertials=check_inertials,
    )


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
            f'    <origin xyz="{vec(T[:3, 3])}" rpy="{vec(rpy_from_matrix(T[:3, :3]))}"/>',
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
            f'    <origin xyz="{vec(T[:3, 3])}" rpy="{vec(rpy_from_matrix(T[:3, :3]))}"/>',
            f'    <parent link="{parent}"/>',
            f'    <child link="{fname}"/>',
            "  </joint>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
