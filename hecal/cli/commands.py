"""``hecal calibrate``: hand-eye calibration with uncertainties, from two pose files
(``hecal plan``, the poses to take, is ``hecal.cli.plan``).

    hecal calibrate --robot robot.csv --tracker tracker.csv --setup eye_in_hand \\
        --noise-rot-A 1e-3 --noise-trans-A 1e-3 --noise-rot-B 2e-3 --noise-trans-B 5e-4 \\
        --posterior 20000 --out result.json --report report.html

Inputs. ``--robot``: the robot poses ``T_base_gripper`` (forward kinematics); ``--tracker``: the
tracker / camera poses ``T_cam_target``. Formats (``hecal.data.io``): CSV ``t,x,y,z,qx,qy,qz,qw``
(``--quat-order`` names the order of the four quaternion columns), JSON lists of 4x4 matrices,
numpy ``.npy`` ``(N, 4, 4)``. ``--units mm`` divides translations by 1000 (nothing is guessed).
With timestamps that differ between the two files (or ``--pair``), the streams are paired by
SE(3) interpolation (``hecal.data.pairing``). ``--time-offset auto`` (or ``--time-model offset`` /
``offset+drift``) estimates the clock offset (and drift) jointly with X and Z
(``hecal.from_streams(..., time_model=...)``, ``hecal.data.timing``), with their standard deviations
in the result's ``timing``; data that cannot determine it (stop-and-go, constant angular speed)
exit with 3.

Setups, all solved as ``A_k X = Z B_k`` on absolute poses (the exact ML form, see
``hecal.ml.losses``), with OpenCV's names:

* ``eye_in_hand`` (camera on the gripper, target fixed): ``A = T_base_gripper``,
  ``B = T_cam_target^-1``; ``X = T_gripper_cam`` (what ``cv2.calibrateHandEye`` returns),
  ``Z = T_base_target``. The tracker noise is moved through the inverse exactly
  (``hecal.ml.noise.inverted``).
* ``eye_to_hand`` (camera fixed, target on the gripper; the seed's knee rig):
  ``A = T_base_gripper``, ``B = T_cam_target``; ``X = T_gripper_target``, ``Z = T_base_cam``.
* ``robot_world`` (OpenCV's ``calibrateRobotWorldHandEye``; ``--tracker`` holds
  ``T_cam_world``): ``A = T_cam_world``, ``B = T_base_gripper^-1``; ``X = T_world_base``,
  ``Z = T_cam_gripper``.

``--invert-robot`` / ``--invert-tracker`` invert a file whose poses map the other way (the ethz
data's eye file holds ``T_target_cam``, see ``validation/hecal_ethz.py``); the noise
options always describe the poses as stored in the files, and every inversion moves the noise
through it exactly (``hecal.ml.noise.inverted``).

Noise (``--noise-*``, rad and m, right perturbation of each measured pose, ``hecal.NoiseModel``).
Without any, the noise is unknown: the refinement weighs 1 rad like 1 m and scales the covariance
by the variance factor of the residuals, and ``--posterior`` is refused.

Output JSON: for X and Z the 4x4 matrix, translation (mm), rotation vector (deg), Laplace std per
tangent component (mm, deg), the full covariance (m, rad, layout of
``hecal.Estimate.covariance``), ``identifiable``, ``rank``, ``chi2`` / ``dof``, and with
``--posterior N`` emcee's summaries. Bad input prints ``hecal: error: ...`` and exits with 2;
motions that do not determine X and Z exit with 3 (``--on-degenerate warn`` writes the estimate
instead), data that fit only another reading of the conventions (an inverted pose stack, the
other setup, the robot and tracker files swapped, a file's translations in mm, its quaternions in
the other order) with 4. ``-`` for ``--robot`` or ``--tracker`` reads that file from standard
input (with ``--format``); ``--out -`` writes the JSON to standard output. The JSON's ``format``
field names its layout (``hecal.calibrate/1``).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from hecal.setups import FRAMES
from hecal.setups import SETUPS as ALL_SETUPS
from robocal.runtime import package_version

__all__ = ["main", "build_parser", "calibrate"]

#: the setups the command line calibrates (hecal.setups; motions come from two pose files)
SETUPS = tuple(s for s in ALL_SETUPS if s != "motions")


#: exit codes: bad input, degenerate motions (hecal.DegenerateMotionError), data that fit no
#: reading of the stated conventions (hecal.InconsistentDataError)
EXIT_BAD_INPUT, EXIT_DEGENERATE, EXIT_INCONSISTENT = 2, 3, 4


def _stds(text: str):
    """One standard deviation or three comma-separated ones (per axis)."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give a number or three, comma-separated"
        ) from None
    if len(v) not in (1, 3):
        raise argparse.ArgumentTypeError(f"{text!r}: give one value or three (per axis)")
    return v[0] if len(v) == 1 else tuple(v)


class CLIError(ValueError):
    """A problem with the user's input, reported without a traceback (exit code 2)."""


def _methods():
    from hecal.closed_form.solvers import AXXB_METHODS, AXZB_METHODS

    return tuple(AXZB_METHODS), tuple(AXXB_METHODS)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hecal", description="Hand-eye calibration with uncertainty.")
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser(
        "calibrate",
        help="calibrate X and Z from robot and tracker pose files",
        description="Reads robot and tracker poses, solves A_k X = Z B_k in closed form, refines "
        "by maximum likelihood and writes X and Z with their uncertainty (JSON, optional HTML).",
    )
    c.add_argument(
        "--robot", required=True, type=Path, help="robot poses T_base_gripper ('-': stdin)"
    )
    c.add_argument(
        "--tracker", required=True, type=Path, help="tracker poses T_cam_target ('-': stdin)"
    )
    c.add_argument(
        "--format",
        choices=("csv", "tum", "json", "npy"),
        default=None,
        help="file format (default: from the file extension; .tum and .txt are TUM trajectory "
        "files, 'timestamp tx ty tz qx qy qz qw' separated by whitespace)",
    )
    c.add_argument(
        "--delimiter",
        default=",",
        help="CSV field separator ('whitespace' for any run of blanks); a header row naming the "
        "columns (t, x, y, z, qx, qy, qz, qw) selects them by name",
    )
    c.add_argument(
        "--quat-order",
        choices=("xyzw", "wxyz"),
        default="xyzw",
        help="order of the quaternion columns in CSV files (default xyzw)",
    )
    c.add_argument("--units", choices=("m", "mm"), default="m", help="translation units of files")
    c.add_argument("--setup", choices=SETUPS, default="eye_to_hand")
    c.add_argument(
        "--method",
        default="shah",
        help="closed-form initial guess: an AX=ZB method (shah, li, ...) or an AX=XB "
        "method (park, tsai, ...) on consecutive motions (default shah)",
    )
    for side in ("A", "B"):
        who = "robot" if side == "A" else "tracker"
        c.add_argument(
            f"--noise-rot-{side}",
            type=_stds,
            default=0.0,
            help=f"rotation noise std of the {who} poses (rad): one value, or three per axis "
            "('2e-3,2e-3,4e-3')",
        )
        c.add_argument(
            f"--noise-trans-{side}",
            type=_stds,
            default=0.0,
            help=f"translation noise std of the {who} poses (m): one value, or three per axis "
            "('1e-3,1e-3,3e-3': an RGB-D camera's depth noise three times its lateral)",
        )
        c.add_argument(
            f"--noise-frame-{side}",
            choices=("pose", "reference"),
            default="pose",
            help=f"the frame the {who} noise is stated in: 'pose' (the measured object's own "
            "frame, the right perturbation) or 'reference' (the frame the pose is expressed in: "
            "the camera's for T_cam_target, the base's for T_base_gripper)",
        )
    c.add_argument(
        "--robust",
        choices=("huber", "cauchy", "ransac"),
        default=None,
        help="robust estimation (ransac needs the noise stds): gross outliers are found and "
        "left out",
    )
    c.add_argument(
        "--on-degenerate",
        choices=("raise", "warn"),
        default="raise",
        help="motions that do not determine X and Z: refuse (exit code 3, the default) or "
        "write the estimate with identifiable=false and infinite variance along the direction",
    )
    c.add_argument(
        "--invert-robot", action="store_true", help="the robot file holds T_gripper_base"
    )
    c.add_argument(
        "--invert-tracker", action="store_true", help="the tracker file holds T_target_cam"
    )
    c.add_argument(
        "--pair",
        action="store_true",
        help="pair the two streams by timestamps (SE(3) interpolation of the robot poses at the "
        "tracker instants); implied when the timestamps differ",
    )
    c.add_argument(
        "--time-offset",
        default="0",
        help="seconds added to the tracker timestamps to put them on the robot's clock, or "
        "'auto' to estimate it with X and Z (the joint ML of --time-model, default offset); "
        "with --time-model a number is the start",
    )
    c.add_argument(
        "--time-model",
        choices=("offset", "offset+drift"),
        default=None,
        help="estimate the tracker clock's offset (and drift) jointly with X and Z "
        "(hecal.data.timing): the faster stream interpolated by a C1 spline at the slower's "
        "corrected instants",
    )
    c.add_argument(
        "--sort-times", action="store_true", help="sort CSV rows by time, drop exact repeats"
    )
    c.add_argument(
        "--max-pairs",
        type=int,
        default=None,
        help="subsample the (paired) poses evenly to at most this many",
    )
    c.add_argument(
        "--posterior",
        type=int,
        default=0,
        metavar="N",
        help="draw N posterior samples with emcee (0: none)",
    )
    c.add_argument(
        "--fit-noise-scale",
        action="store_true",
        help="with --posterior: also sample one common factor on the noise stds (Jeffreys "
        "prior), for sensors whose noise ratios are known but not their level",
    )
    c.add_argument("--seed", type=int, default=0, help="seed of the posterior sampler")
    c.add_argument(
        "--out", required=True, type=Path, help="result JSON file ('-' writes it to stdout)"
    )
    c.add_argument("--report", type=Path, default=None, help="HTML uncertainty report")
    c.add_argument("--quiet", action="store_true", help="no progress messages")
    from robocal.cache import add_cache_argument

    add_cache_argument(c)
    from hecal.cli.plan import add_parser as add_plan_parser

    add_plan_parser(sub)
    return p


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def _format_of(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        return fmt
    ext = path.suffix.lower().lstrip(".")
    if ext == "csv":
        return "csv"
    if ext in ("tum", "txt"):
        return "tum"
    if ext == "json":
        return "json"
    if ext in ("npy", "npz"):
        return "npy"
    raise CLIError(
        f"{path}: cannot tell the format from the extension; pass --format csv|tum|json|npy."
    )


def read_poses(
    path: Path, fmt: str | None, quat_order: str, units: str, sort: bool = False, delimiter=","
):
    """``(t or None, T (N, 4, 4))`` from a pose file, through ``hecal.data.io``."""
    from hecal.data import io as hio

    if str(path) == "-":
        return _read_stdin(fmt, quat_order, units, sort, delimiter)
    if not path.is_file():
        raise CLIError(f"{path}: no such file.")
    fmt = _format_of(path, fmt)
    try:
        if fmt == "csv":
            t, T = hio.read_pose_csv(
                path, quat_order=quat_order, units=units, sort=sort, delimiter=delimiter
            )
        elif fmt == "tum":
            t, T = hio.read_pose_tum(path, units=units, sort=sort)
        elif fmt == "json":
            t, T = None, hio.read_pose_json(path, units=units)
        else:
            t, T = hio.read_pose_numpy(path, units=units, return_time=True)
    except (ValueError, TypeError, KeyError, IndexError, OSError) as e:
        msg = str(e)
        raise CLIError(msg if str(path) in msg else f"{path}: {msg}") from None
    return (None if t is None else np.asarray(t)), np.asarray(T)


def _read_stdin(fmt, quat_order, units, sort, delimiter):
    """A pose file given as ``-``: standard input, in the format ``--format`` names."""
    import tempfile

    if fmt is None:
        raise CLIError("-: poses from standard input need --format csv|tum|json|npy.")
    data = sys.stdin.buffer.read()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"stdin.{fmt}"
        path.write_bytes(data)
        t, T = read_poses(path, fmt, quat_order, units, sort, delimiter)
    return t, T


def write_output(path: Path, text: str) -> None:
    """The result ``text`` to the file ``path``, or to standard output when it is ``-``."""
    if str(path) == "-":
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    else:
        path.write_text(text, encoding="utf-8")


#: the version of the result JSON's layout, in its ``format`` field
RESULT_FORMAT = "hecal.calibrate/1"
PLAN_FORMAT = "hecal.Plan/1"


# --------------------------------------------------------------------------------------------
# The calibration
# --------------------------------------------------------------------------------------------


def _log(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"hecal: {msg}", file=sys.stderr, flush=True)


def _build_problem(setup, T_bg, T_ct, noise, file_robot=None, file_tracker=None):
    """The ``hecal.Problem`` of the setup from the poses and the noise of the files.

    ``noise`` is the ``NoiseModel`` of the poses as stored in the files (A: robot, B: tracker);
    ``file_robot`` / ``file_tracker`` are those stored poses when the CLI inverted them (else
    None): each such inversion maps the right-perturbation covariance by ``Ad_T``
    (``hecal.ml.noise.inverted``, after a reference-frame model is turned into the right
    perturbation on the stored poses) before the builder carries it through the setup.
    """
    from hecal.ml.noise import NoiseModel, inverted
    from hecal.problem import build

    flipped = file_robot is not None or file_tracker is not None
    if flipped and not bool(noise.is_unspecified):
        n = len(T_bg)

        def body(which, T_file):
            S = np.asarray(noise.side_covariances(which, n, np.float64))
            if getattr(noise, f"frame_{which}") == "reference":
                S = np.asarray(inverted(S, np.linalg.inv(T_file)))
            return S

        S_r = body("A", T_bg if file_robot is None else file_robot)
        S_t = body("B", T_ct if file_tracker is None else file_tracker)
        if file_robot is not None:
            S_r = np.asarray(inverted(S_r, file_robot))
        if file_tracker is not None:
            S_t = np.asarray(inverted(S_t, file_tracker))
        sym = lambda S: 0.5 * (S + np.swapaxes(S, -1, -2))  # noqa: E731
        noise = NoiseModel(cov_A=sym(S_r), cov_B=sym(S_t))
    return build(setup, T_bg, T_ct, noise)


def _noise_model(args):
    """The ``NoiseModel`` of the files' poses from the command line."""
    from hecal.ml.noise import NoiseModel

    vals = (args.noise_rot_A, args.noise_trans_A, args.noise_rot_B, args.noise_trans_B)
    frames = (args.noise_frame_A, args.noise_frame_B)
    if all(np.ndim(v) == 0 for v in vals) and frames == ("pose", "pose"):
        return NoiseModel(*vals)
    rA, tA, rB, tB = vals
    return NoiseModel.per_axis(
        trans_A=tA, rot_A=rA, trans_B=tB, rot_B=rB, frame_A=frames[0], frame_B=frames[1]
    )


def _posterior_entry(stats: dict) -> dict:
    t, r = stats["translation_mm"], stats["rotation_deg"]
    return {
        "mean_translation_mm": t["mean"].tolist(),
        "mean_rotation_deg": r["mean"].tolist(),
        "std_translation_mm": t["std"].tolist(),
        "std_rotation_deg": r["std"].tolist(),
        "ci95_translation_mm": [t["ci95_low"].tolist(), t["ci95_high"].tolist()],
        "ci95_rotation_deg": [r["ci95_low"].tolist(), r["ci95_high"].tolist()],
    }


def calibrate(args: argparse.Namespace):
    """Run ``hecal calibrate``; returns ``(result dict, Posterior or None)``."""
    from robocal.lie import check_pose_pairs

    q = args.quiet
    if args.report is not None:  # before any work: the report's figures need the extra
        try:
            import corner  # noqa: F401
            import matplotlib  # noqa: F401
        except ImportError as e:
            raise CLIError(
                f"--report needs matplotlib and corner ({e}): pip install 'robocal[report]'."
            ) from None
    delim = None if args.delimiter == "whitespace" else args.delimiter
    fmt = (args.format, args.quat_order, args.units, args.sort_times, delim)
    if str(args.robot) == "-" and str(args.tracker) == "-":
        raise CLIError("--robot - and --tracker -: only one of the two files can be stdin.")
    t_a, T_a = read_poses(args.robot, *fmt)
    t_b, T_b = read_poses(args.tracker, *fmt)
    _log(q, f"read {len(T_a)} robot poses and {len(T_b)} tracker poses")
    pairing = None
    have_t = t_a is not None and t_b is not None
    same_times = have_t and t_a.shape == t_b.shape and np.allclose(t_a, t_b)
    time_model = args.time_model or ("offset" if args.time_offset == "auto" else None)
    if time_model is not None:
        return _calibrate_streams(args, time_model, t_a, T_a, t_b, T_b)
    if args.pair or (have_t and not same_times) or args.time_offset != "0":
        if not have_t:
            raise CLIError("pairing needs timestamps in both files (CSV with a t column).")
        from hecal.data import pairing as hpair

        if args.time_offset == "auto":
            est_off = hpair.estimate_time_offset(t_a, T_a, t_b, T_b)
            offset = float(est_off.offset)
            _log(
                q,
                f"estimated time offset {1e3 * offset:+.1f} ms "
                f"(correlation {est_off.correlation:.3f})",
            )
        else:
            try:
                offset = float(args.time_offset)
            except ValueError:
                raise CLIError(
                    f"--time-offset {args.time_offset!r}: give seconds or 'auto'."
                ) from None
        paired = hpair.pair_streams(t_a, T_a, t_b, T_b, time_offset=offset)
        T_a, T_b = np.asarray(paired.A), np.asarray(paired.B)
        pairing = {
            "n_pairs": int(len(T_a)),
            "time_offset_s": offset,
            "time_offset_estimated": args.time_offset == "auto",
        }
        _log(q, f"paired the streams by timestamp: {len(T_a)} pairs")
    if len(T_a) != len(T_b):
        raise CLIError(
            f"{len(T_a)} robot poses but {len(T_b)} tracker poses: the files must match one to "
            "one, or carry timestamps for pairing (--pair)."
        )
    if args.max_pairs is not None and len(T_a) > args.max_pairs:
        idx = np.linspace(0, len(T_a) - 1, args.max_pairs).round().astype(int)
        T_a, T_b = T_a[idx], T_b[idx]
    T_a, T_b = check_pose_pairs(T_a, T_b, min_count=3, names=("robot poses", "tracker poses"))

    stated = _noise_model(args)
    # Inverted after pairing: interpolation commutes with inversion only up to the metric, and
    # the stored poses are what was sampled.
    file_a = T_a if args.invert_robot else None
    file_b = T_b if args.invert_tracker else None
    if args.invert_robot:
        T_a = np.linalg.inv(T_a)
    if args.invert_tracker:
        T_b = np.linalg.inv(T_b)
    problem = _build_problem(args.setup, T_a, T_b, stated, file_a, file_b)
    return _solve(args, problem, pairing)


def _calibrate_streams(args, time_model, t_a, T_a, t_b, T_b):
    """``calibrate`` with a time model: the problem of ``hecal.from_streams``."""
    import hecal

    if t_a is None or t_b is None:
        raise CLIError("--time-model needs timestamps in both files (CSV with a t column).")
    import dataclasses

    noise = _noise_model(args)
    flip = {"pose": "reference", "reference": "pose"}
    # (T exp(xi))^-1 = exp(-xi) T^-1: an inverted stream carries the stated noise in the other
    # frame, exactly, whichever samples the pairing keeps
    if args.invert_robot:
        T_a = np.linalg.inv(T_a)
        noise = dataclasses.replace(noise, frame_A=flip[noise.frame_A])
    if args.invert_tracker:
        T_b = np.linalg.inv(T_b)
        noise = dataclasses.replace(noise, frame_B=flip[noise.frame_B])
    if args.time_offset == "auto":
        start = "auto"
    else:
        try:  # the CLI's offset is added to the tracker stamps: minus from_streams'
            start = -float(args.time_offset)
        except ValueError:
            raise CLIError(f"--time-offset {args.time_offset!r}: give seconds or 'auto'.") from None
    problem = hecal.from_streams(
        t_a,
        T_a,
        t_b,
        T_b,
        setup=args.setup,
        noise=noise,
        time_offset=start,
        time_model=time_model,
    )
    _log(
        args.quiet,
        f"paired the streams with a time model ({time_model}, start "
        f"{1e3 * problem.time_offset:+.1f} ms): {problem.n} pairs",
    )
    if args.max_pairs is not None and problem.n > args.max_pairs:
        problem = problem.subset(np.linspace(0, problem.n - 1, args.max_pairs).round().astype(int))
    pairing = {
        "n_pairs": problem.n,
        "time_model": time_model,
        "start_time_offset_s": problem.time_offset,
    }
    return _solve(args, problem, pairing)


def _timing_entry(est, setup: str) -> dict:
    """The result's ``timing``: offset (s, ms) and drift (1, ppm) with their standard
    deviations, their correlation, and the offset's correlation with X's translation."""
    C = np.asarray(est.joint_covariance, np.float64)
    k = C.shape[0] - 12
    sd = np.sqrt(np.diag(C))
    corr = C / np.outer(sd, sd)
    off, off_sd = float(est.time_offset), float(est.time_offset_std)
    dr, dr_sd = float(est.clock_drift), float(est.clock_drift_std)
    fX = FRAMES[setup][0]
    return {
        "time_model": est.time_model,
        "convention": "the sensor stamps an event at robot time t as t + time_offset + "
        "clock_drift (t - t_robot[0])",
        "time_offset_s": off,
        "time_offset_std_s": off_sd,
        "time_offset_ms": 1e3 * off,
        "time_offset_std_ms": 1e3 * off_sd,
        "clock_drift": dr,
        "clock_drift_std": dr_sd,
        "clock_drift_ppm": 1e6 * dr,
        "clock_drift_std_ppm": 1e6 * dr_sd,
        "correlation_offset_drift": float(corr[12, 13]) if k == 2 else None,
        f"correlation_offset_{fX}_translation": corr[12, :3].tolist(),
        "joint_covariance_layout": "(delta_X, delta_Z, time_offset s"
        + (", clock_drift)" if k == 2 else ")"),
        "joint_covariance": C.tolist(),
    }


def _solve(args, problem, pairing):
    """Calibrate ``problem`` and build the result (and the posterior when asked)."""
    import hecal

    q = args.quiet
    A, B, noise = np.asarray(problem.A), np.asarray(problem.B), problem.noise
    unknown_noise = bool(noise.is_unspecified)
    if unknown_noise and args.posterior:
        raise CLIError(
            "--posterior needs the sensor noise: pass --noise-rot-A/--noise-trans-A (robot) and "
            "--noise-rot-B/--noise-trans-B (tracker), in rad and m."
        )
    _log(q, f"calibrating {len(A)} pose pairs (closed form {args.method}, then ML)")
    est = hecal.calibrate(
        problem, method=args.method, robust=args.robust, on_degenerate=args.on_degenerate
    )
    body = est.to_dict(problem)
    report = ("converged", "identifiable", "rank", "unobservable", "chi2", "dof", "chi2_pvalue")
    result = {
        "format": RESULT_FORMAT,
        "hecal_command": "calibrate",
        "setup": args.setup,
        "method": args.method,
        "n_pairs": int(len(A)),
        **{k: body[k] for k in report},
        "robust": args.robust,
        "model": "A_k X = Z B_k on absolute poses, right-perturbation noise (hecal.ml.losses)",
        "noise": {
            "rot_A_rad": args.noise_rot_A,
            "trans_A_m": args.noise_trans_A,
            "rot_B_rad": args.noise_rot_B,
            "trans_B_m": args.noise_trans_B,
            "frame_A": args.noise_frame_A,
            "frame_B": args.noise_frame_B,
            "unknown": unknown_noise,
        },
        **{k: body[k] for k in ("transforms", "covariance", "covariance_layout", "residuals")},
    }
    if pairing is not None:
        result["pairing"] = pairing
    if est.time_model is not None and est.joint_covariance is not None:
        # the pairing's convention: seconds added to the tracker stamps (at the record's start)
        result["pairing"]["time_offset_s"] = -float(est.time_offset)
        result["pairing"]["time_offset_estimated"] = True
        result["timing"] = _timing_entry(est, args.setup)
        t = result["timing"]
        _log(
            q,
            f"time offset {t['time_offset_ms']:+.3f} +- {t['time_offset_std_ms']:.3f} ms, drift "
            f"{t['clock_drift_ppm']:+.2f} +- {t['clock_drift_std_ppm']:.2f} ppm",
        )
    if not result["converged"]:
        warnings.warn(
            "the refinement did not converge; the result is not the optimum.",
            RuntimeWarning,
            stacklevel=2,
        )
    post = None
    if args.posterior:
        from hecal.ml.bayes import posterior

        _log(q, f"emcee posterior, {args.posterior} samples")
        post = posterior(
            est,
            A,
            B,
            noise=noise,
            n_samples=args.posterior,
            seed=args.seed,
            sample_noise_scale=args.fit_noise_scale,
            progress=not q and sys.stderr.isatty(),
        )
        result["posterior"] = {
            "n_samples": int(post.tangent.shape[0]),
            "n_walkers": post.n_walkers,
            "n_steps": post.n_steps,
            "burn": post.burn,
            "acceptance_fraction": post.acceptance_fraction,
            "autocorr_time": post.autocorr_time.tolist(),
            "max_autocorr_time": float(np.max(post.autocorr_time)),
            "chain_too_short": post.chain_too_short,
            "covariance": post.covariance.tolist(),
        }
        if post.noise_scale is not None:
            ns = post.summary["noise_scale"]
            result["posterior"]["noise_scale"] = {k: float(v) for k, v in ns.items()}
        for name in ("X", "Z"):
            result["transforms"][name]["posterior"] = _posterior_entry(post.summary[name])
    return result, post


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hecal`` console script (and ``python -m hecal``)."""
    args = build_parser().parse_args(argv)
    # an application's warnings: one line each, no source line of ours
    warnings.formatwarning = lambda message, category, *_, **__: (
        f"hecal: warning: {message} ({category.__name__})\n"
    )
    import jax

    import hecal
    from robocal.cache import cache_disabled, use_compilation_cache

    # An application, not a library call: calibrate in double precision (the library itself
    # follows the dtype of its inputs).
    jax.config.update("jax_enable_x64", True)
    # The caches of compiled programs are on by default (robocal.cache): a new process then
    # loads its programs instead of tracing and compiling them (about 3 s instead of 30 s).
    if not (getattr(args, "no_cache", False) or cache_disabled()):
        use_compilation_cache(quiet=True)
    try:
        if args.command == "plan":
            from hecal.cli.plan import run as run_plan

            result = run_plan(args, read_poses, lambda msg: _log(args.quiet, msg))
            result = {"format": PLAN_FORMAT, **result}
            write_output(args.out, json.dumps(result, indent=2))
            _log(args.quiet, f"wrote {args.out}: {result['message']}")
            return 0
        result, post = calibrate(args)
        write_output(args.out, json.dumps(result, indent=2))
        _log(args.quiet, f"wrote {args.out}")
        if args.report is not None:
            from hecal.report import write_report

            write_report(args.report, result, None if post is None else post.tangent)
            _log(args.quiet, f"wrote {args.report}")
    except hecal.DegenerateMotionError as e:
        print(f"hecal: error: degenerate motion: {e}", file=sys.stderr)
        return EXIT_DEGENERATE
    except hecal.TimingNotObservableError as e:
        print(f"hecal: error: time offset not determined: {e}", file=sys.stderr)
        return EXIT_DEGENERATE
    except hecal.InconsistentDataError as e:
        print(f"hecal: error: inconsistent data: {e}", file=sys.stderr)
        return EXIT_INCONSISTENT
    except (ValueError, OSError) as e:
        # Bad input: a message that names the problem, no traceback.
        print(f"hecal: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
