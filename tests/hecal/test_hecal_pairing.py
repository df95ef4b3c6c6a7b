"""hecal.data.pairing: SE(3) interpolation, stream pairing, time-offset estimation.

References: jaxlie's SE(3) exp / log (through ``robocal.lie``) for the closed-form maps, exact
constant-twist trajectories, and synthetic streams with a known clock offset.
"""

import numpy as np
import pytest
from _rigid import se3_expm
from scipy.spatial.transform import Rotation

import hecal
from robocal import lie
from robocal.se3 import numpy_exp as _se3_exp
from robocal.se3 import numpy_log as _se3_log


def poses_at(t):
    """A smooth trajectory with varying angular speed (so that time offsets are observable)."""
    t = np.asarray(t, dtype=float)
    w = np.stack([0.6 * np.sin(1.3 * t), 0.5 * np.sin(0.7 * t + 1.0), 0.4 * np.sin(2.1 * t)], -1)
    T = np.tile(np.eye(4), t.shape + (1, 1))
    T[..., :3, :3] = Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(t.shape + (3, 3))
    T[..., :3, 3] = np.stack([0.3 * np.sin(0.9 * t), 0.2 * np.cos(1.1 * t), 0.1 * t], -1)
    return T


def test_closed_form_exp_log_match_jaxlie():
    rng = np.random.default_rng(0)
    n = 300
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    # jaxlie replaces V by R below 1e-5 rad (an O(theta) approximation), so compare above it
    ang = np.concatenate(
        [
            rng.uniform(1e-4, 0.1, 100),
            rng.uniform(0.1, 3.0, 100),
            np.pi - 10 ** rng.uniform(-7, -2, 100),
        ]
    )
    xi = np.concatenate([rng.normal(size=(n, 3)), axis * ang[:, None]], axis=1)
    np.testing.assert_allclose(_se3_exp(xi), np.asarray(lie.exp(xi)), atol=1e-12)
    np.testing.assert_allclose(_se3_exp(xi), se3_expm(xi), atol=1e-12)
    T = np.asarray(lie.exp(xi))
    np.testing.assert_allclose(
        _se3_log(T), np.asarray(lie.log(T)), atol=1e-7
    )  # log is ill-conditioned at pi
    np.testing.assert_allclose(_se3_log(_se3_exp(xi))[:200], xi[:200], atol=1e-12)


def test_interpolation_is_exact_on_a_constant_twist_trajectory():
    rng = np.random.default_rng(1)
    T0 = se3_expm(rng.normal(size=6))[0]
    xi = np.array([0.3, -0.2, 0.5, 0.8, -0.4, 1.1])  # body twist (m/s, rad/s)
    t = np.sort(rng.uniform(0.0, 2.0, 40))  # irregular sampling, < 0.3 rad between samples
    truth = lambda s: T0 @ se3_expm(s[:, None] * xi)  # noqa: E731
    tq = rng.uniform(t[0], t[-1], 200)
    Tq, valid = hecal.data.pairing.interpolate_poses(t, truth(t), tq, max_gap=1.0)
    assert valid.all()
    np.testing.assert_allclose(Tq, truth(tq), atol=1e-12)
    # at the sample instants the samples come back
    Ts, _ = hecal.data.pairing.interpolate_poses(t, truth(t), t, max_gap=1.0)
    np.testing.assert_allclose(Ts, truth(t), atol=1e-13)


def test_queries_outside_or_in_gaps_are_not_interpolated():
    t = np.array([0.0, 0.1, 0.2, 1.2, 1.3])  # one gap of 1 s
    T = poses_at(t)
    tq = np.array([-0.05, 0.05, 0.15, 0.7, 1.25, 1.35])
    Tq, valid = hecal.data.pairing.interpolate_poses(
        t, T, tq
    )  # default gap threshold: 5 x median dt
    assert valid.tolist() == [False, True, True, False, True, False]
    np.testing.assert_array_equal(Tq[~valid], np.broadcast_to(np.eye(4), (3, 4, 4)))
    _, valid = hecal.data.pairing.interpolate_poses(t, T, tq, max_gap=2.0)
    assert valid.tolist() == [False, True, True, True, True, False]


def test_pair_streams_no_overlap_names_both_ranges():
    ta, tb = np.linspace(0, 10, 50), np.linspace(20, 30, 40)
    with pytest.raises(
        ValueError,
        match=r"do not overlap in time.*\[0\.000000, 10\.000000\].*\[20\.000000, 30\.000000\]",
    ):
        hecal.pair_streams(ta, poses_at(ta), tb, poses_at(tb))
    # the offset can make them overlap
    p = hecal.pair_streams(ta, poses_at(ta), tb, poses_at(tb - 20.0), time_offset=-20.0)
    assert len(p.t) == 40


def test_pair_streams_rejects_unsorted_and_mismatched():
    t = np.linspace(0, 1, 10)
    with pytest.raises(ValueError, match="increase strictly"):
        hecal.pair_streams(t[::-1], poses_at(t), t, poses_at(t))
    with pytest.raises(ValueError, match="do not match"):
        hecal.pair_streams(t, poses_at(t)[:5], t, poses_at(t))
    with pytest.raises(ValueError, match="NaN"):
        bad = poses_at(t)
        bad[3, 0, 3] = np.nan
        hecal.pair_streams(t, bad, t, poses_at(t))


def rot_err(T1, T2):
    R = np.swapaxes(T1[:, :3, :3], -1, -2) @ T2[:, :3, :3]
    return Rotation.from_matrix(R).magnitude()


def make_streams(offset, noise=0.0, seed=0):
    """Hand stream at 50 Hz (robot clock) and camera stream at 30 Hz stamped on a clock that
    lags by ``offset``: the camera sample stamped t_b was taken at t_b + offset (robot clock)."""
    rng = np.random.default_rng(seed)
    X = se3_expm(np.array([0.02, -0.05, 0.1, 0.3, -0.2, 0.5]))[0]
    Z = se3_expm(np.array([1.0, 0.2, -0.3, 0.1, 0.4, -0.2]))[0]
    ta = np.arange(0.0, 20.0, 0.02) + rng.uniform(-0.002, 0.002, 1000)
    tb_true = np.arange(0.5, 19.5, 1 / 30)
    A = poses_at(ta)
    B = np.linalg.inv(Z) @ poses_at(tb_true) @ X  # A X = Z B
    if noise:
        B = B @ se3_expm(noise * rng.normal(size=(len(B), 6)))
    return ta, A, tb_true - offset, B, X, Z


@pytest.mark.parametrize("offset", [0.0, 0.137, -0.251])
def test_time_offset_is_recovered(offset):
    ta, A, tb, B, X, Z = make_streams(offset)
    est = hecal.data.pairing.estimate_time_offset(ta, A, tb, B, search=0.5)
    assert abs(est.offset - offset) < 2e-3, est
    assert est.correlation > 0.99
    # pairing with the estimate gives pairs that satisfy A X = Z B to interpolation accuracy
    p = hecal.pair_streams(ta, A, tb, B, time_offset=est.offset)
    res = rot_err(p.A @ X, Z @ p.B)
    assert np.median(res) < 1e-3
    p0 = hecal.pair_streams(ta, A, tb, B, time_offset=0.0)
    res0 = rot_err(p0.A @ X, Z @ p0.B)
    if offset:
        assert np.median(res0) > 10 * np.median(res)


def test_time_offset_with_noisy_camera():
    ta, A, tb, B, _, _ = make_streams(0.08, noise=2e-3, seed=3)
    est = hecal.data.pairing.estimate_time_offset(ta, A, tb, B, search=0.5)
    assert abs(est.offset - 0.08) < 5e-3, est


def test_time_offset_errors():
    ta, A, tb, B, _, _ = make_streams(0.0)
    with pytest.raises(ValueError, match="cannot estimate the time offset"):
        hecal.data.pairing.estimate_time_offset(ta, A, tb + 100.0, B, search=0.5)
