"""Robots from a plain tree description (URDF semantics): :func:`robot_from_tree`.

The description is a ``dict`` (the ``dynid-robot-tree/1`` schema of the shipped JSON models, and
what :func:`dynid.model.urdf.parse_urdf` makes of a URDF file): links with an optional inertial
(mass, COM pose, inertia about the COM), joints with type, parent, child, origin, axis, limits and
joint terms. Conversion rules:

* Joint types: ``revolute`` and ``prismatic`` map to themselves, ``continuous`` is a revolute joint
  without position limits, ``fixed`` joints are merged: the child link's inertia is moved into the
  nearest moving ancestor (or dropped if that is the fixed base), and the child becomes a named
  extra frame (``tool0``, ``flange``...). ``floating``, ``planar`` and mimic joints are refused.
* Link frames are URDF link frames (= joint frames). Each inertial (mass, COM origin
  ``xyz``/``rpy``, inertia about the COM in the rotated axes) becomes the 10 parameters about the
  link origin (parallel-axis theorem after rotating the tensor into link axes).
* Refused with a message naming the link or joint: closed loops (a link with two parent joints, or
  a cycle), several roots, unsupported joint types, a moving link without any inertial, and
  non-physical inertials (negative mass, an inertia tensor about the COM that is not positive
  semi-definite or violates the triangle inequality ``I_a + I_b >= I_c`` of its principal moments).
"""

from __future__ import annotations

import numpy as np

from dynid.model.inertia import (
    check_inertia,
    inertial_from_com,
    pose_np,
    rpy_matrix,
    transform_inertial,
)
from dynid.model.robot import Robot

__all__ = ["robot_from_tree", "INERTIA_KEYS", "SUPPORTED_JOINT_TYPES"]

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
"""Joint types of a tree description (URDF's names) that :func:`robot_from_tree` accepts."""

INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
"""Keys of the inertia tensor about the COM in a tree description (URDF's ``<inertia>``)."""


def _inertial_params(name: str, rec: dict | None, check: bool = True) -> np.ndarray | None:
    """10 parameters of one link about its own frame, or None when it has no inertial."""
    if rec is None:
        return None
    I6 = rec.get("inertia_com", {})
    ixx, ixy, ixz, iyy, iyz, izz = (float(I6.get(k, 0.0)) for k in INERTIA_KEYS)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    mass = float(rec.get("mass", 0.0))
    if check:
        check_inertia(f"link {name!r}", mass, I)
    return inertial_from_com(
        mass, rec.get("com_xyz", (0, 0, 0)), I, rpy_matrix(rec.get("com_rpy", (0, 0, 0)))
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
        if jtype not in SUPPORTED_JOINT_TYPES:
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
