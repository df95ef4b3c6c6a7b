"""Effect of each sampling impairment of an industrial controller's log on the data used for
identification, with and without preprocessing, on the simulated Staubli TX90.

A designed excitation (``dynid.optimize_excitation``, 5 harmonics, 10 s period) runs for two
periods; ``dynid.data.log.simulate_controller_arrays`` (vmapped over random keys) produces the
controller's log with one impairment at a time, then all together. Each log is turned into
samples two ways:

* **raw**: the rows as logged, velocities and accelerations by second-order finite differences on
  the logged (irregular) time stamps (``numpy.gradient``), torques as logged;
* **preprocessed**: ``dynid.preprocess(log)`` with its defaults (stale rows dropped, cubic
  resampling, 10 Hz zero-phase Butterworth on positions and torques, central differences,
  decimation), and, where the torque is delayed, once with the delay known (``torque_delay=``)
  and once with it estimated from the log (``dynid.estimate_torque_delay``, base regressor).

Errors, relative RMS over all samples and joints, against the truth at the instant the sample's
positions refer to (``t - latency``: a common shift of positions and torques is harmless to
identification and cannot be seen in the data, so it is taken out):

* ``qd``, ``qdd``: velocity and acceleration errors;
* ``tau``: torque in the sample versus the true torque at that instant;
* ``eq``: equation error ``tau - ID(q, qd, qdd)`` with the true parameters (what least squares
  sees as noise);
* ``pred``: a least-squares fit of the 36 base parameters on these samples, predicting the
  noise-free torques of the true trajectory (``W_base p_hat`` vs ``tau_true``).

Run: ``.venv/bin/python -m validation.dynid_sampling [--trials 8] [--quick]``
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import dynid
from dynid.data.log import JointLog, SamplingModel, simulate_controller_arrays

RATE = 250.0  # Hz, the controller's query loop
DURATION = 20.0  # s, two periods
PERIOD = 10.0

# One impairment at a time at a plausible level for an asynchronously queried controller, then
# all of them together.
SETTINGS = [
    ("none", {}),
    ("jitter 1 ms", dict(jitter=1e-3)),
    ("jitter 3 ms", dict(jitter=3e-3)),
    ("latency 10 ms", dict(latency=1e-2)),
    ("torque delay 4 ms", dict(torque_delay=4e-3)),
    ("torque jitter 2 ms", dict(torque_jitter=2e-3)),
    ("repeats 10 %", dict(repeat_prob=0.1)),
    ("repeats 30 %", dict(repeat_prob=0.3)),
    ("quant q 1e-5 rad", dict(quantization_q=1e-5)),
    ("quant tau 0.1 N m", dict(quantization_tau=0.1)),
    ("noise q 2e-5 rad", dict(noise_q=2e-5)),
    ("noise tau 1 N m", dict(noise_tau=1.0)),
    (
        "all",
        dict(
            jitter=1e-3,
            latency=1e-2,
            torque_delay=4e-3,
            torque_jitter=1e-3,
            repeat_prob=0.1,
            quantization_q=1e-5,
            quantization_tau=0.1,
            noise_q=2e-5,
            noise_tau=1.0,
        ),
    ),  # fmt: skip
]


def rel(a, b):
    return float(
        np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2) / np.mean(np.asarray(b) ** 2))
    )


def padded(fn, bucket=4096):
    """Call a batched robot function on arrays padded to a multiple of ``bucket`` rows (so a
    handful of compilations serve every sample count)."""

    def call(*xs):
        n = xs[0].shape[0]
        m = -(-n // bucket) * bucket
        pad = [np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], m - n, 0)]) for x in xs]
        return np.asarray(fn(*pad))[:n]

    return call


def design(robot, base, quick):
    t0 = time.perf_counter()
    res = dynid.optimize_excitation(
        robot, n_harmonics=5, omega_f=2 * np.pi / PERIOD, n_samples=100,
        steps=30 if quick else 150, seed=0, base=base,
    )  # fmt: skip
    print(
        f"excitation: cond {res.condition_start:.1f} (random start) -> {res.condition_optimum:.1f}"
        f", within limits: {res.within_limits} ({time.perf_counter() - t0:.0f} s)"
    )
    return res.trajectory


def evaluate(samples, traj, latency, ID, Wb, p_base, tau_test, W_test):
    # (The low-pass of preprocessing has gain 1 - O(1e-9) at the trajectory's harmonics,
    # <= 0.5 Hz, so the truth needs no filtering to be compared with filtered samples.)
    t, q, qd, qdd, tau = samples
    q_t, qd_t, qdd_t = (np.asarray(x) for x in traj.sample(jnp.asarray(t) - latency))
    tau_t = ID(q_t, qd_t, qdd_t)
    model = ID(q, qd, qdd)
    W = Wb(q, qd, qdd).reshape(-1, p_base.shape[0])
    p_hat = np.linalg.lstsq(W, np.asarray(tau).reshape(-1), rcond=None)[0]
    return {
        "qd": rel(qd, qd_t),
        "qdd": rel(qdd, qdd_t),
        "tau": rel(tau, tau_t),
        "eq": float(np.sqrt(np.mean((np.asarray(tau) - model) ** 2) / np.mean(tau_t**2))),
        "pred": rel(W_test @ p_hat, tau_test),
    }


def raw_samples(log):
    t = np.asarray(log.t)
    q = np.asarray(log.q)
    qd = np.gradient(q, t, axis=0, edge_order=2)
    qdd = np.gradient(qd, t, axis=0, edge_order=2)
    return t, q, qd, qdd, np.asarray(log.tau)


def main(argv=None):
    # JAX options here, not at import; the platform comes from JAX_PLATFORMS
    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8, help="Monte Carlo logs per setting")
    ap.add_argument("--quick", action="store_true", help="fewer trials and design steps")
    args = ap.parse_args(argv)
    trials = 2 if args.quick else args.trials

    robot = dynid.models.tx90()
    base = dynid.base_parameters(robot)
    p_base = np.asarray(base.values)
    traj = design(robot, base, args.quick)
    ID = padded(robot.inverse_dynamics)
    Wb = padded(base.regressor)
    t_test = np.arange(0.0, PERIOD, 0.01)
    q_test = [np.asarray(x) for x in traj.sample(jnp.asarray(t_test))]
    tau_test = ID(*q_test).reshape(-1)
    W_test = Wb(*q_test).reshape(-1, base.count)
    n_rows = int(DURATION * RATE)

    @jax.jit
    def simulate(keys, model):
        return jax.vmap(
            lambda k: simulate_controller_arrays(
                k, model, traj.sample, robot.inverse_dynamics, n_rows
            )[:3]
        )(keys)

    cols = ("qd", "qdd", "tau", "eq", "pred")
    header = f"{'setting':<20} {'processing':<14}" + "".join(f"{c:>10}" for c in cols)
    print(
        f"\nTX90, {DURATION:.0f} s at {RATE:.0f} Hz, {trials} logs per setting; relative RMS "
        "errors (mean over logs)\n"
    )
    print(header)
    print("-" * len(header))
    t_start = time.perf_counter()
    for name, kw in SETTINGS:
        model = SamplingModel(*(jnp.asarray(x, jnp.float64) for x in SamplingModel(RATE, **kw)))
        keys = jax.random.split(jax.random.PRNGKey(len(name)), trials)
        T, Q, TAU = (np.asarray(x) for x in simulate(keys, model))
        latency = float(model.latency)
        delay = float(model.torque_delay)
        rows = {"raw": [], "preprocessed": [], "pre + delay": [], "pre + est.": []}
        estimates = []
        for i in range(trials):
            log = JointLog(T[i], Q[i], TAU[i])
            rows["raw"].append(
                evaluate(raw_samples(log), traj, latency, ID, Wb, p_base, tau_test, W_test)
            )
            runs = [("preprocessed", 0.0)]
            if delay != 0.0:
                # the delay known, and estimated from the log itself
                estimates.append(dynid.estimate_torque_delay(log, base))
                runs += [("pre + delay", delay), ("pre + est.", estimates[-1])]
            for label, d in runs:
                s = dynid.preprocess(log, torque_delay=d)
                samples = tuple(np.asarray(x) for x in (s.t, s.q, s.qd, s.qdd, s.tau))
                rows[label].append(
                    evaluate(samples, traj, latency, ID, Wb, p_base, tau_test, W_test)
                )
        if estimates:
            e = (np.asarray(estimates) - delay) * 1e3
            print(f"{'':<20} estimated delay error: mean {e.mean():+.2f} ms, sd {e.std():.2f} ms")
        for label, results in rows.items():
            if not results:
                continue
            mean = {c: np.mean([r[c] for r in results]) for c in cols}
            print(f"{name:<20} {label:<14}" + "".join(f"{mean[c]:>10.2e}" for c in cols))
    print(f"\n({time.perf_counter() - t_start:.0f} s for the sweep)")


if __name__ == "__main__":
    main()
