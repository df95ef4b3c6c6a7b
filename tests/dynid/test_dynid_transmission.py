"""dynid.Transmission: motors behind gears and a coupled wrist (the Staubli TX90's motor 6 turns
with joint 5). The independent truth is the transmission's definition written out in numpy:
joint torques = rigid body (the robot without motors, checked against Pinocchio in
test_dynid_dynamics) + T^T (J T qdd + fv T qd + fc sgn(C qd) + fo), mass matrix + T^T J T; and
noise-free motor-side logs that identification must reproduce to rounding."""

from types import SimpleNamespace

import numpy as np
import pytest

import dynid
from dynid.identification.setup import identification_setup
from dynid.model.transmission import motor_columns

EPS = 0.01  # Coulomb smoothing of the identification model and of the simulated truth (rad/s)
T = 400  # samples


@pytest.fixture(scope="module")
def coupled():
    robot = dynid.models.tx90(coupled_wrist=True).with_friction_eps(EPS)
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    p[10 * n + 3 :: 4] = 0.01 * (np.arange(n) - 2.0)  # motor torque offsets (N m at the motor)
    # a 2 kg tool on the 31 g flange disc: the wrist's inertia then matters against the motors'
    p[50:60] = [2.0, 0.0, 0.0, 0.24, 0.0309, 0.0, 0.0309, 0.0, 0.0, 0.00333]
    return robot.with_parameters(p)


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, (T, n)), rng.normal(size=(T, n)), 2.0 * rng.normal(size=(T, n))


def true_base(setup, p):
    """The base parameters of the full vector ``p``: ``K_rb`` times its inertial and rotor
    entries, then (viscous, Coulomb, offset) per motor."""
    n = setup.robot.n_joints
    rb = np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])
    return np.concatenate(
        [np.asarray(setup.K_rb) @ p[rb], p[10 * n :].reshape(n, 4)[:, 1:].ravel()]
    )


def motor_side_log(robot, seed=0):
    """Joint states and the motor-side log of their torques read back through the transmission
    (motor angles from an arbitrary zero, motor torques)."""
    q, qd, qdd = states(robot.n_joints, seed)
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd))
    tx = robot.transmission
    zero = np.linspace(-3.0, 3.0, robot.n_joints)
    q_m = np.asarray(tx.motor_motion(q)) + zero
    tau_m = np.asarray(tx.motor_torque(tau))
    log = dynid.JointLog.from_motor(np.arange(T) * 1e-2, q_m, tau_m, tx, motor_zero=zero)
    return SimpleNamespace(q=np.asarray(log.q), qd=qd, qdd=qdd, tau=np.asarray(log.tau))


def test_transmission_validates_and_inverts():
    tx = dynid.models.tx90_wrist_transmission()
    T_ = np.asarray(tx.matrix)
    assert T_[5, 4] == T_[5, 5] != 0 and np.count_nonzero(T_ - np.diag(np.diag(T_))) == 1
    x = np.random.default_rng(1).normal(size=(7, 6))
    np.testing.assert_allclose(tx.joint_motion(tx.motor_motion(x)), x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(tx.motor_torque(tx.joint_torque(x)), x, rtol=1e-13, atol=1e-13)
    # power balance: tau^T qd = tau_m^T qd_m
    np.testing.assert_allclose(
        np.sum(np.asarray(tx.joint_torque(x)) * x[::-1], 1),
        np.sum(x * np.asarray(tx.motor_motion(x[::-1])), 1),
        rtol=1e-12,
    )
    with pytest.raises(ValueError, match="unit diagonal"):
        dynid.Transmission.create([2.0, 3.0], [[2.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="non-zero"):
        dynid.Transmission.create([2.0, 0.0])
    with pytest.raises(ValueError, match="6 joints"):
        dynid.models.tx90().with_transmission(dynid.Transmission.create([2.0, 3.0]))


def test_coupled_dynamics_match_the_written_out_transmission(coupled):
    robot = coupled
    q, qd, qdd = states(robot.n_joints, seed=2)
    q, qd, qdd = q[:8], qd[:8], qdd[:8]  # the chunk of base_parameters: compiled once
    tx = robot.transmission
    T_, C = np.asarray(tx.matrix), np.asarray(tx.coupling)
    J, fv, fc, fo = (
        np.asarray(x) for x in (robot.armature, robot.viscous, robot.coulomb, robot.offset)
    )
    rigid = robot.with_transmission(None)  # motors removed, joint terms zero
    tau_m = J * (qdd @ T_.T) + fv * (qd @ T_.T) + fc * np.tanh((qd @ C.T) / EPS) + fo
    expected = np.asarray(rigid.inverse_dynamics(q, qd, qdd)) + tau_m @ T_
    np.testing.assert_allclose(robot.inverse_dynamics(q, qd, qdd), expected, rtol=1e-12, atol=1e-10)
    M = np.asarray(robot.mass_matrix(q)) - np.asarray(rigid.mass_matrix(q))
    np.testing.assert_allclose(M, np.broadcast_to(T_.T @ np.diag(J) @ T_, M.shape), atol=1e-12)
    # the regressor's motor columns: W p = tau, and motor 6's inertia acts on joints 5 and 6
    W = np.asarray(robot.regressor(q, qd, qdd))
    np.testing.assert_allclose(W @ np.asarray(robot.parameters), expected, rtol=1e-12, atol=1e-9)
    k6 = robot.parameter_names.index("motor_6.Ia")
    np.testing.assert_allclose(W[:, :, k6], (qdd @ T_.T)[:, 5:6] * T_[5][None, :], rtol=1e-12)
    # streamed normal equations = the stacked regressor's (the chain fast path is not used)
    ne = dynid.batch.regressor_normal_equations(robot, q, qd, qdd, expected)
    A = W.reshape(-1, W.shape[-1])
    np.testing.assert_allclose(ne.WtW, A.T @ A, rtol=1e-10, atol=1e-8 * np.abs(A.T @ A).max())
    assert np.allclose(robot.forward_dynamics(q, qd, expected), qdd, atol=1e-9)


def test_motor_columns_without_transmission_are_the_joint_columns():
    B = np.random.default_rng(3).normal(size=(5, 4, 3))
    out = np.asarray(motor_columns(B, None)).reshape(5, 4, 4, 3)
    for j in range(4):
        np.testing.assert_array_equal(out[:, j, j], B[:, j])
        assert not np.any(np.delete(out[:, j], j, axis=1))


def test_motor_side_log_converts_back():
    tx = dynid.models.tx90_wrist_transmission()
    rng = np.random.default_rng(4)
    q, tau = rng.normal(size=(20, 6)), rng.normal(size=(20, 6))
    log = dynid.JointLog(np.arange(20.0), q, tau)
    zero = rng.normal(size=6)
    q_m, tau_m = log.to_motor(tx, motor_zero=zero)
    back = dynid.JointLog.from_motor(log.t, q_m, tau_m, tx, motor_zero=zero)
    np.testing.assert_allclose(back.q, q, atol=1e-12)
    np.testing.assert_allclose(back.tau, tau, atol=1e-12)
    with pytest.raises(TypeError, match="motor_zero"):
        dynid.JointLog.from_motor(log.t, q_m, tau_m, tx)  # the zero is never implied
    with pytest.raises(ValueError, match=r"\(T, 6\)"):
        dynid.JointLog.from_motor(log.t, q_m[:, :5], tau_m, tx, motor_zero=zero)


def test_coupled_identification_recovers_the_motors_noise_free(coupled):
    robot = coupled
    setup = identification_setup(robot, eps=EPS)
    s = motor_side_log(robot)
    est = dynid.identify(robot, s, setup=setup)
    p = np.asarray(robot.parameters)
    truth = true_base(setup, p)
    scale = np.abs(truth).max()
    np.testing.assert_allclose(est.parameters, truth, atol=1e-8 * scale)
    assert "motor_6.viscous" in est.names and "motor_6.Ia" in est.names
    assert "motor_6.Ia" in est.summary()
    # the same log, the same gears, without the coupling (motor k drives joint k alone): motor
    # 6's inertia and friction act on joint 5 through the coupling, which this model cannot say
    gears = dynid.Transmission.create(robot.transmission.ratios)
    plain = dynid.identify(robot.with_transmission(gears), s)
    r_plain = dynid.rmse(plain.predict(s.q, s.qd, s.qdd), s.tau)
    r_coupled = dynid.rmse(est.predict(s.q, s.qd, s.qdd), s.tau)
    assert r_coupled.max() < 1e-8 * np.abs(s.tau).max()
    assert r_plain[4] > 1e3 * max(r_coupled[4], 1e-12)


# --- several logs ------------------------------------------------------------------------------


def two_logs(robot, tau_shift=None, noise=(0.0, 0.0), seed=0):
    """The motor-side log cut in two halves (two excitation runs), log 2's joint torques shifted
    by ``tau_shift`` and each log with its own white torque noise (N m)."""
    s = motor_side_log(robot)
    rng = np.random.default_rng(seed)
    h = T // 2
    out = []
    for k, sl in enumerate((slice(0, h), slice(h, T))):
        tau = s.tau[sl] + noise[k] * rng.normal(size=s.tau[sl].shape)
        if k == 1 and tau_shift is not None:
            tau = tau + tau_shift
        out.append(SimpleNamespace(q=s.q[sl], qd=s.qd[sl], qdd=s.qdd[sl], tau=tau))
    return out


def test_several_logs_recover_a_per_log_offset_noise_free(coupled):
    robot = coupled
    setup = identification_setup(robot, eps=EPS)
    n = robot.n_joints
    d_m = np.linspace(0.2, -0.3, n)  # log 2's motor torque offsets moved by this (N m)
    logs = two_logs(robot, tau_shift=np.asarray(robot.transmission.joint_torque(d_m)))
    est = dynid.identify(robot, logs, setup=setup, log_offsets=True)
    p = np.asarray(robot.parameters)
    truth = true_base(setup, p)
    np.testing.assert_allclose(est.base_parameters, truth, atol=1e-8 * np.abs(truth).max())
    fo = p[10 * n + 3 :: 4]
    np.testing.assert_allclose(est.log_offsets, np.stack([fo, fo + d_m]), atol=1e-8)
    assert est.log_offsets.shape == est.log_offsets_std.shape == (2, n)
    # without per-log offsets the shift is unexplained: the fit is no longer exact
    pooled = dynid.identify(robot, logs, setup=setup)
    assert float(np.max(pooled.residual_std)) > 1e-3
    with pytest.raises(ValueError, match="several logs"):
        dynid.identify(robot, logs[0], setup=setup, log_offsets=True)


def test_several_logs_weight_each_log_by_its_own_noise(coupled):
    from scipy import stats

    robot = coupled
    setup = identification_setup(robot, eps=EPS)
    sigma = (0.05, 0.5)  # N m: a quiet and a noisy session
    logs = two_logs(robot, noise=sigma, seed=7)
    est = dynid.identify(robot, logs, setup=setup)
    n = robot.n_joints
    dof = (T // 2) * (1.0 - setup.n_base / (T * n))
    # sigma_hat^2 dof / sigma^2 ~ chi2(dof) per log and joint; 12 checks at 1e-4 each side
    x = np.asarray(est.log_noise_std) ** 2 * dof / np.asarray(sigma)[:, None] ** 2
    lo, hi = stats.chi2.ppf([1e-4, 1 - 1e-4], dof)
    assert np.all((x > lo) & (x < hi)), x / dof
    # the weighted fit's error on the base parameters is consistent with its covariance
    p = np.asarray(robot.parameters)
    truth = true_base(setup, p)
    e = np.asarray(est.base_parameters) - truth
    chi2 = e @ np.linalg.solve(np.asarray(est.base_covariance), e)
    assert chi2 < stats.chi2.ppf(1 - 1e-4, setup.n_base)
    est2 = dynid.Identification.from_json(est.to_json(), robot)
    np.testing.assert_allclose(est2.log_noise_std, est.log_noise_std)


# --- currents and drive gains ------------------------------------------------------------------

GAINS = np.array([1.2, 1.1, 0.9, 0.5, 0.45, 0.4])  # N m / A at the motor
# a 1.5 kg box (8 x 8 x 12 cm) 10 cm along the flange axis, about link 6's frame origin
PAYLOAD = np.array([1.5, 0.0, 0.0, 0.15, 0.0175, 0.0, 0.0175, 0.0, 0.0, 0.0016])


def current_logs(robot, noise=0.0, seed=0):
    """Two runs of motor currents, the second with PAYLOAD on the flange: ``i = tau_m / g``
    (+ white current noise, A)."""
    n = robot.n_joints
    q, qd, qdd = states(n)
    p = np.asarray(robot.parameters).copy()
    p[10 * (n - 1) : 10 * n] += PAYLOAD
    loaded = robot.with_parameters(p)  # same structure: the compiled dynamics are reused
    h = T // 2
    tau = np.concatenate(
        [
            np.asarray(robot.inverse_dynamics(q, qd, qdd))[:h],
            np.asarray(loaded.inverse_dynamics(q, qd, qdd))[h:],
        ]
    )
    cur = np.asarray(robot.transmission.motor_torque(tau)) / GAINS
    cur = cur + noise * np.random.default_rng(seed).normal(size=cur.shape)
    return [
        SimpleNamespace(q=q[sl], qd=qd[sl], qdd=qdd[sl], tau=cur[sl])
        for sl in (slice(0, h), slice(h, T))
    ]


def test_drive_gains_known_or_identified_with_a_payload_noise_free(coupled):
    robot = coupled
    setup = identification_setup(robot, eps=EPS)
    truth = true_base(setup, np.asarray(robot.parameters))
    logs = current_logs(robot)
    pay = [None, PAYLOAD]
    known = dynid.identify(robot, logs, setup=setup, currents=True, gains=GAINS, payloads=pay)
    np.testing.assert_allclose(known.base_parameters, truth, atol=1e-8 * np.abs(truth).max())
    assert np.all(np.asarray(known.drive_gains_std) == 0)
    est = dynid.identify(robot, logs, setup=setup, currents=True, payloads=pay)
    np.testing.assert_allclose(est.drive_gains, GAINS, rtol=1e-8)
    np.testing.assert_allclose(est.base_parameters, truth, atol=1e-8 * np.abs(truth).max())
    with pytest.raises(ValueError, match="known payload"):
        dynid.identify(robot, logs, setup=setup, currents=True)


def test_identified_drive_gains_errors_match_their_reported_std(coupled):
    robot = coupled
    setup = identification_setup(robot, eps=EPS)
    est = dynid.identify(
        robot, current_logs(robot, noise=0.05, seed=3), setup=setup, currents=True,
        payloads=[None, PAYLOAD],
    )  # fmt: skip
    z = (np.asarray(est.drive_gains) - GAINS) / np.asarray(est.drive_gains_std)
    # six standard normal scores: each inside +-4.9 (two-sided 1e-6)
    assert np.all(np.abs(z) < 4.9), z
