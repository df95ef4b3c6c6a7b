"""KUKA LBR Med 7 (a log without time): quasi-static identification of gravity and friction,
held-out torques against KUKA's own model.

Data (``../shared/data``, README section ``dynid/kuka_med7_static``): 1,647 rows of joint
positions ``q`` (rad), measured joint torques ``tau`` (N m) and KUKA's external-torque estimate
``tau_ext``, the measured torque minus KUKA's model of the arm, so that with nothing touching
the robot ``tau_ext`` is that model's error; no time stamps. The robot is
``robots/kuka_med7dock.urdf``, read as it is (a half-expanded xacro: fixed joints after the
flange folded into link 7).

What is fitted (:func:`dynid.identify_static`, :mod:`dynid.identification.quasistatic`): the
gravity base parameters (12 combinations of masses and first moments), per joint a Coulomb
coefficient on the friction state (the sign of the position change between rows; 100 encoder steps
of 6e-8 rad as the motion threshold) and an offset, by Gautier's two-step weighted least squares.
Three models:

* ``static``: exactly that, no Coulomb term at rest;
* ``static + inertia``: plus the nominal URDF model's inertial and Coriolis torque from the rows'
  central differences, times one fitted ``kappa = 1 / dt^2``: the log is slow but not
  quasi-static on the shoulder and elbow, and ``kappa`` estimates the unknown sample interval;
* ``+ friction chosen``: the rule at rest (``"zero"`` or ``"hold"``) and Dahl's pre-sliding
  length (0, 1, 3, 10 mrad) chosen inside each fit by an inner blocked cross-validation on
  that fit's rows alone.

Held-out rows: 5 contiguous blocks of the sequence, each predicted by a fit to the others less
``gap`` rows on either side; the headline gap is the HAC bandwidth of the ``static +
inertia`` residuals (the rows over which they stay correlated), the table is repeated at
smaller gaps. Figures: RMS per joint of ``tau - predicted`` over the held-out rows against the
RMS of ``tau_ext`` on the same rows, then both residuals through the same zero-phase low-pass
(4th-order Butterworth at 0.04 cycles per row, both directions): the measured torque carries a
ripple that appears only while moving (0.004 N m row to row at rest, up to 0.7 N m moving, at a
period in rows that does not follow the joints' speed, so a vibration in time rather than a
function of position) and that KUKA's model follows (its model torque ``tau - tau_ext``
changes with ``tau`` from row to row, correlation 0.73-0.99), which positions alone cannot
predict; the low-pass compares the rest. Also printed: the sign convention of the log's
torques, the sample interval from ``kappa``, the residuals' autocorrelation and covariance,
and the sensitivity to the motion threshold and the gap.

Run: ``.venv/bin/python -m validation.dynid_med7`` (about four minutes on 2 cores).
"""

from __future__ import annotations

import sys
import time

import numpy as np

import dynid
from dynid.identification.quasistatic import held_out_predictions, residual_autocorrelation
from dynid.identification.setup import static_regressor
from dynid.model.friction import position_resolution
from experiments.data import require_data

URDF = "robots/kuka_med7dock.urdf"
LOG = "dynid/kuka_med7_static/measurements.csv"
FOLDS = 5
#: the friction rules the third model chooses among, inside each fit
CANDIDATES = tuple(
    dict(at_rest=a, presliding=x) for a in ("zero", "hold") for x in (0.0, 1e-3, 3e-3, 1e-2)
)
MODELS = (
    ("static", dict(), None),
    ("static + inertia", dict(inertia=True), None),
    ("+ friction chosen", dict(inertia=True), CANDIDATES),
)
LOW_PASS = 0.04  # cycles per row


def load(data):
    """``(robot, q, tau, tau_ext)`` of the Med 7 log."""
    robot = dynid.robot_from_urdf(data / URDF)
    rows = np.loadtxt(data / LOG, delimiter=",", skiprows=1)
    return robot, rows[:, :7], rows[:, 7:14], rows[:, 14:]


def low_pass(x: np.ndarray) -> np.ndarray:
    """Zero-phase 4th-order Butterworth at :data:`LOW_PASS` cycles per row along the rows."""
    from scipy.signal import butter, filtfilt

    b, a = butter(4, 2 * LOW_PASS)  # scipy's cutoff is relative to the Nyquist rate
    return filtfilt(b, a, x, axis=0)


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=0))


def held_out(robot, q, tau, gap=None, **options) -> dict:
    """Held-out predictions of the three :data:`MODELS` at one ``gap`` (rows; ``None``: the
    bandwidth of the ``static + inertia`` residuals)."""
    if gap is None:
        gap = held_out_predictions(robot, q, tau, folds=FOLDS, inertia=True, **options).gap
    out = {}
    for name, opts, cands in MODELS:
        out[name] = held_out_predictions(
            robot, q, tau, folds=FOLDS, gap=gap, candidates=cands, **opts, **options
        )
    return out


def table(title, tau, ext, results, names, filt=lambda x: x) -> None:
    print(f"\n{title}")
    print(f"{'':22s}" + "".join(f"{n:>8s}" for n in names))
    kuka = rms(filt(ext))
    print(f"{'KUKA tau_ext':22s}" + "".join(f"{x:8.3f}" for x in kuka))
    for name, h in results.items():
        ours = rms(filt(tau - h.predicted))
        marks = "".join(f"{x:7.3f}{'*' if x < k else ' '}" for x, k in zip(ours, kuka, strict=True))
        print(f"{name:22s}{marks}")
    print("(* below KUKA's on the same rows)")


def main() -> int:
    data = require_data("validation.dynid_med7", URDF, LOG)
    if data is None:
        return 1
    import jax

    jax.config.update("jax_enable_x64", True)
    t0 = time.time()
    robot, q, tau, ext = load(data)
    names = robot.joint_names
    print(
        f"{robot.name}: {robot.n_joints} joints {', '.join(names)}; fixed frames "
        f"{', '.join(robot.frame_names)}; link_7 with link_ee folded in: "
        f"{float(robot.inertial[-1, 0]):.6f} kg"
    )
    res = position_resolution(q)
    dq = np.abs(np.diff(q, axis=0))
    print(f"{q.shape[0]} rows; position resolution (rad) " + " ".join(f"{x:.3g}" for x in res))
    at_rest = dq <= 100 * res
    steps = dq / res
    edges = (0, 0.5, 10, 30, 100, 1e3, 1e4, 1e5, np.inf)
    counts = np.stack([np.histogram(steps[:, j], edges)[0] for j in range(7)])
    print(
        "position changes per row, in steps, rows per joint (min-max over joints): "
        + "; ".join(
            f"{'0' if a == 0 else f'{a:g}'}-{b:g}: {c.min()}-{c.max()}"
            for a, b, c in zip(edges[:-1], edges[1:], counts.T, strict=True)
        )
    )
    moving = ~at_rest.all(axis=1)
    d_tau = np.diff(tau, axis=0)
    d_model = np.diff(tau - ext, axis=0)
    corr = [np.corrcoef(d_tau[moving, j], d_model[moving, j])[0, 1] for j in range(7)]
    print(
        "row-to-row change of tau (N m std) at rest "
        + " ".join(f"{x:.3f}" for x in d_tau[~moving].std(axis=0) / np.sqrt(2))
        + "; moving "
        + " ".join(f"{x:.3f}" for x in d_tau[moving].std(axis=0) / np.sqrt(2))
        + "; its correlation with that of KUKA's model torque (moving) "
        + " ".join(f"{x:.2f}" for x in corr)
    )
    g = np.asarray(robot.gravity(q))
    print(
        "correlation of tau with the URDF's gravity torques: "
        + " ".join(f"{np.corrcoef(tau[:, j], g[:, j])[0, 1]:+.3f}" for j in range(7))
        + " (the log's torques are the negative of the model's: the fitted gravity base and "
        "Coulomb coefficients are signed alike)"
    )

    fits = {}
    for name, opts in (("static", {}), ("static + inertia", dict(inertia=True))):
        est = dynid.identify_static(robot, q, tau, **opts)
        fits[name] = est
        r = tau - np.asarray(est.predict(q))
        print(
            f"\n== {name}, every row: {est.covariance_kind} covariance (bandwidth "
            f"{est.hac_bandwidth or 0:.0f} rows), lag-1 autocorrelation of the residuals "
            + " ".join(f"{x:+.2f}" for x in residual_autocorrelation(r))
        )
        print(est.summary())
    est = fits["static + inertia"]
    k = est.names.index("inertia.kappa")
    kappa = float(est.base_parameters[k])
    sd = float(np.sqrt(est.base_covariance[k, k]))
    dt = abs(kappa) ** -0.5
    print(
        f"kappa = {kappa:.5g} +- {sd:.2g} s^-2: sample interval dt = |kappa|^-1/2 = "
        f"{1e3 * dt:.3f} +- {1e3 * 0.5 * dt * sd / abs(kappa):.3f} ms"
    )
    # the identified gravity torques against the URDF's, negated (the log's sign convention)
    n_g = len(est.setup.rb_names)
    W_g = np.asarray(static_regressor(est.setup, q))[..., :n_g]
    g_id = W_g @ np.asarray(est.base_parameters[:n_g])
    print(
        "gravity torques, RMS (N m): identified "
        + " ".join(f"{x:.3f}" for x in rms(g_id))
        + "; URDF "
        + " ".join(f"{x:.3f}" for x in rms(g))
        + "; RMS of identified + URDF "
        + " ".join(f"{x:.3f}" for x in rms(g_id + g))
    )

    results = held_out(robot, q, tau)
    gap = results["static + inertia"].gap
    print(f"\n== held-out rows: {FOLDS} blocks, gap {gap} rows ({time.time() - t0:.0f} s) ==")
    print(
        "friction chosen per block: "
        + "; ".join(
            f"{o['at_rest']}, x0 {1e3 * o['presliding']:g} mrad"
            for o in results["+ friction chosen"].options
        )
    )
    table("RMS of the residual on held-out rows (N m)", tau, ext, results, names)
    table(
        f"both residuals low-passed at {LOW_PASS} cycles/row (N m)",
        tau,
        ext,
        results,
        names,
        low_pass,
    )
    fold = results["static"].fold
    print("\nper block, static + inertia vs KUKA (N m):")
    for b in range(FOLDS):
        m = fold == b
        ours = rms((tau - results["static + inertia"].predicted)[m])
        print(
            f"  block {b} rows {np.flatnonzero(m)[0]}-{np.flatnonzero(m)[-1]}: "
            + " ".join(f"{x:.3f}/{y:.3f}" for x, y in zip(ours, rms(ext[m]), strict=True))
        )

    print("\n== sensitivity (held-out RMS per joint, N m) ==")
    for g_ in (0, 20, 50):
        res_g = held_out(robot, q, tau, gap=g_)
        for name, h in res_g.items():
            print(f"gap {g_:3d} {name:20s} " + " ".join(f"{x:.3f}" for x in rms(tau - h.predicted)))
    for steps in (30, 300, 3000):
        h = held_out_predictions(
            robot, q, tau, folds=FOLDS, gap=gap, inertia=True, threshold=steps * res
        )
        print(
            f"threshold {steps:4d} steps, static + inertia, gap {gap}: "
            + " ".join(f"{x:.3f}" for x in rms(tau - h.predicted))
        )
    print(f"\n({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
