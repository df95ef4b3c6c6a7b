"""Inertial algebra and poses in numpy (concrete float64 values), for the model loaders.

The 10 inertial parameters of a link about its frame origin, in link-frame axes (Pinocchio's
order, :data:`dynid.model.robot.INERTIAL_NAMES`)::

    pi = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

with ``I = I_com + m (|c|^2 1 - c c^T)`` (parallel axis). Poses are 4x4 homogeneous matrices;
orientations in URDF's fixed-axis roll-pitch-yaw, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

This module knows nothing of robots or file formats: the loaders (:mod:`dynid.model.tree`,
:mod:`dynid.model.urdf`, :mod:`dynid.model.dh`) use it to build :class:`dynid.model.robot.Robot`
arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "inertial_from_com",
    "transform_inertial",
    "inertia_matrix",
    "check_inertia",
    "rpy_matrix",
    "rpy_from_matrix",
    "pose_np",
]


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


def inertia_matrix(v: Sequence[float]) -> np.ndarray:
    """The symmetric 3x3 tensor of its 6 entries ``(I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``."""
    xx, xy, yy, xz, yz, zz = v
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], dtype=float)


def transform_inertial(pi: np.ndarray, T_a_b: np.ndarray) -> np.ndarray:
    """Express the inertial parameters ``pi`` (about the origin of frame b) about frame a."""
    m = pi[0]
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    I_b = inertia_matrix(pi[4:])
    if m > 0:
        c_b = pi[1:4] / m
        Ic_b = I_b - m * (c_b @ c_b * np.eye(3) - np.outer(c_b, c_b))
        return inertial_from_com(m, R @ c_b + t, R @ Ic_b @ R.T)
    # massless: inertia about any point is the same rotated tensor (and h = 0)
    I_a = R @ I_b @ R.T
    return np.array(
        [0.0, 0, 0, 0, I_a[0, 0], I_a[0, 1], I_a[1, 1], I_a[0, 2], I_a[1, 2], I_a[2, 2]]
    )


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


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_matrix` (``R = Rz(y) Ry(p) Rx(r)``); at gimbal lock the whole
    undetermined angle goes into roll."""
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


def pose_np(xyz: Sequence[float] = (0, 0, 0), rpy: Sequence[float] = (0, 0, 0)) -> np.ndarray:
    """The 4x4 pose of a translation ``xyz`` and a roll-pitch-yaw rotation (URDF ``<origin>``)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T
