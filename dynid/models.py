"""Shipped robot models, as data files in ``dynid/data`` with their sources cited.

* :func:`tx90`: Staubli TX90, transcribed from ros-industrial's URDF (Apache-2.0); see
  ``dynid/data/staubli_tx90.json`` for the source, licence and conventions.
"""

from __future__ import annotations

import json
from importlib import resources

from dynid.robot import Robot
from dynid.urdf import robot_from_tree

__all__ = ["tx90", "load_json", "data_path"]


def data_path(name: str):
    """Path of a data file shipped in ``dynid/data``."""
    return resources.files("dynid") / "data" / name


def load_json(path) -> Robot:
    """Load a model file written in the ``dynid-robot-tree/1`` schema (see
    :func:`dynid.urdf.robot_from_tree` for the fields)."""
    with open(path) as f:
        doc = json.load(f)
    fmt = doc.get("format")
    if fmt == "dynid-robot-tree/1":
        return robot_from_tree(doc)
    raise ValueError(f"{path}: unknown model format {fmt!r} (expected 'dynid-robot-tree/1')")


def tx90() -> Robot:
    """Staubli TX90 (6 revolute joints), kinematics and CAD-estimated inertials of
    ros-industrial/staubli_experimental (Apache-2.0). Extra frames: ``base`` (Staubli world
    coordinates, 0.478 m above ``base_link``), ``flange`` and ``tool0``."""
    return load_json(data_path("staubli_tx90.json"))
