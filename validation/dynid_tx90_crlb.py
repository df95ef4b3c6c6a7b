"""Simulated TX90 through the controller-log simulator: base-parameter errors against the
Cramer-Rao bound, with and without preprocessing.

Truth: ``dynid.models.tx90()`` with armature, viscous friction and offsets added (Coulomb left at
zero: the simulator's robot uses ``sign(qd)``, the identification a smoothed step). Trajectory: a
random 3-harmonic Fourier series (0.25 Hz fundamental), 20 s logged at a mean 250 Hz.

Bound: with the states known, torque noise ``sigma`` white on every row, the Fisher information
of the base parameters is ``Phi^T Phi / sigma^2`` (``Phi`` the base regressor at the true states
of the raw rows), so ``C_crlb = sigma^2 (Phi^T Phi)^-1``; it bounds every unbiased estimator from
the log (noisy positions only add information loss). Reported per impairment: the normalised
error ``e^T C_crlb^-1 e / P`` averaged over trials (1 = efficient; the excess is the price of the
impairment), and the median over parameters of ``RMS error / sqrt(C_crlb_ii)``, for WLS on
``dynid.preprocess(log)`` and for "raw": finite differences of the logged rows as they come
(np.gradient over the irregular, repeated time stamps, no filtering).

Run: ``.venv/bin/python -m validation.dynid_tx90_crlb [n_trials]``.
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import dynid
    from dynid.identification.setup import identification_regressor

    argv = sys.argv[1:] if argv is None else argv
    n_trials = int(argv[0]) if argv else 8
    robot = dynid.models.tx90()
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    p[10 * n :: 4] = 0.3  # armature
    p[10 * n + 1 :: 4] = 1.5  # viscous
    p[10 * n + 3 :: 4] = 0.2  # offset
    robot = robot.with_parameters(p)
    setup = dynid.identification_setup(robot, friction="viscous")
    rb = np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])
    truth = np.concatenate(
        [np.asarray(setup.K_rb) @ p[rb], p[10 * n :].reshape(n, 4)[:, [1, 3]].ravel()]
    )
    rng = np.random.default_rng(0)
    traj = dynid.FourierTrajectory(
        0.5 * rng.normal(size=(n, 3)), 0.5 * rng.normal(size=(n, 3)), np.zeros(n), 0.5 * np.pi
    )
    sigma = 0.5
    base = dict(duration=20.0, rate=250.0, noise_tau=sigma)
    cases = {
        "noise only": {},
        "+ jitter 1 ms": dict(jitter=1e-3),
        "+ torque delay 4 ms": dict(torque_delay=4e-3),
        "+ repeats 10 %": dict(repeat_prob=0.1),
        "+ quantisation": dict(quantization_q=1e-5, quantization_tau=0.05),
        "+ position noise 1e-4 rad": dict(noise_q=1e-4),
        "all of these": dict(jitter=1e-3, torque_delay=4e-3, repeat_prob=0.1,
                             quantization_q=1e-5, quantization_tau=0.05, noise_q=1e-4),
    }  # fmt: skip
    print(f"TX90, {len(truth)} base parameters, {n_trials} trials per case, sigma_tau = {sigma}")
    print(
        f"{'case':28s} {'prep e^TC^-1e/P':>16s} {'prep med ratio':>15s} "
        f"{'raw e^TC^-1e/P':>15s} {'raw med ratio':>14s}"
    )
    for name, kw in cases.items():
        errs = {"prep": [], "raw": []}
        crlb = None
        for k in range(n_trials):
            log = dynid.simulate_controller_log(
                robot, traj, key=jax.random.PRNGKey(k), **base, **kw
            )
            if crlb is None:
                t = np.asarray(log.t)
                qt, qdt, qddt = (np.asarray(x) for x in traj.sample(t))
                Phi = identification_regressor(setup, qt, qdt, qddt)
                A = np.asarray(Phi).reshape(-1, len(truth))
                crlb = sigma**2 * np.linalg.inv(A.T @ A)
            s = dynid.preprocess(log, cutoff=10.0)
            est = dynid.identify(robot, s, method="wls", setup=setup)
            errs["prep"].append(np.asarray(est.parameters) - truth)
            t = np.asarray(log.t)
            q = np.asarray(log.q)
            with np.errstate(all="ignore"):
                qd = np.gradient(q, t, axis=0)
                qdd = np.gradient(qd, t, axis=0)
            ok = np.all(np.isfinite(qd) & np.isfinite(qdd), axis=1)
            raw = SimpleNamespace(q=q[ok], qd=qd[ok], qdd=qdd[ok], tau=np.asarray(log.tau)[ok])
            try:
                est_r = dynid.identify(robot, raw, method="wls", setup=setup)
                errs["raw"].append(np.asarray(est_r.parameters) - truth)
            except ValueError as e:  # e.g. unexcited after dropping rows
                print(f"  raw fit refused: {e}")
        ci = np.linalg.inv(crlb)
        sd = np.sqrt(np.diag(crlb))
        out = []
        for key in ("prep", "raw"):
            E = np.asarray(errs[key])
            if E.size == 0:
                out += [np.nan, np.nan]
                continue
            d2 = np.einsum("ti,ij,tj->t", E, ci, E).mean() / len(truth)
            ratio = np.median(np.sqrt((E**2).mean(0)) / sd)
            out += [d2, ratio]
        print(f"{name:28s} {out[0]:16.3g} {out[1]:15.3g} {out[2]:15.3g} {out[3]:14.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
