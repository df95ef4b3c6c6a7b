"""Simulated motor-side TX90 logs with the Staubli coupled wrist: identification with the
coupling columns against least squares without them, and drive gains from currents.

Truth: ``dynid.models.tx90(coupled_wrist=True)`` (motor 6 turns with joint 5; ratios, coupling
and motor terms are the stated assumptions of that model) with a 2 kg tool on the flange and
Coulomb friction ``tanh(. / 0.01)`` (the identification's smoothing). Trajectory: a random
3-harmonic Fourier series (0.25 Hz), 40 s sampled at 100 Hz; the log is motor side: motor
angles from an arbitrary zero and motor torques (or currents ``tau_m / g``), converted back with
``dynid.JointLog.from_motor``. First 60 % identifies, last 40 % is held out.

Figures:

1. noise-free: the largest error of the base parameters relative to the largest truth (the
   coupled model must reproduce them to rounding);
2. motor torque noise 0.02 N m (at the motor): held-out RMSE per joint for the coupled model and
   for least squares with the same gears but no coupling (motor k drives joint k alone);
3. currents with a payload change (second run with a 1.5 kg box on the flange), current noise
   0.02 A: drive gains known, and identified (value +- reported std, z-score).

Run: ``.venv/bin/python -m validation.dynid_transmission_evidence``.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

EPS = 0.01
GAINS = np.array([1.2, 1.1, 0.9, 0.5, 0.45, 0.4])  # N m / A at the motor
PAYLOAD = np.array([1.5, 0.0, 0.0, 0.15, 0.0175, 0.0, 0.0175, 0.0, 0.0, 0.0016])
TOOL = np.array([2.0, 0.0, 0.0, 0.24, 0.0309, 0.0, 0.0309, 0.0, 0.0, 0.00333])


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import dynid
    from dynid.identification.setup import identification_setup

    robot = dynid.models.tx90(coupled_wrist=True).with_friction_eps(EPS)
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    p[10 * (n - 1) : 10 * n] = TOOL
    robot = robot.with_parameters(p)
    tx = robot.transmission
    rng = np.random.default_rng(0)
    traj = dynid.FourierTrajectory(
        0.5 * rng.normal(size=(n, 3)), 0.5 * rng.normal(size=(n, 3)), np.zeros(n), 0.5 * np.pi
    )
    t = np.arange(4000) / 100.0
    q, qd, qdd = (np.asarray(x) for x in traj.sample(t))
    tau = np.asarray(robot.inverse_dynamics(q, qd, qdd))
    zero = np.linspace(-3.0, 3.0, n)
    cut = int(0.6 * len(t))

    def motor_log(tau_m):
        log = dynid.JointLog.from_motor(
            t, np.asarray(tx.motor_motion(q)) + zero, tau_m, tx, motor_zero=zero
        )
        return SimpleNamespace(q=np.asarray(log.q), qd=qd, qdd=qdd, tau=np.asarray(log.tau))

    setup = identification_setup(robot, eps=EPS)
    rb = np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])
    truth = np.concatenate(
        [np.asarray(setup.K_rb) @ p[rb], p[10 * n :].reshape(n, 4)[:, 1:].ravel()]
    )
    tau_m = np.asarray(tx.motor_torque(tau))
    s = motor_log(tau_m)
    est = dynid.identify(robot, s, setup=setup)
    err = np.abs(np.asarray(est.base_parameters) - truth).max() / np.abs(truth).max()
    print(
        f"TX90 coupled wrist, {setup.n_base} base parameters ({', '.join(setup.names[-8:-4])}, ...)"
    )
    print(f"1. noise-free motor-side log: max |beta - truth| / max |truth| = {err:.2e}")

    s = motor_log(tau_m + 0.02 * rng.normal(size=tau_m.shape))
    fit = SimpleNamespace(**{k: getattr(s, k)[:cut] for k in ("q", "qd", "qdd", "tau")})
    held = SimpleNamespace(**{k: getattr(s, k)[cut:] for k in ("q", "qd", "qdd", "tau")})
    gears = robot.with_transmission(dynid.Transmission.create(tx.ratios))
    rows = []
    for name, model in (("coupled (dynid.Transmission)", robot), ("gears, no coupling", gears)):
        e = dynid.identify(model, fit)
        rows.append((name, dynid.rmse(e.predict(held.q, held.qd, held.qdd), held.tau)))
    print("2. motor torque noise 0.02 N m, held-out joint RMSE (N m):")
    print(f"   {'model':30s} " + " ".join(f"{'j' + str(j + 1):>8s}" for j in range(n)))
    for name, r in rows:
        print(f"   {name:30s} " + " ".join(f"{x:8.4f}" for x in r))

    p2 = p.copy()
    p2[10 * (n - 1) : 10 * n] += PAYLOAD
    tau2 = np.asarray(robot.with_parameters(p2).inverse_dynamics(q, qd, qdd))
    half = len(t) // 2
    cur = np.concatenate([tau_m[:half], np.asarray(tx.motor_torque(tau2))[half:]]) / GAINS
    cur = cur + 0.02 * rng.normal(size=cur.shape)
    logs = [
        SimpleNamespace(q=q[sl], qd=qd[sl], qdd=qdd[sl], tau=cur[sl])
        for sl in (slice(0, half), slice(half, None))
    ]
    pay = [None, PAYLOAD]
    known = dynid.identify(robot, logs, setup=setup, currents=True, gains=GAINS, payloads=pay)
    ident = dynid.identify(robot, logs, setup=setup, currents=True, payloads=pay)
    e_known = np.abs(np.asarray(known.base_parameters) - truth).max() / np.abs(truth).max()
    e_ident = np.abs(np.asarray(ident.base_parameters) - truth).max() / np.abs(truth).max()
    print("3. currents, payload change (run 2 with 1.5 kg), current noise 0.02 A:")
    print(f"   known gains:      max |beta - truth| / max |truth| = {e_known:.2e}")
    print(f"   identified gains: max |beta - truth| / max |truth| = {e_ident:.2e}")
    g, sd = np.asarray(ident.drive_gains), np.asarray(ident.drive_gains_std)
    for k in range(n):
        print(
            f"   {tx.motor_names[k]}: g = {g[k]:.5f} +- {sd[k]:.5f} N m/A (truth {GAINS[k]}, "
            f"z = {(g[k] - GAINS[k]) / sd[k]:+.2f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
