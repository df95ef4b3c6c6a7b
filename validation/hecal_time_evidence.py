"""The clock offset and drift estimated with X and Z (``hecal.data.timing``): error against the
bound, coverage, X against known timing, the ethz real data, the refusal on stop-and-go data.

Monte Carlo (``--trials``, default 500): streams of the knee rig (``hecal.data.synthetic
.sample_streams``: 20 s, the flange's six tangent components sums of sines at 0.05-0.4 Hz within
10 deg / 5 cm, controller 250 Hz, tracker 20 Hz with 2 ms jitter of its instants), the default
study's noise (robot 0.1 mrad / 0.1 mm per sample, Polaris 2 mrad / 0.25 mm), offsets uniform in
0-150 ms and drifts in 0-100 ppm, fresh truth per trial. Per trial:

1. the start: the cross-correlation of angular speeds (``hecal.data.pairing.estimate_time_offset``,
   quadratic peak fit), drift 0; the pairs at that start, Shah's closed form and the ML of ``(X,
   Z)`` (``hecal.ml.refine.refine_batch``): the estimate that treats the start's offset as known;
2. the joint ML of ``X``, ``Z``, offset and drift (``hecal.ml.refine.refine_time``, vmapped over a
   chunk) and its Laplace covariance;
3. known timing: the same spline's pairs at the true offset and drift, the same ML of ``(X, Z)``;
4. the bound: ``hecal.ml.bound.fisher_information`` with the time rates of the noise-free streams
   at the truth (the measurement model's own Jacobians), inverted on ``phi``.

Printed: RMS offset error against the RMS of its bound and against the tracker period (aim:
below 10 % of it), drift likewise, coverage of the 95 % intervals with their Wilson intervals
(target 93-97 %), X's RMS errors for the three estimates. Then the ethz real recording
(``hand_base_link_sr300_hinge.csv``, ``eye_target_ir.csv``, eye-in-hand, the eye file inverted)
through ``hecal.from_streams(..., time_model=...)`` + ``hecal.calibrate`` for both models against
the cross-correlation, and a stop-and-go recording refused by ``hecal.from_streams``.

Run: .venv/bin/python -m validation.hecal_time_evidence [--trials 500] [--chunk 50]
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import hecal
from hecal.closed_form import axzb
from hecal.data.synthetic import sample_streams
from hecal.data.timing import build_time_model
from hecal.ml import bound
from hecal.ml import refine as ml
from robocal.lie import rotation_error, translation_error

NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)
DESIGN = dict(duration=20.0, robot_rate=250.0, sensor_rate=20.0, sensor_jitter=0.002)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@jax.jit
def _chunk(models, truths, X_true, Z_true, noise):
    """Per trial: fixed-pairing ML at the start, the joint ML, the known-timing ML, the bound."""

    def pairs(tm, phi):
        return tm.pairs("eye_to_hand", phi)

    def one(tm, tm_true, Xt, Zt):
        phi0 = tm.params(*tm.start)
        A, B = pairs(tm, phi0)
        X0, Z0 = axzb.solve(A, B, "shah")
        fixed = ml.refine_fast(A, B, X0, Z0, noise)
        joint = ml.refine_time(tm, "eye_to_hand", fixed.X, fixed.Z, noise)
        phit = tm.params(*tm_true.start)
        Ak, Bk = pairs(tm, phit)  # the same spline, the true timing
        known = ml.refine_fast(Ak, Bk, fixed.X, fixed.Z, noise)
        At, Bt = pairs(tm_true, phit)  # noise-free streams at the truth
        F = bound.fisher_information(At, Bt, Xt, Zt, noise, tm_true.rates("eye_to_hand", phit))
        C = bound.covariance_from_information(F).covariance
        return fixed, joint, known, tm.covariance_in_seconds(C)

    return jax.vmap(one)(models, truths, X_true, Z_true)


def monte_carlo(trials: int, chunk: int, seed: int = 2026) -> dict:
    rng = np.random.default_rng(seed)
    noise = hecal.NoiseModel(**NOISE)
    rows = []
    t_start = time.time()
    for c0 in range(0, trials, chunk):
        models, truths, Xs, Zs, truth = [], [], [], [], []
        for k in range(c0, min(c0 + chunk, trials)):
            off, dr = rng.uniform(0.0, 0.15), rng.uniform(0.0, 1e-4)
            s = sample_streams(10_000 + k, time_offset=off, clock_drift=dr, **DESIGN, **NOISE)
            s0 = sample_streams(10_000 + k, time_offset=off, clock_drift=dr, **DESIGN)
            args = (s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor)
            # the start of hecal.from_streams: minus the offset added to the sensor stamps
            start = -hecal.data.pairing.estimate_time_offset(*args).offset
            models.append(build_time_model(*args, "offset+drift", start, 0.0, noise=noise))
            truths.append(
                build_time_model(
                    s0.t_robot, s0.T_base_gripper, s0.t_sensor, s0.T_sensor, "offset+drift", off, dr
                )
            )
            Xs.append(s.X)
            Zs.append(s.Z)
            truth.append((off, dr, start))
        while len(models) < chunk:  # the last chunk padded (one compiled program)
            models.append(models[-1])
            truths.append(truths[-1])
            Xs.append(Xs[-1])
            Zs.append(Zs[-1])
        n_real = len(truth)
        X_true, Z_true = jnp.asarray(np.stack(Xs)), jnp.asarray(np.stack(Zs))
        fixed, joint, known, C = _chunk(_stack(models), _stack(truths), X_true, Z_true, noise)
        for i in range(n_real):
            off, dr, start = truth[i]
            Cj = np.asarray(joint.joint_covariance[i])
            rows.append(
                dict(
                    offset=off,
                    drift=dr,
                    start=start,
                    est_offset=float(joint.time_offset[i]),
                    est_drift=float(joint.clock_drift[i]),
                    sd_offset=float(np.sqrt(Cj[12, 12])),
                    sd_drift=float(np.sqrt(Cj[13, 13])),
                    bound_offset=float(np.sqrt(C[i, 12, 12])),
                    bound_drift=float(np.sqrt(C[i, 13, 13])),
                    converged=bool(joint.converged[i]),
                    **{
                        f"{name}_{q}": float(f(est.X[i], X_true[i]))
                        for name, est in (("fixed", fixed), ("joint", joint), ("known", known))
                        for q, f in (("rot", rotation_error), ("trans", translation_error))
                    },
                )
            )
        print(f"  {len(rows)} trials, {time.time() - t_start:.0f} s", flush=True)
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def report_monte_carlo(r: dict) -> None:
    n = r["offset"].size
    period = 1.0 / DESIGN["sensor_rate"]
    e_off = r["est_offset"] - r["offset"]
    e_dr = r["est_drift"] - r["drift"]
    e_start = r["start"] - r["offset"]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    print(f"\nMonte Carlo: {n} trials, {int(r['converged'].sum())} converged")
    b_off = rms(r["bound_offset"])
    print(
        f"  offset: RMS error {1e3 * rms(e_off):.3f} ms; RMS bound {1e3 * b_off:.3f}"
        f" ms (ratio {rms(e_off) / rms(r['bound_offset']):.2f}); "
        f"{100 * rms(e_off) / period:.2f} % of the tracker period ({1e3 * period:.0f} ms); "
        f"cross-correlation start {1e3 * rms(e_start):.2f} ms"
    )
    print(
        f"  drift: RMS error {1e6 * rms(e_dr):.2f} ppm; RMS bound {1e6 * rms(r['bound_drift']):.2f}"
        f" ppm (ratio {rms(e_dr) / rms(r['bound_drift']):.2f})"
    )
    for name, e, sd in (("offset", e_off, r["sd_offset"]), ("drift", e_dr, r["sd_drift"])):
        k = int(np.sum(np.abs(e) <= 1.959964 * sd))
        lo, hi = wilson(k, n)
        print(
            f"  coverage of the 95 % interval, {name}: {100 * k / n:.1f} % "
            f"(Wilson 95 %: {100 * lo:.1f}-{100 * hi:.1f} %)"
        )
    for q, unit, f in (("rot", "mrad", 1e3), ("trans", "mm", 1e3)):
        print(
            f"  X {q} RMS error ({unit}): joint {f * rms(r[f'joint_{q}']):.4f}, known timing "
            f"{f * rms(r[f'known_{q}']):.4f}, start's offset taken as known "
            f"{f * rms(r[f'fixed_{q}']):.4f}"
        )


def ethz() -> None:
    from experiments.data import root
    from hecal.data import io as hio

    r = root()
    if r is None:
        print("\nethz: the data folder is absent (python -m experiments.data fetch)")
        return
    folder = r / "handeye" / "ethz_robot_arm_real"
    th, H = hio.read_pose_csv(folder / "hand_base_link_sr300_hinge.csv")
    te, E = hio.read_pose_csv(folder / "eye_target_ir.csv")
    xc = hecal.data.pairing.estimate_time_offset(th, H, te, E, search=0.5)
    print(
        f"\nethz real data ({len(th)} hand poses at {1 / np.median(np.diff(th)):.0f} Hz, "
        f"{len(te)} eye poses at {1 / np.median(np.diff(te)):.0f} Hz, {th[-1] - th[0]:.0f} s)"
    )
    print(
        f"  cross-correlation: time_offset {-1e3 * xc.offset:+.2f} ms (sensor minus robot; "
        f"correlation {xc.correlation:.3f})"
    )
    # the eye file holds T_target_cam: inverted, its stated noise is in the other frame
    noise = hecal.NoiseModel(
        rot_A=1e-3, trans_A=1e-3, rot_B=5e-3, trans_B=5e-3, frame_B="reference"
    )
    for model in ("offset", "offset+drift"):
        prob = hecal.from_streams(
            th, H, te, np.linalg.inv(E), setup="eye_in_hand", noise=noise, time_model=model
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", hecal.ModelMismatchWarning)
            est = hecal.calibrate(prob)
        s = np.sqrt(float(est.chi2) / int(est.dof))  # the stated noise is a guess: rescaled
        line = (
            f"  {model}: time_offset {1e3 * float(est.time_offset):+.2f} +- "
            f"{1e3 * est.time_offset_std:.2f} ms"
        )
        if model == "offset+drift":
            line += (
                f", clock_drift {1e6 * float(est.clock_drift):+.1f} +- "
                f"{1e6 * est.clock_drift_std:.1f} ppm"
            )
        C = np.asarray(est.joint_covariance)
        corr = C[12, :3] / np.sqrt(C[12, 12] * np.diag(C)[:3])
        print(
            line + f" (stated noise; x {s:.2f} for the fitted scale, chi2/dof {s * s:.2f}); "
            f"{prob.n} pairs; corr(offset, X translation) {np.round(corr, 2).tolist()}"
        )


def refusal() -> None:
    s = sample_streams(7, motion="stop_and_go", **DESIGN, **NOISE)
    try:
        hecal.from_streams(
            s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor,
            noise=hecal.NoiseModel(**NOISE), time_model="offset+drift",
        )  # fmt: skip
        print("\nstop-and-go: NOT refused")
    except hecal.TimingNotObservableError as e:
        print(
            f"\nstop-and-go ({len(s.t_sensor)} tracker samples, all at rest): refused ({e.kind}):"
        )
        print(f"  {e}")


def main(argv=None) -> int:
    jax.config.update("jax_enable_x64", True)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=500)
    p.add_argument("--chunk", type=int, default=50)
    p.add_argument("--skip-ethz", action="store_true")
    a = p.parse_args(argv)
    t = time.time()
    report_monte_carlo(monte_carlo(a.trials, a.chunk))
    if not a.skip_ethz:
        ethz()
    refusal()
    print(f"\n{time.time() - t:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
