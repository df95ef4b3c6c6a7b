"""Panda (Gaz et al.'s real log): held-out torque prediction of our identifications and of Gaz
et al.'s published parameters.

Splits: (a) the first 70 % of the log's duration for identification, the last 30 % for
prediction; (b) by whole periods: the trajectory is periodic with fundamental 0.15 pi rad/s
(period 13.33 s) after a 0.5 s ramp, so the first full period [0.5, 13.83) s identifies and the
rest of the log is predicted. Figures: per-joint RMSE (N m) and relative error
``|tau_pred - tau|_F / |tau|_F`` against the measured torque after 10 Hz zero-phase filtering
(Gaz et al.'s convention), also against the raw (spline-resampled, unfiltered)
torque. Rows: "plain LS" (dynid.preprocess defaults, OLS), ours (8 Hz, logged velocity) with
OLS, WLS and physical, Gaz (URDF inertials + their sigmoid friction), and "all defaults":
``dynid.identify(robot, raw_log)`` of the identification part, whose cutoff, Coulomb smoothing
and friction model are chosen by blocked cross-validation on that part alone
(:mod:`dynid.identification.selection`; the choice and the best candidates' cross-validated scores
printed), the held-out log preprocessed with the chosen cutoff (``selection.preprocess``).

Run: ``.venv/bin/python -m validation.dynid_panda`` (a few minutes on 2 cores).
"""

from __future__ import annotations

import sys
import time

import numpy as np

import dynid
from dynid.model.friction import gaz_friction
from experiments.data import require_data

URDF = "robots/panda_gaz_nohand.urdf"
LOG = "dynid/panda_gaz_trajectory1"
# Gaz et al. RA-L 2019 friction (FrankaEmikaPandaDynModel, get_FrictionTorque.m)
PHI1 = np.array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489])
PHI2 = np.array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])
PHI3 = np.array([0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526])
PERIOD = 2 * np.pi / (0.15 * np.pi)
RAMP = 0.5


def _reference(test, t):
    out = {}
    for name, kw in (("10 Hz", dict(cutoff=10.0)), ("raw", dict(cutoff=10.0, filter_torque=False))):
        ref = dynid.preprocess(test, velocity="logged", **kw)
        tau = np.asarray(ref.tau)
        out[name] = np.stack([np.interp(t, ref.t, tau[:, j]) for j in range(7)], axis=1)
    return out


def evaluate(robot, setup, train, test, label):
    ours = dict(cutoff=8.0, velocity="logged")
    s_tr, s_te = dynid.preprocess(train, **ours), dynid.preprocess(test, **ours)
    # the plain baseline differentiates the logged positions (its least-squares fit: 1.4 %)
    plain_kw = dict(velocity="positions")
    p_tr, p_te = dynid.preprocess(train, **plain_kw), dynid.preprocess(test, **plain_kw)
    ref = _reference(test, np.asarray(s_te.t))
    ref_plain = _reference(test, np.asarray(p_te.t))
    rows = []
    t0 = time.time()
    plain = dynid.identify(robot, p_tr, method="ols", setup=setup)
    rows.append(
        (
            "plain LS (positions differentiated, OLS)",
            plain.predict(p_te.q, p_te.qd, p_te.qdd),
            ref_plain,
            f"cond {plain.condition_number:.1f}",
        )
    )
    for method in ("ols", "wls", "physical"):
        est = dynid.identify(robot, s_tr, method=method, setup=setup, max_steps=100)
        extra = f"cond {est.condition_number:.1f}"
        if method == "physical":
            extra += (
                f", Newton steps {est.n_steps}, gap {est.duality_gap:.2g}, converged "
                f"{est.converged}, {len(est.active_constraints)} active constraints"
            )
        rows.append((f"ours {method}", est.predict(s_te.q, s_te.qd, s_te.qdd), ref, extra))
    tau_gaz = np.asarray(robot.without_friction().inverse_dynamics(s_te.q, s_te.qd, s_te.qdd))
    tau_gaz = tau_gaz + np.asarray(gaz_friction(s_te.qd, PHI1, PHI2, PHI3))
    rows.append(("Gaz et al. published", tau_gaz, ref, ""))
    t_sel = time.time()
    auto = dynid.identify(robot, train)  # every default: chosen on the identification part
    sel = auto.selection
    a_te = sel.preprocess(test)
    rows.append(
        (
            "all defaults (CV choice)",
            auto.predict(a_te.q, a_te.qd, a_te.qdd),
            _reference(test, np.asarray(a_te.t)),
            f"{sel.chosen.label}, {time.time() - t_sel:.0f} s",
        )
    )
    print(
        f"\n== {label}: identify on {train.duration:.2f} s, predict {test.duration:.2f} s "
        f"({time.time() - t0:.0f} s) =="
    )
    print(f"{'':28s} {'rel 10Hz':>9s} {'rel raw':>8s}   RMSE per joint vs 10 Hz (N m)")
    for name, pred, r, extra in rows:
        pred = np.asarray(pred)
        e10 = dynid.relative_error(pred, r["10 Hz"])
        er = dynid.relative_error(pred, r["raw"])
        rm = " ".join(f"{x:6.3f}" for x in dynid.rmse(pred, r["10 Hz"]))
        print(f"{name:28s} {100 * e10:8.3f}% {100 * er:7.3f}%   {rm}   {extra}")
    print(sel.summary(top=8))


def main() -> int:
    data = require_data("validation.dynid_panda", URDF, LOG + "/measured_time.txt")
    if data is None:
        return 1
    import jax

    jax.config.update("jax_enable_x64", True)
    robot = dynid.robot_from_urdf(data / URDF)
    log = dynid.JointLog.from_gaz(data / LOG)
    setup = dynid.identification_setup(robot)
    train, test = log.split(0.7)
    evaluate(robot, setup, train, test, "70 / 30 split")
    t_end = RAMP + PERIOD
    evaluate(
        robot,
        setup,
        log.between(t_max=t_end),
        log.between(t_min=t_end),
        "split by whole periods (first period / rest)",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
