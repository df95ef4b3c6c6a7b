"""Command line: ``dynid identify`` and ``dynid validate``.

    dynid identify --urdf robot.urdf --log log.csv --out params.json [--method wls]
    dynid validate --urdf robot.urdf --params params.json --log other.csv

Logs are CSV files with a header ``t, q1..qn, tau1..taun[, qd1..qdn]`` (s, rad, N m, rad/s; see
:func:`dynid.data.log.read_csv`), or a folder in Gaz et al.'s format (``measured_*.txt``). Both
commands preprocess the log with :func:`dynid.preprocess` (``--cutoff``, ``--velocity``); give
``validate`` the same options as ``identify``. The output JSON is
:meth:`dynid.Identification.to_json`; ``identify`` also prints whether the estimate overfits the
log (blocked cross-validation, :mod:`dynid.identification.overfitting`; ``--cv-folds 0`` turns it
off). Errors print one line to stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from robocal.runtime import package_version

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dynid", description="Dynamic identification of robots.")
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--urdf", required=True, help="robot description (URDF)")
        sp.add_argument(
            "--log", required=True, help="joint log: CSV file ('-': stdin) or Gaz-format folder"
        )
        sp.add_argument("--cutoff", type=float, default=10.0, help="low-pass cutoff, Hz (10)")
        sp.add_argument(
            "--velocity",
            choices=("positions", "logged"),
            default=None,
            help="velocity from differentiated positions or the log's qd columns "
            "(default: logged when the log has qd, else positions)",
        )
        sp.add_argument("--quiet", action="store_true", help="no progress output")

    ident = sub.add_parser("identify", help="identify base parameters from a log")
    common(ident)
    ident.add_argument("--out", required=True, help="output JSON ('-': stdout)")
    ident.add_argument("--method", choices=("ols", "wls", "physical"), default="wls")
    ident.add_argument("--friction", default="viscous+coulomb", help="e.g. viscous+coulomb, none")
    ident.add_argument("--eps", type=float, default=0.01, help="Coulomb smoothing, rad/s")
    ident.add_argument("--no-offsets", action="store_true", help="no torque offset per joint")
    ident.add_argument(
        "--cv-folds",
        type=int,
        default=5,
        help="contiguous blocks of the overfitting check by cross-validation (5; 0: off)",
    )

    val = sub.add_parser("validate", help="torque prediction errors of identified parameters")
    common(val)
    val.add_argument("--params", required=True, help="JSON written by 'dynid identify'")

    return p


def _load(args):
    import dynid

    urdf = Path(args.urdf)
    if not urdf.is_file():
        raise ValueError(f"--urdf {urdf}: no such file")
    robot = dynid.robot_from_urdf(urdf)
    path = Path(args.log)
    if args.log == "-":
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "stdin.csv").write_bytes(sys.stdin.buffer.read())
            log = dynid.JointLog.from_csv(Path(tmp) / "stdin.csv")
    elif path.is_dir():
        log = dynid.JointLog.from_gaz(path)
    elif path.is_file():
        log = dynid.JointLog.from_csv(path)
    else:
        raise ValueError(f"--log {path}: no such file or folder")
    if log.n_joints != robot.n_joints:
        raise ValueError(
            f"the log has {log.n_joints} joints but {urdf.name} has {robot.n_joints} "
            f"({', '.join(robot.joint_names)}): joint-count mismatch"
        )
    velocity = args.velocity or ("logged" if log.qd is not None else "positions")
    samples = dynid.preprocess(log, cutoff=args.cutoff, velocity=velocity)
    return robot, samples


def _say(args, msg: str) -> None:
    if not args.quiet:
        print(msg, file=sys.stderr)


def _identify(args) -> int:
    import dynid

    robot, samples = _load(args)
    _say(args, f"{len(samples.t)} samples of {robot.n_joints} joints; identifying ({args.method})")
    est = dynid.identify(
        robot,
        samples,
        method=args.method,
        friction=args.friction,
        eps=args.eps,
        offsets=not args.no_offsets,
        cv_folds=args.cv_folds,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    to_stdout = args.out == "-"
    if to_stdout:  # the JSON alone on stdout; the summary goes to stderr
        sys.stdout.write(est.to_json() + "\n")
    else:
        Path(args.out).write_text(est.to_json())
    say = sys.stderr if to_stdout else sys.stdout
    pred = est.predict(samples.q, samples.qd, samples.qdd)
    print(
        f"identified {len(est.base_names)} base parameters ({args.method}), condition number "
        f"{est.condition_number:.4g}; fit relative error "
        f"{100 * dynid.relative_error(pred, samples.tau):.3f} %",
        file=say,
    )
    if est.cross_validation is not None:  # the overfitting verdict (also in the JSON)
        print(est.cross_validation.summary(), file=say)
    if est.active_constraints:
        print("physical optimum on the boundary: " + "; ".join(est.active_constraints), file=say)
    if est.converged is False:
        print(
            f"warning: the physical estimate stopped after {est.n_steps} Newton steps with a "
            f"certified gap of {est.duality_gap:.3g} (whitened cost units; converged below "
            "dynid.identification.physical_fit.COST_TOL): raise max_steps in dynid.identify",
            file=sys.stderr,
        )
    if not to_stdout:
        print(f"wrote {args.out}")
    return 0


def _validate(args) -> int:
    import dynid

    robot, samples = _load(args)
    path = Path(args.params)
    if not path.is_file():
        raise ValueError(f"--params {path}: no such file")
    est = dynid.Identification.from_json(path.read_text(), robot)
    pred = est.predict(samples.q, samples.qd, samples.qdd)
    rm = dynid.rmse(pred, samples.tau)
    tau = np.asarray(samples.tau)
    rel_j = np.linalg.norm(np.asarray(pred) - tau, axis=0) / np.linalg.norm(tau, axis=0)
    print(f"{'joint':<20s} {'RMSE (N m)':>12s} {'rel. error':>11s}")
    for name, r, e in zip(robot.joint_names, rm, rel_j, strict=True):
        print(f"{name:<20s} {r:12.4f} {100 * e:10.2f} %")
    print(
        f"{'all':<20s} {np.sqrt(np.mean(rm**2)):12.4f} "
        f"{100 * dynid.relative_error(pred, tau):10.2f} %"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dynid`` console script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "identify":
            return _identify(args)
        return _validate(args)
    except (ValueError, TypeError, OSError) as e:
        print(f"dynid {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
