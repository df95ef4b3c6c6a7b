"""Shipped robot models, as data files in ``dynid/data`` with their sources cited.

* :func:`tx90`: Staubli TX90, transcribed from ros-industrial's URDF (Apache-2.0); see
  ``dynid/data/staubli_tx90.json`` for the source, licence and conventions; with
  ``coupled_wrist=True`` its motors, gears and the coupled wrist (assumed figures, stated there).
* :func:`puma560`: Unimation PUMA 560, standard DH, Armstrong, Khatib and Burdick (1986) inertials
  with Corke's corrections (Corke and Armstrong-Helouvry 1994; Robotics Toolbox
  ``mdl_puma560.m``), motor inertias and friction reflected to the joints; see
  ``dynid/data/puma560.json``.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

from dynid.dh import robot_from_dh
from dynid.robot import Robot
from dynid.transmission import Transmission
from dynid.tree import robot_from_tree

__all__ = [
    "tx90",
    "tx90_wrist_transmission",
    "puma560",
    "load_json",
    "data_path",
    "reflect_motor",
    "TX90_RATIOS",
    "TX90_WRIST_COUPLING",
    "TX90_MOTOR_INERTIA",
    "TX90_MOTOR_VISCOUS",
    "TX90_MOTOR_COULOMB",
]


def data_path(name: str):
    """Path of a data file shipped in ``dynid/data``."""
    return resources.files("dynid") / "data" / name


def load_json(path) -> Robot:
    """Load a model file written in the ``dynid-robot-tree/1`` schema (see
    :func:`dynid.tree.robot_from_tree` for the fields)."""
    with open(path) as f:
        doc = json.load(f)
    fmt = doc.get("format")
    if fmt == "dynid-robot-tree/1":
        return robot_from_tree(doc)
    if fmt == "dynid-robot-dh/1":
        return _robot_from_dh_doc(doc)
    raise ValueError(
        f"{path}: unknown model format {fmt!r} "
        "(expected 'dynid-robot-tree/1' or 'dynid-robot-dh/1')"
    )


def reflect_motor(Jm: float, G: float, B: float, Tc: tuple[float, float]) -> dict:
    """Motor-side rotor inertia and friction reflected to the joint (Corke's conventions).

    The motor turns ``G`` times faster than the joint (``G`` signed), so the joint feels
    ``Ia = Jm G^2`` and ``fv = B G^2``. The motor's Coulomb friction ``Tc = (T+, T-)`` (for
    positive and negative motor speed) gives ``G Tc`` at the joint for the motor direction
    ``sign(G qd)``; its asymmetric part becomes a torque offset: ``fc = (c+ - c-) / 2``,
    ``fo = (c+ + c-) / 2`` with ``c+-`` the joint-side values for ``qd > 0`` and ``qd < 0``.
    """
    t_pos, t_neg = Tc
    c_pos = G * (t_pos if G > 0 else t_neg)
    c_neg = G * (t_neg if G > 0 else t_pos)
    return {
        "armature": Jm * G**2,
        "viscous": B * G**2,
        "coulomb": 0.5 * (c_pos - c_neg),
        "offset": 0.5 * (c_pos + c_neg),
    }


def _robot_from_dh_doc(doc: dict) -> Robot:
    dh = doc["dh"]
    if list(dh.get("columns", [])) != ["theta", "d", "a", "alpha"]:
        raise ValueError("DH columns must be ['theta', 'd', 'a', 'alpha']")
    motors = [reflect_motor(m["Jm"], m["G"], m["B"], tuple(m["Tc"])) for m in doc.get("motors", [])]
    joint = {
        k: [m[k] for m in motors] or None for k in ("armature", "viscous", "coulomb", "offset")
    }
    qlim = np.deg2rad(np.asarray(doc["qlim_deg"], dtype=float)) if "qlim_deg" in doc else None
    return robot_from_dh(
        dh["rows"],
        modified=dh["convention"] == "modified",
        inertials=doc["links"],
        lower=None if qlim is None else qlim[:, 0],
        upper=None if qlim is None else qlim[:, 1],
        gravity=doc.get("gravity", (0.0, 0.0, -9.81)),
        check_inertials=False,
        name=doc.get("name", "dh_robot"),
        **joint,
    )


#: Staubli TX90 transmission, an ASSUMPTION where no figure is published (see :func:`tx90`).
TX90_RATIOS = (100.0, 100.0, 80.0, 70.0, 70.0, 50.0)
TX90_WRIST_COUPLING = 1.0
TX90_MOTOR_INERTIA = (4e-4, 4e-4, 2e-4, 8e-5, 8e-5, 8e-5)  # kg m^2 at the motor
TX90_MOTOR_VISCOUS = (8e-4, 8e-4, 6e-4, 4e-4, 4e-4, 4e-4)  # N m s/rad at the motor
TX90_MOTOR_COULOMB = (0.10, 0.12, 0.08, 0.05, 0.05, 0.04)  # N m at the motor


def tx90_wrist_transmission() -> Transmission:
    """The Staubli coupled wrist as a :class:`dynid.Transmission`: motor 6 turns with joint 5,
    ``qd_m6 = r_6 (qd_6 + c qd_5)`` with ``c = TX90_WRIST_COUPLING``; every other motor drives
    its own joint through its ratio ``TX90_RATIOS`` (see :func:`tx90` for what is an
    assumption)."""
    C = np.eye(6)
    C[5, 4] = TX90_WRIST_COUPLING
    return Transmission.create(TX90_RATIOS, C, tuple(f"motor_{k + 1}" for k in range(6)))


def tx90(coupled_wrist: bool = False) -> Robot:
    """Staubli TX90 (6 revolute joints), kinematics and CAD-estimated inertials of
    ros-industrial/staubli_experimental (Apache-2.0). Extra frames: ``base`` (Staubli world
    coordinates, 0.478 m above ``base_link``), ``flange`` and ``tool0``.

    ``coupled_wrist=True`` attaches the motors (:func:`tx90_wrist_transmission`): on Staubli
    arms the motor of axis 6 sits before axis 5 and turns when joint 5 moves (a unit coupling
    between axes 5 and 6 is documented for the RX family, of which the TX is the successor, in
    Servotronix's softMC robot-model notes). Stated as ASSUMPTIONS, since Staubli publishes
    neither for the TX90: the gear ratios ``TX90_RATIOS`` (motor turns per joint turn; round
    values of the usual order for a 6 kg-payload arm, not Staubli's), the coupling's sign and
    size ``TX90_WRIST_COUPLING = 1``, and the motor-side rotor inertias, viscous and Coulomb
    coefficients ``TX90_MOTOR_*`` (of the order of 1-2 kW servo motors). Replace them with the
    controller's figures (the CS8's axis configuration holds the ratios and the coupling) for a
    real log; identification estimates the motor terms anyway, the transmission must be known.
    """
    robot = load_json(data_path("staubli_tx90.json"))
    if not coupled_wrist:
        return robot
    return robot.with_transmission(
        tx90_wrist_transmission(),
        armature=TX90_MOTOR_INERTIA,
        viscous=TX90_MOTOR_VISCOUS,
        coulomb=TX90_MOTOR_COULOMB,
    )


def puma560() -> Robot:
    """Unimation PUMA 560 (6 revolute joints, standard DH) with Corke's parameters.

    Link frames are the joint frames (see :mod:`dynid.dh`); the DH frames are ``"dh_1"`` ..
    ``"dh_6"``. Armature and friction are Corke's motor values reflected to the joints
    (:func:`reflect_motor`); ``robot.without_friction()`` gives the rigid-body model that
    SymPyBotics' and Corke's ``rne`` reference figures use.
    """
    return load_json(data_path("puma560.json"))
