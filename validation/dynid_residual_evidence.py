"""Panda (Gaz et al.'s real log): held-out torques with and without the high-order neural
residual (dynid.HighOrderResidual, Kosmatopoulos et al. 1995) beside the rigid body.

Splits: (a) the first 70 % of the log's duration identifies, the last 30 % is predicted; (b) the
first full period of the periodic trajectory ([0.5, 13.83) s) identifies, the rest is predicted.
Both held-out sets lie on the same periodic path as the identification data (the log holds one
trajectory): they test new noise and drift, not a new path. Preprocessing: dynid's defaults
with an 8 Hz cutoff and the logged velocity (as validation/dynid_panda.py's "ours"). Figures per
model: relative error ``|tau_pred - tau|_F / |tau|_F`` on the held-out (preprocessed) torques,
the coverage of the 95 % predictive interval ``predict +- 1.96 predict_std`` on them, and the
guard's held-in / blocked cross-validation improvement of the squared error.

Run: ``.venv/bin/python -m validation.dynid_residual_evidence`` (a few minutes on 2 cores).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PERIOD = 2 * np.pi / (0.15 * np.pi)
RAMP = 0.5


def evaluate(dynid, robot, setup, train, test, label, models):
    kw = dict(cutoff=8.0, velocity="logged")
    s_tr, s_te = dynid.preprocess(train, **kw), dynid.preprocess(test, **kw)
    tau = np.asarray(s_te.tau)
    print(f"\n== {label}: identify on {train.duration:.2f} s, predict {test.duration:.2f} s ==")
    print(f"{'model':44s} {'rel err':>8s} {'95% cover':>9s} {'held-in':>8s} {'CV':>8s}  notes")
    for name, residual in models:
        t0 = time.time()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", dynid.ResidualNotHelpfulWarning)
            est = dynid.identify(robot, s_tr, setup=setup, residual=residual)
        pred = np.asarray(est.predict(s_te.q, s_te.qd, s_te.qdd))
        sd = np.asarray(est.predict_std(s_te.q, s_te.qd, s_te.qdd))
        cover = float(np.mean(np.abs(tau - pred) <= 1.959964 * sd))
        rel = dynid.relative_error(pred, tau)
        f = est.residual
        if f is None:
            extra, hi, cv = f"{time.time() - t0:.0f} s", "", ""
        else:
            hi, cv = f"{100 * f.held_in_improvement:7.2f}%", f"{100 * f.cv_improvement:7.2f}%"
            extra = (
                f"lambda {f.ridge:.3g}, dof {f.dof:.0f}, log BF {f.log_bayes_factor:.0f}, "
                f"{'used' if f.helps else 'NOT used (guard)'}, {time.time() - t0:.0f} s"
            )
            if caught:
                extra += " [warned]"
            if not f.helps:  # what the residual would have done
                bypass = f.rigid_beta.shape[0]
                Phi_te = np.asarray(
                    dynid.identification.setup.identification_regressor(
                        setup, s_te.q, s_te.qd, s_te.qdd
                    )
                )
                forced = Phi_te @ np.asarray(f.beta)[:bypass] + np.asarray(
                    f.torque(s_te.q, s_te.qd)
                )
                extra += f"; forced: rel err {100 * dynid.relative_error(forced, tau):.3f}%"
        print(f"{name:44s} {100 * rel:7.3f}% {100 * cover:8.1f}% {hi:>8s} {cv:>8s}  {extra}")


def main() -> int:
    if not DATA.is_dir():
        print(f"shared data {DATA} not found", file=sys.stderr)
        return 1
    import jax

    jax.config.update("jax_enable_x64", True)
    import dynid
    import dynid.identification.setup  # noqa: F401  (identification_regressor for the forced figures)

    robot = dynid.robot_from_urdf(DATA / "robots" / "panda_gaz_nohand.urdf")
    log = dynid.JointLog.from_gaz(DATA / "dynid" / "panda_gaz_trajectory1")
    setup = dynid.identification_setup(robot)
    models = [
        ("rigid body (WLS)", None),
        ("+ HighOrderResidual() evidence", dynid.HighOrderResidual()),
        ("+ HighOrderResidual(prior='gcv')", dynid.HighOrderResidual(prior="gcv")),
        # short blocks (~0.4 s, three times the 8 Hz filter's memory): held-out blocks then lie
        # within the path the other blocks cover, where 5 long blocks each extrapolate
        ("+ HighOrderResidual(n_folds=40)", dynid.HighOrderResidual(n_folds=40)),
        ("+ HighOrderResidual(order=3, n_sigmoids=2)", dynid.HighOrderResidual(3, 2)),
        (
            "+ HighOrderResidual(1 sigmoid, inputs='state')",
            dynid.HighOrderResidual(order=2, n_sigmoids=1, inputs="state"),
        ),
    ]
    train, test = log.split(0.7)
    evaluate(dynid, robot, setup, train, test, "70 / 30 split", models)
    t_end = RAMP + PERIOD
    evaluate(
        dynid, robot, setup, log.between(t_max=t_end), log.between(t_min=t_end),
        "split by whole periods (first period / rest)", models,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
