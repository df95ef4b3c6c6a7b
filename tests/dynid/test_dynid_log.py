"""JointLog validation and I/O; the controller-log simulator: each effect, and vmap over keys and
parameters. The simulator's core is checked against closed-form toy motion and torque functions
(independent of the robot code); one test runs it with the shipped TX90 model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dynid
from dynid.data.log import JointLog, SamplingModel, simulate_controller_arrays

N = 4000
RATE = 500.0
W = 2 * np.pi * 0.7  # toy motion frequency (rad/s)


def motion(t):
    """Toy 2-joint motion, q = (sin(w t), cos(2 w t) / 2), and its derivatives."""
    q = jnp.stack([jnp.sin(W * t), 0.5 * jnp.cos(2 * W * t)], -1)
    qd = jnp.stack([W * jnp.cos(W * t), -W * jnp.sin(2 * W * t)], -1)
    qdd = jnp.stack([-(W**2) * jnp.sin(W * t), -2 * W**2 * jnp.cos(2 * W * t)], -1)
    return q, qd, qdd


def torque(q, qd, qdd):
    return 2.0 * qdd + 9.81 * jnp.sin(q) + 0.3 * qd


_sim = jax.jit(
    lambda key, model: simulate_controller_arrays(key, model, motion, torque, N),
)


def sim(**kw):
    model = SamplingModel(**{"rate": RATE, **kw})
    model = SamplingModel(*(jnp.asarray(x, jnp.float64) for x in model))
    return _sim(jax.random.PRNGKey(3), model)


# --- JointLog ------------------------------------------------------------------------------


def test_jointlog_validation():
    t = np.linspace(0, 1, 11)
    q = np.zeros((11, 3))
    JointLog(t, q, q)  # fine
    with pytest.raises(ValueError, match="decrease"):
        JointLog(t[::-1], q, q)
    with pytest.raises(ValueError, match="NaN"):
        bad = q.copy()
        bad[4, 1] = np.nan
        JointLog(t, bad, q)
    with pytest.raises(ValueError, match="joint-count"):
        JointLog(t, q, np.zeros((11, 2)))
    with pytest.raises(ValueError, match="rows like t"):
        JointLog(t[:-1], q, q)
    with pytest.raises(ValueError, match="1-D"):
        JointLog(t[:, None], q, q)


def test_csv_round_trip_and_errors(tmp_path):
    t, q, tau, _ = sim(jitter=2e-4)
    rng = np.random.default_rng(0)
    qd = rng.normal(size=q.shape)
    log = JointLog(t, q, tau, qd)
    path = tmp_path / "log.csv"
    log.to_csv(path)
    back = JointLog.from_csv(path)
    for a, b in [(log.t, back.t), (log.q, back.q), (log.tau, back.tau), (log.qd, back.qd)]:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    text = path.read_text().splitlines()
    assert text[0] == "t,q1,q2,tau1,tau2,qd1,qd2"
    (tmp_path / "bad.csv").write_text("t,q1,q2,tau1\n0,1,2,3\n")
    with pytest.raises(ValueError, match="missing"):
        JointLog.from_csv(tmp_path / "bad.csv")


def test_from_gaz_and_split(shared_data):
    log = JointLog.from_gaz(shared_data / "dynid" / "panda_gaz_trajectory1")
    assert log.q.shape == (20544, 7) and log.tau.shape == (20544, 7) and log.qd.shape == (20544, 7)
    first, rest = log.split(0.7)
    assert len(first) + len(rest) == len(log)
    assert float(first.t[-1]) < 0.7 * 20.9991 <= float(rest.t[0])


# --- simulator: each effect does what it says ------------------------------------------------


def test_no_impairment_is_exact():
    t, q, tau, info = sim()
    np.testing.assert_allclose(np.diff(t), 1 / RATE, rtol=1e-9)
    qt, qdt, qddt = motion(t)
    np.testing.assert_allclose(q, qt, atol=1e-12)
    np.testing.assert_allclose(tau, torque(qt, qdt, qddt), atol=1e-10)


def test_jitter_intervals():
    jit = 3e-4
    t, *_ = sim(jitter=jit)
    dt = np.diff(np.asarray(t))
    assert dt.min() > 0
    # log-normal intervals, mean 1/rate and std jitter (N = 4000: 5 % on the std, 1 % on the mean)
    assert abs(dt.mean() * RATE - 1) < 0.01
    assert abs(dt.std() / jit - 1) < 0.06


def test_latency_and_torque_delay():
    lat, delay = 0.012, 0.004
    t, q, tau, info = sim(latency=lat, torque_delay=delay)
    np.testing.assert_allclose(q, motion(t - lat)[0], atol=1e-12)
    np.testing.assert_allclose(tau, torque(*motion(t - lat + delay)), atol=1e-10)
    np.testing.assert_allclose(info["t_tau"] - info["t_q"], delay, atol=1e-12)
    # torque jitter: random extra offsets with the stated spread
    _, _, _, info = sim(torque_jitter=1e-3)
    off = np.asarray(info["t_tau"] - info["t_q"])
    assert abs(off.std() / 1e-3 - 1) < 0.06 and abs(off.mean()) < 1e-4


def test_repeated_rows():
    p = 0.1
    t, q, tau, info = sim(repeat_prob=p)
    fresh = np.asarray(info["fresh"])
    stale = ~fresh
    # binomial: mean p N = 400, sd ~19
    assert abs(stale.sum() - p * N) < 4 * np.sqrt(N * p * (1 - p))
    qn, taun = np.asarray(q), np.asarray(tau)
    assert np.all(qn[1:][stale[1:]] == qn[:-1][stale[1:]])
    assert np.all(taun[1:][stale[1:]] == taun[:-1][stale[1:]])
    assert not np.any(np.all(qn[1:][fresh[1:]] == qn[:-1][fresh[1:]], axis=1))
    # the time stamps of repeated rows still advance
    assert np.all(np.diff(np.asarray(t)) > 0)


def test_quantization_and_noise():
    t, q, tau, _ = sim(quantization_q=1e-3, quantization_tau=0.05)
    np.testing.assert_allclose(np.asarray(q) / 1e-3, np.round(np.asarray(q) / 1e-3), atol=1e-6)
    np.testing.assert_allclose(np.asarray(tau) / 0.05, np.round(np.asarray(tau) / 0.05), atol=1e-6)
    qt = motion(t)[0]
    assert np.abs(np.asarray(q - qt)).max() <= 0.5e-3 + 1e-12
    t, q, tau, _ = sim(noise_q=2e-3, noise_tau=0.5)
    qt, qdt, qddt = motion(t)
    assert abs(np.std(np.asarray(q - qt)) / 2e-3 - 1) < 0.05
    assert abs(np.std(np.asarray(tau - torque(qt, qdt, qddt))) / 0.5 - 1) < 0.05


def test_vmap_over_keys_and_parameters():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    model = SamplingModel(*(jnp.asarray(x, jnp.float64) for x in SamplingModel(rate=RATE)))
    noise = jnp.array([0.0, 1e-3, 2e-3])
    batched = model._replace(noise_q=noise, jitter=jnp.full(3, 1e-4))

    @jax.jit
    def run(k, m):
        return simulate_controller_arrays(k, m, motion, torque, 256)

    axes = SamplingModel(*([None] * 10))._replace(noise_q=0, jitter=0)
    t, q, tau, _ = jax.vmap(run, in_axes=(0, axes))(keys, batched)
    assert t.shape == (3, 256) and q.shape == (3, 256, 2)
    # each batch member equals the single call with its own key and parameters
    for i in range(3):
        ti, qi, _, _ = run(keys[i], batched._replace(noise_q=noise[i], jitter=batched.jitter[i]))
        np.testing.assert_allclose(t[i], ti, atol=1e-12)
        np.testing.assert_allclose(q[i], qi, atol=1e-12)
    assert float(jnp.std(q[0] - motion(t[0])[0])) < 1e-12
    assert abs(float(jnp.std(q[2] - motion(t[2])[0])) / 2e-3 - 1) < 0.15
    # different keys give different time stamps
    assert not np.allclose(t[1], t[2])


def test_simulate_controller_log_tx90():
    robot = dynid.models.tx90()
    traj = dynid.FourierTrajectory(
        0.2 * jnp.ones((6, 3)), -0.1 * jnp.ones((6, 3)), jnp.zeros(6), 2 * jnp.pi / 5
    )
    log = dynid.simulate_controller_log(robot, traj, duration=2.0, rate=100.0, torque_delay=0.01)
    assert isinstance(log, dynid.JointLog) and log.q.shape == (200, 6)
    q, qd, qdd = traj.sample(log.t + 0.01)
    np.testing.assert_allclose(log.tau, robot.inverse_dynamics(q, qd, qdd), atol=1e-9)
    with pytest.raises(ValueError, match="repeat_prob"):
        dynid.simulate_controller_log(robot, traj, repeat_prob=1.0)
    short = dynid.FourierTrajectory(jnp.ones((5, 3)), jnp.ones((5, 3)), jnp.zeros(5), 1.0)
    with pytest.raises(ValueError, match="5 joints"):
        dynid.simulate_controller_log(robot, short)
