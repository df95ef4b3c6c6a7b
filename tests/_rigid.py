"""Plain-numpy rigid transforms for building test data independently of hecal's own code."""

import numpy as np


def rot(rng, angle, axis=None):
    """Rotation by ``angle`` about ``axis`` (random if None), by Rodrigues' formula."""
    axis = rng.normal(size=3) if axis is None else np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def pose(R, t):
    """``[[R, t], [0, 1]]``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T
