"""Is :func:`dynid.identify`'s overfitting verdict (:mod:`dynid.identification.overfitting`)
calibrated? Its false-alarm rate on simulated TX90 controller logs identified with the true model,
and its detection of a fit with too many parameters for its rows.

* Null: per seed a random Fourier trajectory (period 4 s, the CLI test's
  recipe: ``0.4 N(0, 1)`` sine and cosine coefficients, three harmonics), a controller log of
  ``--durations`` seconds at 500 Hz with white torque noise 0.05 N m
  (:func:`dynid.simulate_controller_log`, its noise key the seed), :func:`dynid.preprocess` at
  the 10 Hz default cutoff, :func:`dynid.identify` with its defaults (WLS, HAC covariance,
  viscous + Coulomb friction, the true model of the simulated robot). Reported: the rate of
  ``overfit`` and of each of its three parts with a 95 % Wilson interval, and the mean and sd of
  the standardised excess ``D / sd(D)`` (0 and 1 when the law is right).
* Alternative: test_dynid_overfitting's case, 20 samples of random states of the TX90 with
  friction identified as viscous + Coulomb + Stribeck (64 parameters, 120 rows), per seed.

Measured with the defaults: overfit on 1/40 of the 4 s logs and 1/40 of the 12 s logs (2/80 =
2.5 %, 95 % [0.7, 8.7]); ``D / sd(D)`` mean -0.05, sd 1.00 (4 s) and 0.00, 0.69 (12 s);
the alternative overfit in 18/18 draws (2 of the 20 leave a Stribeck column unexcited).

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m validation.dynid_overfitting_evidence
[--seeds 40] [--durations 4 12] [--alt-seeds 20]`` (one BLAS thread: a loaded machine's
threads make the eigenvalue problems crawl). About 4 minutes on 2 cores for the defaults.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, c - h), min(1.0, c + h))


def _rate(name: str, flags: list[bool]) -> str:
    k, n = int(np.sum(flags)), len(flags)
    lo, hi = wilson(k, n)
    return f"{name} {k}/{n} = {100 * k / max(n, 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def null_trials(duration: float, seeds: range) -> list:
    import jax

    import dynid

    robot = dynid.models.tx90()
    n = robot.n_joints
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        traj = dynid.FourierTrajectory(
            0.4 * rng.normal(size=(n, 3)), 0.4 * rng.normal(size=(n, 3)), np.zeros(n), 0.5 * np.pi
        )
        log = dynid.simulate_controller_log(
            robot, traj, duration=duration, rate=500.0, noise_tau=0.05,
            key=jax.random.PRNGKey(seed),
        )  # fmt: skip
        s = dynid.preprocess(log, cutoff=10.0, velocity="positions")
        try:
            cv = dynid.identify(robot, s).cross_validation
        except dynid.NotExcitedError:
            continue
        out.append(cv)
    return out


def alternative_trials(seeds: range) -> list:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from types import SimpleNamespace

    from test_dynid_identify import EPS, box_inertial, torques

    import dynid

    r = dynid.models.tx90()
    n = r.n_joints
    p = np.asarray(r.parameters).copy()
    joint = np.stack(
        [0.5 + 0.1 * np.arange(n), 2.0 + 0.3 * np.arange(n), 3.0 - 0.2 * np.arange(n),
         0.1 * np.arange(n) - 0.2], 1,
    )  # fmt: skip
    p[10 * n :] = joint.reshape(-1)
    p[50:60] = box_inertial(2.0, 0.1, 0.1, 0.2, [0.0, 0.0, 0.12])
    r = r.with_parameters(p)
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        q = rng.uniform(-2.0, 2.0, (20, n))
        qd, qdd = rng.normal(size=(20, n)), 2.0 * rng.normal(size=(20, n))
        tau = torques(r, p, q, qd, qdd) + 0.05 * rng.normal(size=(20, n))
        s = SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau)
        try:
            est = dynid.identify(r, s, friction="viscous+coulomb+stribeck", eps=EPS)
        except dynid.NotExcitedError:  # the draw leaves a Stribeck column at zero
            continue
        out.append(est.cross_validation)
    return out


def report(title: str, cvs: list) -> None:
    print(f"{title}: {len(cvs)} fits")
    if not cvs:
        return
    print("  " + _rate("overfit", [c.overfit for c in cvs]))
    print("  " + _rate("gap significant", [c.gap_significant for c in cvs]))
    print("  " + _rate("a parameter unstable", [bool(c.unstable) for c in cvs]))
    print("  " + _rate("fits noise", [c.fits_noise for c in cvs]))
    zd = np.array([c.excess / c.excess_sd for c in cvs if c.excess_sd > 0])
    share = np.array([c.fitted_share for c in cvs])
    zmax = np.array([max(c.stability) for c in cvs])
    print(
        f"  D / sd(D): mean {zd.mean():.3f}, sd {zd.std(ddof=1):.3f}; largest stability z: "
        f"median {np.median(zmax):.2f} (threshold {cvs[0].stability_threshold:.2f}); fitted share "
        f"{100 * share.min():.1f}-{100 * share.max():.1f} %; MSE ratio median "
        f"{np.median([c.mse_ratio for c in cvs]):.3g} (expected "
        f"{np.median([c.expected_ratio for c in cvs]):.3g})"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--durations", type=float, nargs="+", default=[4.0, 12.0])
    ap.add_argument("--alt-seeds", type=int, default=20)
    args = ap.parse_args(argv)
    for d in args.durations if args.seeds else ():
        t0 = time.perf_counter()
        cvs = null_trials(d, range(args.seeds))
        report(f"null, {d:g} s logs ({time.perf_counter() - t0:.0f} s)", cvs)
    if args.alt_seeds:
        t0 = time.perf_counter()
        cvs = alternative_trials(range(args.alt_seeds))
        report(f"alternative, 20 samples + Stribeck ({time.perf_counter() - t0:.0f} s)", cvs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
