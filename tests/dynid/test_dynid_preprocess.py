"""Preprocessing of joint logs: stale repeated rows removed; on a simulated controller log of a
known Fourier trajectory the recovered velocities and accelerations match the analytic ones; the
filter is zero-phase; a known torque delay is compensated; the Panda log goes through with the
expected sample count; bad logs are refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

import dynid
from dynid.data.log import JointLog, SamplingModel, simulate_controller_arrays
from dynid.data.samples import find_repeated_rows, lowpass

RATE, N = 500.0, 5000  # 10 s of log
_rng = np.random.default_rng(0)
TRAJ = dynid.FourierTrajectory(
    _rng.uniform(-0.3, 0.3, (3, 5)), _rng.uniform(-0.3, 0.3, (3, 5)), np.zeros(3), 2 * np.pi / 10
)


def torque(q, qd, qdd):
    return 2.0 * qdd + 9.81 * jnp.sin(q) + 0.3 * qd


@jax.jit
def _sim(key, model):
    return simulate_controller_arrays(key, model, TRAJ.sample, torque, N)


def simulated(**kw):
    model = SamplingModel(*(jnp.asarray(x, jnp.float64) for x in SamplingModel(RATE, **kw)))
    t, q, tau, info = _sim(jax.random.PRNGKey(1), model)
    return JointLog(t, q, tau), info


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(np.mean((a - b) ** 2) / np.mean(b**2)))


def test_repeated_rows_removed():
    log, info = simulated(repeat_prob=0.1)
    stale = ~np.asarray(info["fresh"])
    np.testing.assert_array_equal(find_repeated_rows(np.asarray(log.q)), stale)
    s = dynid.preprocess(log)
    assert s.n_repeated_q == s.n_repeated_tau == stale.sum() > 400
    # the stale rows would otherwise show as steps: with them removed, the result equals the
    # one from the log of fresh rows only
    fresh = ~stale
    s_fresh = dynid.preprocess(JointLog(log.t[fresh], log.q[fresh], log.tau[fresh]))
    np.testing.assert_allclose(s.qdd, s_fresh.qdd, atol=1e-9)


def test_derivatives_match_analytic_noise_free():
    """Jittered, stale-row, quantised (1e-6 rad) log: qd and qdd within 1e-4 and 1e-3 relative."""
    log, _ = simulated(jitter=5e-4, repeat_prob=0.05, quantization_q=1e-6)
    s = dynid.preprocess(log)
    q, qd, qdd = TRAJ.sample(s.t)
    assert rel(s.q, q) < 1e-5
    assert rel(s.qd, qd) < 1e-4
    assert rel(s.qdd, qdd) < 1e-3
    assert rel(s.tau, torque(q, qd, qdd)) < 1e-5


def test_derivatives_match_analytic_noisy():
    """With 1e-4 rad position noise the errors are set by the noise through the 10 Hz filter:
    white noise of std sigma at rate fs leaves sigma_qd ~ sigma (2 pi fc)^1.5 / sqrt(3 pi fs)
    after an ideal low-pass at fc (about 7e-3 rad/s here); we allow 2x that, and 10 % on qdd."""
    log, _ = simulated(jitter=5e-4, noise_q=1e-4, noise_tau=0.1, quantization_tau=0.01)
    s = dynid.preprocess(log)
    q, qd, qdd = TRAJ.sample(s.t)
    fc, sigma = 10.0, 1e-4
    sigma_qd = sigma * (2 * np.pi * fc) ** 1.5 / np.sqrt(3 * np.pi * RATE)
    err_qd = np.sqrt(np.mean((np.asarray(s.qd) - np.asarray(qd)) ** 2))
    assert err_qd < 2 * sigma_qd
    assert rel(s.qdd, qdd) < 0.1
    # torque noise 0.1 N m is filtered too: the residual is well below the raw noise
    assert np.sqrt(np.mean((np.asarray(s.tau) - np.asarray(torque(q, qd, qdd))) ** 2)) < 0.05


def test_torque_delay_compensated():
    delay = 0.004
    log, _ = simulated(torque_delay=delay)
    for compensate, bound in ((0.0, None), (delay, 1e-5), (-delay, None)):
        s = dynid.preprocess(log, torque_delay=compensate)
        err = rel(s.tau, torque(*TRAJ.sample(s.t)))
        if bound is None:  # uncompensated, or compensated the wrong way
            assert err > 3e-3
        else:
            assert err < bound


def test_filter_is_zero_phase():
    rate, f = 1000.0, 2.0
    t = np.arange(4000) / rate
    x = np.sin(2 * np.pi * f * t)
    y = lowpass(x, cutoff=10.0, rate=rate)
    # a sinusoid below the cutoff comes through with no lag: fit amplitude and phase
    A = np.stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)], 1)
    c, s = np.linalg.lstsq(A, y, rcond=None)[0]
    assert abs(np.arctan2(s, c)) < 1e-6
    assert abs(np.hypot(c, s) - 1) < 1e-3  # |H(2 Hz)|^2 of a 4th-order 10 Hz Butterworth
    # the same filter run causally lags (control: the check can fail)
    causal = scipy.signal.sosfilt(scipy.signal.butter(4, 10.0, fs=rate, output="sos"), x)
    c2, s2 = np.linalg.lstsq(A[1000:], causal[1000:], rcond=None)[0]
    assert abs(np.arctan2(s2, c2)) > 0.1


def test_panda_log(shared_data):
    log = JointLog.from_gaz(shared_data / "dynid" / "panda_gaz_trajectory1")
    s = dynid.preprocess(log, n_joints=7)
    # 1 kHz grid (median interval 1 ms) over the 21.0 s log, 0.1 s trimmed at each end,
    # decimated by 10 to 100 Hz: (20.999 - 0.2) s * 100 Hz + 1 = 2080 samples
    assert s.rate == 100.0 and len(s) == 2080
    # the stale rows, counted here by a plain loop over the raw log: a row equal on every
    # column to the one before, unless its run of equal rows lasts longer than half the
    # largest admissible gap (1 / (2 cutoff): a signal at rest, not a stale read)
    hold = 0.5 / s.cutoff
    t = np.asarray(log.t)

    def stale(x):
        x, count, k = np.asarray(x), 0, 1
        while k < len(x):
            if np.array_equal(x[k], x[k - 1]):
                start, end = k - 1, k
                while end + 1 < len(x) and np.array_equal(x[end + 1], x[start]):
                    end += 1
                count += 0 if t[end] - t[start] > hold else end - start
                k = end + 1
            else:
                k += 1
        return count

    assert s.n_repeated_q == stale(log.q) > 0 and s.n_repeated_tau == stale(log.tau) > 0
    assert np.all(np.isfinite(np.asarray(s.qdd)))
    np.testing.assert_allclose(np.diff(np.asarray(s.t)), 0.01, atol=1e-9)
    # the logged velocity (filtered the same way) agrees with our differentiated positions to
    # 1 %, most of it a ~5 ms lag of the robot's own velocity signal
    v = dynid.preprocess(log, velocity="logged")
    assert rel(s.qd, v.qd) < 0.015


def test_bad_logs_refused():
    t = np.linspace(0, 1, 200)
    q = np.stack([np.sin(t), np.cos(t)], 1)
    log = JointLog(t, q, q)
    with pytest.raises(ValueError, match="joints"):
        dynid.preprocess(log, n_joints=6)
    t2 = t.copy()
    t2[50] = t2[49]  # duplicate time stamp, different values
    with pytest.raises(ValueError, match="same time stamp"):
        dynid.preprocess(JointLog(t2, q, q))
    gap = np.concatenate([t[:100], t[100:] + 1.0])
    with pytest.raises(ValueError, match="gap"):
        dynid.preprocess(JointLog(gap, q, q))
    with pytest.raises(ValueError, match="decrease"):
        JointLog(t[::-1], q, q)
    with pytest.raises(ValueError, match="aliasing"):
        dynid.preprocess(log, decimate=20)
    with pytest.raises(TypeError, match="JointLog"):
        dynid.preprocess({"t": t})


def test_plateau_is_not_a_stale_read():
    """A robot at rest logs identical rows for a long time: those are kept (a plateau), not
    dropped as stale reads, so the log is accepted and the rest reads as zero velocity."""
    t = np.arange(0, 4.0, 1 / RATE)
    move = np.clip(t - 1.0, 0, None)
    q = np.stack([0.3 * move**3 / (1 + move**2), -0.2 * move**2 / (1 + move)], 1)
    q[t < 1.0] = 0.0
    s = dynid.preprocess(JointLog(t, q, 2 * q))
    assert s.n_repeated_q == 0
    rest = np.asarray(s.t) < 0.6  # the zero-phase filter reaches ~0.2 s ahead of the start
    assert np.abs(np.asarray(s.qd)[rest]).max() < 1e-6


def test_torque_delay_estimated_tx90():
    """The delay of the torque reads is found from the data by the least-squares residual of
    the base regressor: exactly on a clean 10 s TX90 log, within 1 ms on a noisy one (the
    spread over seeds is about 0.35 ms rms at 0.5 N m torque noise)."""
    from dynid.data.samples import estimate_torque_delay

    robot = dynid.models.tx90()
    rng = np.random.default_rng(0)
    traj = dynid.FourierTrajectory(
        rng.uniform(-0.15, 0.15, (6, 5)), rng.uniform(-0.15, 0.15, (6, 5)), np.zeros(6), 0.2 * np.pi
    )
    kw = dict(duration=10.0, rate=250.0, torque_delay=0.006, jitter=1e-3, repeat_prob=0.1)
    clean = dynid.simulate_controller_log(robot, traj, **kw)
    assert abs(estimate_torque_delay(clean, robot) - 0.006) < 1e-5
    noisy = dynid.simulate_controller_log(
        robot, traj, noise_tau=0.5, noise_q=2e-5, quantization_tau=0.01, **kw
    )
    assert abs(estimate_torque_delay(noisy, robot) - 0.006) < 1e-3
