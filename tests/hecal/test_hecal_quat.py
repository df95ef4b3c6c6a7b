"""``robocal.quat.atan2`` (the branch-free arctangent of the rotation logarithms) against numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robocal.quat import atan2, quat_rotvec


def _ulps(got, ref):
    """``|got - ref|`` in ulps of ``got``'s dtype at ``ref`` (``ref`` in float64)."""
    return np.abs(got.astype(np.float64) - ref) / np.spacing(np.abs(ref).astype(got.dtype))


@pytest.mark.parametrize("dtype, max_ulp", [(np.float64, 1.0), (np.float32, 2.0)])
def test_atan2_within_an_ulp_or_two_of_numpy(dtype, max_ulp):
    """Every octant, ratios from 1e-9 to 1e9 and the reduction's seams (|y| = |x|, t = 0.66),
    in float64 and float32, against numpy's float64 (numpy's own float32 arctan2 is itself up to
    3 ulp off)."""
    rng = np.random.default_rng(0)
    n = 200_000
    y = rng.standard_normal(n) * np.exp(rng.uniform(-20, 20, n))
    x = rng.standard_normal(n)
    t = np.concatenate([np.linspace(0.6, 0.7, 1001), np.linspace(0.999, 1.001, 1001)])
    y = np.concatenate([y, t, -t, t, -t])
    x = np.concatenate([x, np.ones_like(t), np.ones_like(t), -np.ones_like(t), -np.ones_like(t)])
    y, x = y.astype(dtype), x.astype(dtype)
    got = np.asarray(jax.jit(atan2)(y, x))
    assert got.dtype == dtype
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert _ulps(got, ref).max() <= max_ulp


def test_atan2_special_values():
    y = np.array([0.0, -0.0, 0.0, 1.0, -1.0, 1e-300, 5e-324, np.inf, 1.0, np.nan, 1.0])
    x = np.array([0.0, 1.0, -1.0, 0.0, 0.0, 1.0, -1.0, 1.0, -np.inf, 1.0, np.nan])
    got = np.asarray(atan2(jnp.asarray(y), jnp.asarray(x)))
    ref = np.arctan2(y, x)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_allclose(got[ok], ref[ok], rtol=2.3e-16, atol=0)
    assert np.signbit(got[1])  # atan2(-0, 1) = -0


def test_quat_rotvec_near_0_and_pi():
    """The rotation vector of quaternions of angle 1e-12 to pi equals ``2 atan2(|v|, w) v / |v|``
    computed by numpy, to a few ulp; with ``w < 0`` (the other branch, angle ``2 pi - theta``)
    too, away from ``theta = 0`` (there the series ``2 / w`` is the ``w > 0`` branch's)."""
    rng = np.random.default_rng(1)
    axis = rng.standard_normal((7, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    theta = np.array([1e-12, 1e-7, 1e-3, 1.0, np.pi - 1e-3, np.pi - 1e-9, np.pi])
    q = np.concatenate([np.cos(theta / 2)[:, None], np.sin(theta / 2)[:, None] * axis], -1)
    q = np.concatenate([q, -q[2:]])
    n = np.linalg.norm(q[:, 1:], axis=-1)
    ref = (2 * np.arctan2(n, q[:, 0]) / n)[:, None] * q[:, 1:]
    np.testing.assert_allclose(np.asarray(quat_rotvec(jnp.asarray(q))), ref, rtol=1e-15)
