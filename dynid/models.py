"""Robot models with their sources cited: shipped ones as data files in ``dynid/data``, and
the Panda read from a package installed beside this one.

* :func:`tx90`: Staubli TX90, transcribed from ros-industrial's URDF (Apache-2.0); see
  ``dynid/data/staubli_tx90.json`` for the source, licence and conventions; with
  ``coupled_wrist=True`` its motors, gears and the coupled wrist (assumed figures, stated there).
* :func:`puma560`: Unimation PUMA 560, standard DH, Armstrong, Khatib and Burdick (1986) inertials
  with Corke's corrections (Corke and Armstrong-Helouvry 1994; Robotics Toolbox
  ``mdl_puma560.m``), motor inertias and friction reflected to the joints; see
  ``dynid/data/puma560.json``.
* :func:`panda`: Franka Emika Panda (7 revolute joints, no hand) with Gaz et al.'s identified
  inertials, read from the installed ``example-robot-data`` package (not shipped here: the
  ``test`` extra installs it); the hand is cut off in :func:`panda_urdf`.

The Panda is derived, not transcribed, so that the file nobody here wrote stays the source: the
subtree below ``panda_link8`` is removed and the rest written back by ElementTree, which
reproduces, byte for byte, the ``robots/panda_gaz_nohand.urdf`` of the recorded-data folder
(:data:`PANDA_URDF_SHA256`).
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from importlib import metadata, resources

import numpy as np

from dynid.model.dh import robot_from_dh
from dynid.model.robot import Robot
from dynid.model.transmission import Transmission
from dynid.model.tree import robot_from_tree
from dynid.model.urdf import robot_from_urdf

__all__ = [
    "tx90",
    "tx90_wrist_transmission",
    "puma560",
    "panda",
    "panda_urdf",
    "panda_source",
    "PANDA_DISTRIBUTION",
    "PANDA_URDF_SHA256",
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
    :func:`dynid.model.tree.robot_from_tree` for the fields)."""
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

    Link frames are the joint frames (see :mod:`dynid.model.dh`); the DH frames are ``"dh_1"`` ..
    ``"dh_6"``. Armature and friction are Corke's motor values reflected to the joints
    (:func:`reflect_motor`); ``robot.without_friction()`` gives the rigid-body model that
    SymPyBotics' and Corke's ``rne`` reference figures use.
    """
    return load_json(data_path("puma560.json"))


#: the PyPI distribution that holds the Panda URDF (Gepetto's example-robot-data, BSD-3-Clause)
PANDA_DISTRIBUTION = "example-robot-data"
# its place in the wheel: a cmeel wheel ships data only, under site-packages/cmeel.prefix, and no
# Python module to import, so the file is found through the distribution's own file list
_PANDA_MEMBER = "robots/panda_description/urdf/panda.urdf"
#: SHA-256 of :func:`panda_urdf`, the digest of ``robots/panda_gaz_nohand.urdf`` in the
#: recorded-data folder (derived from example-robot-data 6.0.0; its data README)
PANDA_URDF_SHA256 = "3d09886725b0a27b16165a8da17ce15b09a64f62c4c637c5153d17a820e148b0"
# the hand's root link: it and every link below it, with their joints, are cut off
_PANDA_HAND = "panda_hand"


def panda_source():
    """Path of ``panda_description/urdf/panda.urdf`` in the installed example-robot-data
    (inside site-packages; found through :mod:`importlib.metadata`, nothing is downloaded).

    Raises ImportError naming the fix when the package is not installed or lacks the file.
    """
    fix = f"pip install {PANDA_DISTRIBUTION} (or pip install robocal[test])"
    try:
        dist = metadata.distribution(PANDA_DISTRIBUTION)
    except metadata.PackageNotFoundError:
        raise ImportError(
            f"dynid.models.panda() reads the Panda URDF of the {PANDA_DISTRIBUTION} package, "
            f"which is not installed: {fix}"
        ) from None
    hits = [f for f in dist.files or () if str(f).endswith(_PANDA_MEMBER)]
    path = dist.locate_file(hits[0]) if len(hits) == 1 else None
    if path is None or not path.is_file():
        raise ImportError(
            f"{PANDA_DISTRIBUTION} {dist.version} is installed but holds no single "
            f"{_PANDA_MEMBER} (found {len(hits)}, file present: {path is not None}): {fix}"
        )
    return path


def panda_urdf() -> str:
    """The Panda's URDF without the hand: ``panda.urdf`` of example-robot-data (see
    :func:`panda_source`) with the link ``panda_hand``, every link below it (``panda_hand_tcp``
    and the two fingers) and their joints (``panda_hand_joint``, ``panda_hand_tcp_joint``, the
    two prismatic finger joints) removed; the chain ends at the flange frame ``panda_link8``.

    Written back by ElementTree (comments and the unused ``xacro`` namespace dropped), which
    reproduces the recorded-data folder's ``robots/panda_gaz_nohand.urdf`` byte for byte
    (:data:`PANDA_URDF_SHA256`).
    """
    tree = ET.parse(panda_source())
    root = tree.getroot()
    hand = {_PANDA_HAND}
    joints = [e for e in root if e.tag == "joint"]
    grew = True
    while grew:  # the subtree below the hand, whatever order the file lists its joints in
        grew = False
        for j in joints:
            parent, child = j.find("parent").get("link"), j.find("child").get("link")
            if parent in hand and child not in hand:
                hand.add(child)
                grew = True
    for e in list(root):
        if (e.tag == "link" and e.get("name") in hand) or (
            e.tag == "joint" and e.find("child").get("link") in hand
        ):
            root.remove(e)
    out = io.BytesIO()
    tree.write(out, encoding="utf-8", xml_declaration=True)
    return out.getvalue().decode()


def panda() -> Robot:
    """Franka Emika Panda, 7 revolute joints, no hand: kinematics, limits and ``<dynamics
    damping>`` of franka_ros' description, with the inertial parameters identified by Gaz,
    Cognetti, Oliva, Robuffo Giordano and De Luca ("Dynamic identification of the Franka Emika
    Panda robot with retrieval of feasible parameters using penalty-based optimization", RA-L
    2019). Extra frame: ``panda_link8`` (the flange, 0.107 m along joint 7's axis).

    Source: the PyPI package ``example-robot-data`` 6.0.0 (Gepetto, BSD-3-Clause; upstream
    Gepetto/example-robot-data), file ``robots/panda_description/urdf/panda.urdf`` (that folder's
    own LICENSE is franka_ros' Apache-2.0), with the hand removed (:func:`panda_urdf`). Not
    shipped in this package: install ``example-robot-data`` (the ``test`` extra does); without
    it, ImportError names the fix.
    """
    return robot_from_urdf(panda_urdf())
