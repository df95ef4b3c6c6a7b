"""hecal.OnlineCalibration: after every pose its estimate is the batch hecal.calibrate of the same
poses (to 1 % of a standard deviation, a small fraction of the uncertainty), and it plans the
next pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import hecal
from robocal.se3 import numpy_exp, numpy_log

NOISE = hecal.NoiseModel(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)


def _noisy_rig(n, seed=5):
    """The seed's rig (10 deg, +-5 cm) in numpy, with measurements perturbed by NOISE."""
    rng = np.random.default_rng(seed)
    X, Z = np.eye(4), np.eye(4)
    X[:3, :3], X[:3, 3] = Rotation.random(random_state=7).as_matrix(), (0.1, -0.05, 0.08)
    Z[:3, :3], Z[:3, 3] = Rotation.random(random_state=8).as_matrix(), (1.5, 0.3, 0.4)
    axis = rng.normal(size=(n, 3))
    w = axis / np.linalg.norm(axis, axis=1, keepdims=True) * rng.uniform(0, np.deg2rad(10), (n, 1))
    A = np.tile(np.eye(4), (n, 1, 1))
    A[:, :3, :3] = Rotation.from_rotvec(w).as_matrix()
    A[:, :3, 3] = np.array([0.7, 0.0, 0.5]) + rng.uniform(-0.05, 0.05, (n, 3))
    B = np.linalg.inv(Z) @ A @ X

    def noisy(T, s_t, s_r):
        xi = rng.normal(size=(len(T), 6)) * np.r_[[s_t] * 3, [s_r] * 3]
        return T @ numpy_exp(xi)

    return X, Z, A, noisy(A, 1e-4, 1e-4), noisy(B, 2.5e-4, 2e-3)


def test_online_estimate_is_the_batch_estimate_after_every_pose():
    X, Z, A_true, A, B = _noisy_rig(10)
    online = hecal.OnlineCalibration("eye_to_hand", NOISE)
    for k in range(10):
        est = online.add(A[k], B[k])
        if k < 2:
            assert est is None
            continue
        assert est is not None  # three generic poses determine X and Z
        batch = hecal.calibrate(hecal.eye_to_hand(A[: k + 1], B[: k + 1], noise=NOISE))
        d = np.concatenate(
            [numpy_log(np.linalg.inv(batch.X) @ est.X), numpy_log(np.linalg.inv(batch.Z) @ est.Z)]
        )
        assert np.max(np.abs(d) / batch.std) < 0.01
        np.testing.assert_allclose(est.covariance, batch.covariance, rtol=1e-3)


def test_suggest_plans_from_the_prior_then_from_the_estimate():
    X, Z, A_true, A, B = _noisy_rig(12, seed=6)
    with pytest.raises(ValueError, match="prior=\\(X, Z\\)"):
        hecal.OnlineCalibration("eye_to_hand", NOISE).suggest(A_true)
    online = hecal.OnlineCalibration("eye_to_hand", NOISE, prior=(X, Z))
    taken = []
    for _ in range(4):
        plan = online.suggest(A_true)
        j = int(plan.indices[0])
        direct = hecal.plan_poses(
            A_true,
            *((X, Z) if online.estimate is None else (online.estimate.X, online.estimate.Z)),
            NOISE,
            1,
            taken=A[taken] if taken else None,
        )
        assert j == int(direct.indices[0])
        taken.append(j)
        online.add(A[j], B[j])
    assert online.estimate is not None and online.n == 4
    with pytest.raises(ValueError, match="needs the noise model"):
        hecal.OnlineCalibration("eye_to_hand", hecal.NoiseModel())
