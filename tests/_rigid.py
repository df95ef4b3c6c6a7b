"""Plain-numpy rigid transforms for building test data independently of hecal's own code."""

import numpy as np
import scipy.linalg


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


def se3_expm(xi):
    """SE(3) exp of jaxlie tangents ``(rho, omega)`` ``(..., 6)`` by the matrix exponential of
    the twist matrix (independent of hecal's closed form); returns ``(max(1, ...), 4, 4)``."""
    xi = np.atleast_2d(xi)
    M = np.zeros(xi.shape[:-1] + (4, 4))
    M[..., :3, 3] = xi[..., :3]
    w = xi[..., 3:]
    M[..., 0, 1], M[..., 0, 2], M[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    M[..., 1, 0], M[..., 2, 0], M[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return np.stack([scipy.linalg.expm(m) for m in M.reshape(-1, 4, 4)]).reshape(M.shape)
