"""The OpenCV peer: the one adapter through which every comparison calls OpenCV.

* :func:`calibrate_hand_eye` / :func:`calibrate_robot_world_hand_eye`: ``cv2.calibrateHandEye`` /
  ``cv2.calibrateRobotWorldHandEye`` in OpenCV's own frames, a method named as in hecal
  (:data:`OPENCV_AXXB`, :data:`OPENCV_AXZB`);
* :func:`estimate`: OpenCV's ``(X, Z)`` of ``A_i X = Z B_i`` in our frames (the sweep's peer);
* :func:`quiet`: OpenCV's console log silenced, the previous level restored after. Every call
  above runs inside it: on degenerate motions OpenCV logs "Hand-eye calibration failed! Not
  enough informative motions" and returns a (meaningless) estimate; a study counts such failures
  in its results (errors of the estimate against the truth), the console stays for the progress.

OpenCV is an optional peer (the ``test`` extra): ``cv2`` is imported only when a function here
is called.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

__all__ = [
    "OPENCV_AXXB",
    "OPENCV_AXZB",
    "quiet",
    "calibrate_hand_eye",
    "calibrate_robot_world_hand_eye",
    "estimate",
]

# OpenCV peers: our name -> cv2 constant name.
OPENCV_AXXB = {
    "tsai": "CALIB_HAND_EYE_TSAI",
    "park": "CALIB_HAND_EYE_PARK",
    "horaud": "CALIB_HAND_EYE_HORAUD",
    "andreff": "CALIB_HAND_EYE_ANDREFF",
    "daniilidis": "CALIB_HAND_EYE_DANIILIDIS",
}
OPENCV_AXZB = {"shah": "CALIB_ROBOT_WORLD_HAND_EYE_SHAH", "li": "CALIB_ROBOT_WORLD_HAND_EYE_LI"}


# quiet() may run in several threads at once (the engine's threaded Dask scheduler): the first
# to enter saves the level, the last to leave restores it, so that no interleaving leaves
# OpenCV silenced for the rest of the process
_QUIET_LOCK = threading.Lock()
_QUIET_STATE = {"depth": 0, "previous": None}


@contextlib.contextmanager
def quiet():
    """OpenCV's log level set to silent inside the block, the previous level restored after
    (also when the block raises, and when blocks overlap in several threads)."""
    import cv2

    logging = cv2.utils.logging
    with _QUIET_LOCK:
        if _QUIET_STATE["depth"] == 0:
            _QUIET_STATE["previous"] = logging.getLogLevel()
            logging.setLogLevel(logging.LOG_LEVEL_SILENT)
        _QUIET_STATE["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET_STATE["depth"] -= 1
            if _QUIET_STATE["depth"] == 0:
                logging.setLogLevel(_QUIET_STATE["previous"])


def _flag(table: dict[str, str], method: str) -> int:
    import cv2

    name = method.lower()
    if name not in table:
        raise ValueError(f"unknown OpenCV method {method!r}; known: {', '.join(table)}")
    return getattr(cv2, table[name])


def calibrate_hand_eye(R_gripper2base, t_gripper2base, R_target2cam, t_target2cam, method: str):
    """``cv2.calibrateHandEye`` (OpenCV's frames and return value ``(R_cam2gripper,
    t_cam2gripper)``), log silenced; ``method`` a key of :data:`OPENCV_AXXB` (any case).
    ``cv2.error`` propagates."""
    import cv2

    flag = _flag(OPENCV_AXXB, method)
    with quiet():
        return cv2.calibrateHandEye(
            list(R_gripper2base), list(t_gripper2base), list(R_target2cam), list(t_target2cam),
            method=flag,
        )  # fmt: skip


def calibrate_robot_world_hand_eye(
    R_world2cam, t_world2cam, R_base2gripper, t_base2gripper, method: str
):
    """``cv2.calibrateRobotWorldHandEye`` (returns ``(R_base2world, t_base2world,
    R_gripper2cam, t_gripper2cam)``), log silenced; ``method`` a key of :data:`OPENCV_AXZB`."""
    import cv2

    flag = _flag(OPENCV_AXZB, method)
    with quiet():
        return cv2.calibrateRobotWorldHandEye(
            list(R_world2cam), list(t_world2cam), list(R_base2gripper), list(t_base2gripper),
            method=flag,
        )  # fmt: skip


def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def estimate(A: np.ndarray, B: np.ndarray, method: str):
    """OpenCV's estimate of ``(X, Z)`` (``Z`` None for hand-eye methods) on our frames.

    ``A_i X = Z B_i`` with ``A_i = T_r_h``, ``B_i = T_c_e``. ``calibrateHandEye`` (eye-in-hand
    form ``T_b_g X T_c_t = const``): gripper2base = ``A_i``, target2cam = ``B_i^-1``, so its
    cam2gripper is our ``X``. ``calibrateRobotWorldHandEye`` (``T_c_w T_w_b = T_c_g T_g_b``):
    world2cam = ``A_i``, base2gripper = ``B_i``, so base2world is our ``X`` and gripper2cam our
    ``Z``.
    """
    if method in OPENCV_AXXB:
        Bi = np.linalg.inv(B)
        R, t = calibrate_hand_eye(A[:, :3, :3], A[:, :3, 3:], Bi[:, :3, :3], Bi[:, :3, 3:], method)
        return _pose(R, t), None
    Rx, tx, Rz, tz = calibrate_robot_world_hand_eye(
        A[:, :3, :3], A[:, :3, 3:], B[:, :3, :3], B[:, :3, 3:], method
    )
    return _pose(Rx, tx), _pose(Rz, tz)
