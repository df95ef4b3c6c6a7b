"""``hecal plan``: the robot poses to take next, from a workspace or a candidate file.

    hecal plan --workspace ws.json --prior x.json --n 12 --out poses.json
    hecal plan --candidates candidates.json --prior x.json --target-deg 0.1 --target-mm 0.5 \\
        --out poses.json

``--prior``: the JSON ``hecal calibrate`` writes (its ``X``, ``Z``, setup and noise are used), or
``{"X": 4x4, "Z": 4x4}`` in m with ``--noise-*`` given here. Candidates come from one of:

* ``--workspace ws.json`` (``hecal.planning.workspace.workspace_from_dict``: a nominal pose, a cone
  and a box, and optionally the tracker's volume): generated and checked for visibility here, **not
  for reachability**: hecal has no robot model. The output says so; for the joint limits generate
  the candidates with ``python -m experiments candidates`` (damped least-squares IK of a
  ``dynid.Robot``, the TX90 by default) and pass them with ``--candidates``;
* ``--candidates FILE``: robot poses ``T_base_gripper`` in any format ``hecal calibrate`` reads.

``--taken FILE`` (robot poses already taken) continues a plan. Output JSON: the planned poses
(4x4, m) in order, their indices among the candidates, the predicted standard deviations of X
(mm, deg) after each, the plan in words, and what was checked; ``--poses-out FILE`` also writes
the poses alone as a JSON list of 4x4 matrices (``hecal.data.io.write_pose_json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

__all__ = ["add_parser", "run"]


def add_parser(sub) -> argparse.ArgumentParser:
    """Add the ``plan`` subcommand to the ``hecal`` parser's subparsers."""
    p = sub.add_parser("plan", help="plan the robot poses that determine X best")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--workspace", type=Path, help="workspace JSON (cone, box, tracker volume)")
    src.add_argument("--candidates", type=Path, help="candidate robot poses T_base_gripper")
    p.add_argument("--prior", required=True, type=Path, help="hecal calibrate's JSON or {X, Z}")
    p.add_argument("--n", type=int, default=12, help="poses to plan (the most, with a target)")
    p.add_argument(
        "--criterion",
        choices=("d", "a", "e", "rotation", "translation", "balanced"),
        default="d",
        help="hecal.planning.design.CRITERIA (balanced: both blocks of X, each near its own best)",
    )
    p.add_argument("--of", choices=("X", "XZ"), default="X", help="the criterion of X or X and Z")
    p.add_argument("--exchange", action="store_true", help="refine by Fedorov's exchange")
    p.add_argument("--target-deg", type=float, default=None, help="target std of X's rotation")
    p.add_argument("--target-mm", type=float, default=None, help="target std of X's translation")
    p.add_argument("--taken", type=Path, default=None, help="robot poses already taken")
    p.add_argument("--units", choices=("m", "mm"), default="m", help="translation units of files")
    p.add_argument("--quat-order", choices=("xyzw", "wxyz"), default="xyzw")
    p.add_argument("--setup", choices=("eye_to_hand", "eye_in_hand", "robot_world"), default=None)
    for side, what in (("A", "robot"), ("B", "tracker")):
        p.add_argument(f"--noise-rot-{side}", type=float, default=None, help=f"{what}, rad")
        p.add_argument(f"--noise-trans-{side}", type=float, default=None, help=f"{what}, m")
    p.add_argument("--out", required=True, type=Path, help="result JSON")
    p.add_argument("--poses-out", type=Path, default=None, help="planned poses, JSON 4x4 list")
    p.add_argument("--quiet", action="store_true")
    from robocal.cache import add_cache_argument

    add_cache_argument(p)
    return p


def _prior(args):
    """``(X, Z, setup, NoiseModel)`` from the prior file and the options."""
    from hecal.ml.noise import NoiseModel

    try:
        doc = json.loads(args.prior.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"--prior {args.prior}: {e}") from None
    if "transforms" in doc:  # hecal calibrate's output
        X = np.asarray(doc["transforms"]["X"]["matrix"], float)
        Z = np.asarray(doc["transforms"]["Z"]["matrix"], float)
        setup = doc.get("setup", "eye_to_hand")
        nz = doc.get("noise", {})
        stated = [nz.get(k) for k in ("rot_A_rad", "trans_A_m", "rot_B_rad", "trans_B_m")]
    elif "X" in doc and "Z" in doc:
        X, Z = np.asarray(doc["X"], float), np.asarray(doc["Z"], float)
        setup, stated = "eye_to_hand", [None] * 4
    else:
        raise ValueError(
            f'--prior {args.prior}: expected the JSON of hecal calibrate or {{"X": 4x4, '
            '"Z": 4x4}} (m).'
        )
    setup = args.setup or setup
    given = [args.noise_rot_A, args.noise_trans_A, args.noise_rot_B, args.noise_trans_B]
    vals = [g if g is not None else s for g, s in zip(given, stated, strict=True)]
    if any(v is None or np.ndim(v) != 0 for v in vals) or not any(vals):
        raise ValueError(
            "plan needs the noise of the poses: --noise-rot-A, --noise-trans-A, --noise-rot-B, "
            "--noise-trans-B (rad, m; scalars), or a --prior from hecal calibrate with a stated "
            "noise model."
        )
    return X, Z, setup, NoiseModel(*vals)


def _nulls(a: np.ndarray) -> list:
    return [[float(v) if np.isfinite(v) else None for v in row] for row in a]


def run(args, read_poses, log) -> dict:
    """Plan (see the module docstring); returns the result written to ``--out``."""
    from hecal.data.io import write_pose_json
    from hecal.planning.design import plan_poses
    from hecal.planning.workspace import candidate_poses, workspace_from_dict

    X, Z, setup, noise = _prior(args)
    checked = []
    if args.workspace is not None:
        try:
            doc = json.loads(args.workspace.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"--workspace {args.workspace}: {e}") from None
        if "T_base_nominal" not in doc and "q_nominal" in doc:
            raise ValueError(
                "--workspace gives the nominal posture as joint angles (q_nominal): hecal has no "
                "robot model to turn them into a pose. Run python -m experiments candidates "
                "--workspace ... (inverse kinematics and joint limits) and pass its output with "
                "--candidates."
            )
        view_ok = setup == "eye_to_hand"
        ws, view, opts = workspace_from_dict(doc, X if view_ok else None, Z if view_ok else None)
        cand = candidate_poses(ws, view, None, **opts)
        checked.append("visibility" if view is not None else "no visibility model given")
        checked.append(
            "reachability NOT checked (hecal has no robot model; generate the candidates with "
            "python -m experiments candidates for the joint limits)"
        )
        T = cand.T_base_gripper
        log(f"{cand.summary()}")
    else:
        _, T = read_poses(args.candidates, None, args.quat_order, args.units)
        checked.append(f"candidates from {args.candidates} (checked by whatever produced them)")
    taken = None
    if args.taken is not None:
        _, taken = read_poses(args.taken, None, args.quat_order, args.units)
    target = None
    if (args.target_deg is None) != (args.target_mm is None):
        raise ValueError("give both --target-deg and --target-mm, or neither.")
    if args.target_deg is not None:
        target = (np.deg2rad(args.target_deg), args.target_mm / 1e3)
    n = min(args.n, len(T))
    log(f"planning {n} of {len(T)} candidates (criterion {args.criterion})")
    plan = plan_poses(
        T,
        X,
        Z,
        noise,
        n,
        setup=setup,
        criterion=args.criterion,
        of=args.of,
        taken=taken,
        exchange=args.exchange,
        target_std=target,
    )
    poses = T[plan.indices]
    if args.poses_out is not None:
        write_pose_json(args.poses_out, poses)
    return {
        "hecal_command": "plan",
        "setup": setup,
        "criterion": args.criterion,
        "of": args.of,
        "n_candidates": int(len(T)),
        "checked": checked,
        "indices": plan.indices.tolist(),
        "poses": poses.tolist(),
        # JSON has no infinity: an unobservable direction's std is null
        "std_X_translation_mm": _nulls(1e3 * plan.std[:, :3]),
        "std_X_rotation_deg": _nulls(np.rad2deg(plan.std[:, 3:6])),
        "reached": plan.reached,
        "message": plan.message,
        "weak_direction": plan.weak,
    }
