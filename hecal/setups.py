"""The setups of a calibration: which poses go in, which are inverted, and what X and Z are.

One record per setup, read by the builders (:mod:`hecal.problem`), the time model
(:mod:`hecal.data.timing`), the planner and the command line, so that none of them keeps a table
of its own:

=============== ================== ===================== ==================== =================
setup           ``A_i``            ``B_i``               ``X``                ``Z``
=============== ================== ===================== ==================== =================
``eye_in_hand`` ``T_base_gripper`` ``T_cam_target^-1``   ``T_gripper_cam``    ``T_base_target``
``eye_to_hand`` ``T_base_gripper`` ``T_cam_target``      ``T_gripper_target`` ``T_base_cam``
``robot_world`` ``T_cam_world``    ``T_base_gripper^-1`` ``T_world_base``     ``T_cam_gripper``
``motions``     ``A_ij``           ``B_ij``              ``X``                (none)
=============== ================== ===================== ==================== =================

A pose that enters inverted carries its noise through the inverse: a right perturbation of ``T``
is a left one of ``T^-1``, which the builders turn back into a right one with ``Ad_T``
(``hecal.ml.noise.inverted``). Plain Python, no jax: the command line reads it before it
imports jax.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

__all__ = ["Setup", "SETUP", "SETUPS", "FRAMES", "ARGUMENTS", "setup_poses"]

Source = Literal["robot", "sensor"]


@dataclasses.dataclass(frozen=True)
class Setup:
    """One setup of ``A_i X = Z B_i`` (module table).

    Attributes:
        name: the setup's name, that of its builder (``hecal.eye_to_hand``).
        robot, sensor: the names of the builder's two pose arguments, for messages.
        X, Z: the frames of the unknowns (``Z`` is None for motions).
        A, B: where each side comes from, ``("robot" | "sensor", inverted)``.
    """

    name: str
    robot: str
    sensor: str
    X: str
    Z: str | None
    A: tuple[Source, bool]
    B: tuple[Source, bool]


#: every setup by name
SETUP: dict[str, Setup] = {
    s.name: s
    for s in (
        Setup("eye_in_hand", "T_base_gripper", "T_cam_target", "T_gripper_cam", "T_base_target",
              ("robot", False), ("sensor", True)),
        Setup("eye_to_hand", "T_base_gripper", "T_cam_target", "T_gripper_target", "T_base_cam",
              ("robot", False), ("sensor", False)),
        Setup("robot_world", "T_base_gripper", "T_cam_world", "T_world_base", "T_cam_gripper",
              ("sensor", False), ("robot", True)),
        Setup("motions", "A (robot motions)", "B (sensor motions)", "X", None,
              ("robot", False), ("sensor", False)),
    )
}  # fmt: skip

#: setups of a problem; ``"motions"`` is ``A_k X = X B_k`` on given motion pairs
SETUPS: tuple[str, ...] = tuple(SETUP)
#: names of the frames of (X, Z) per setup (Z is None for motions)
FRAMES: dict[str, tuple[str, str | None]] = {s.name: (s.X, s.Z) for s in SETUP.values()}
#: the names of the two arguments of each builder, for messages
ARGUMENTS: dict[str, tuple[str, str]] = {s.name: (s.robot, s.sensor) for s in SETUP.values()}


def setup_poses(setup: str, T_robot, T_sensor, inverse):
    """``(A, B)`` of ``setup`` from the robot and sensor poses (module table); ``inverse`` is the
    rigid inverse of the array type (numpy or JAX)."""
    s, poses = SETUP[setup], {"robot": T_robot, "sensor": T_sensor}

    def side(source: Source, inverted: bool):
        return inverse(poses[source]) if inverted else poses[source]

    return side(*s.A), side(*s.B)
