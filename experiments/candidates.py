"""``python -m experiments candidates``: candidate robot poses for ``hecal plan``.

A workspace about a nominal posture (``hecal.workspace_from_dict``'s JSON), the poses of it the
tracker sees, and of those the ones the robot reaches within its joint limits
(``dynid.dynamics.ik``'s inverse kinematics). It joins hecal and dynid, so it lives in the
layer above both.

    python -m experiments candidates --workspace ws.json --prior x.json --out cand.json
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def add_parser(subparsers) -> None:
    """The ``candidates`` sub-command's arguments."""
    cand = subparsers.add_parser(
        "candidates",
        help="candidate robot poses for 'hecal plan': a workspace about a nominal posture, "
        "visible to the tracker, reached within the joint limits (inverse kinematics)",
    )
    cand.add_argument("--workspace", required=True, help="workspace JSON (hecal plan's format)")
    cand.add_argument("--prior", default=None, help="hecal calibrate's JSON or {X, Z} (tracker)")
    cand.add_argument("--urdf", default=None, help="robot description (default: the TX90)")
    cand.add_argument("--frame", default="flange", help="the gripper frame of the robot")
    cand.add_argument("--margin-deg", type=float, default=0.0, help="distance from the limits")
    cand.add_argument("--out", required=True, help="accepted poses, JSON list of 4x4 (m)")
    cand.add_argument("--rejected", default=None, help="JSON of each refused pose and why")
    cand.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    """Write the candidates of ``args.workspace`` that the robot reaches (see the module)."""
    import json

    import dynid
    import hecal

    doc = json.loads(Path(args.workspace).read_text())
    robot = dynid.robot_from_urdf(args.urdf) if args.urdf else dynid.models.tx90()
    if "q_nominal" not in doc:
        raise ValueError(
            "--workspace needs q_nominal, the nominal posture (rad, one per joint), to start the "
            "inverse kinematics from."
        )
    q0 = np.asarray(doc["q_nominal"], float)
    if "T_base_nominal" not in doc:
        doc["T_base_nominal"] = np.asarray(robot.frame_pose(q0, args.frame)).tolist()
    X = Z = None
    if args.prior:
        prior = json.loads(Path(args.prior).read_text())
        if "transforms" in prior:
            X, Z = prior["transforms"]["X"]["matrix"], prior["transforms"]["Z"]["matrix"]
        else:
            X, Z = prior["X"], prior["Z"]
    ws, view, opts = hecal.workspace_from_dict(doc, X, Z)
    reach = dynid.Reachability(robot, q0, frame=args.frame, margin=np.deg2rad(args.margin_deg))
    cand = hecal.candidate_poses(ws, view, reach, **opts)
    hecal.write_pose_json(args.out, cand.T_base_gripper)
    if args.rejected:
        refused = [
            {"pose": T.tolist(), "reason": r}
            for T, r in zip(cand.generated, cand.reasons, strict=True)
            if r
        ]
        Path(args.rejected).write_text(json.dumps(refused, indent=1))
    if not args.quiet:
        print(f"{cand.summary()}; wrote {args.out}", file=sys.stderr)
    return 0
