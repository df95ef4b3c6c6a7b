"""hecal: hand-eye (AX = XB) and robot-world (AX = ZB) calibration in JAX.

Frames (``docs/conventions.md``): ``{r}`` robot base, ``{h}`` hand / flange, ``{c}`` tracker
(camera), ``{e}`` marker cluster. ``A_i = T_r_h(i)``, ``B_i = T_c_e(i)``, ``X = T_h_e``,
``Z = T_r_c``, and ``A_i X = Z B_i``; relative motions satisfy ``A_ij X = X B_ij``.

The path: ``problem = hecal.eye_to_hand(T_base_gripper, T_cam_target, noise=...)`` (or
``eye_in_hand``, ``robot_world``, ``from_motions``, ``from_streams``), then
``est = hecal.calibrate(problem)``, an ``hecal.Estimate``; ``hecal.crlb(problem, X, Z)``,
``hecal.posterior(est, problem)``. The array layer under it (``solve_axxb``, ``solve_axzb``,
``hecal.ml``) is for ``jit`` / ``vmap``.
"""

from . import lie, se3, synthetic
from .lie import check_pose_pairs, check_poses

# --- closed form ------------------------------------------------------------------------------
from . import diagnostics
from .diagnostics import MotionDiagnostics, check_observability, motion_diagnostics
from . import io, pairing
from .io import (
    from_opencv,
    read_pose_csv,
    read_pose_json,
    read_pose_numpy,
    to_opencv,
    write_pose_csv,
    write_pose_json,
    write_pose_numpy,
)
from .pairing import estimate_time_offset, interpolate_poses, pair_streams
from . import axxb, axzb, closed_form
from .closed_form import (
    AXXB_METHODS,
    AXZB_METHODS,
    PAIR_SCHEMES,
    calibrate_hand_eye,
    relative_motions,
    solve_axxb,
    solve_axzb,
)

# --- the problem path -----------------------------------------------------------------------
from . import calibration, errors, estimate, guard, problem
from .errors import DegenerateMotionError, InconsistentDataError, NotIdentifiableWarning
from .problem import Problem, eye_in_hand, eye_to_hand, from_motions, from_streams, robot_world
from .estimate import Estimate
from .guard import Diagnosis, diagnose
from .calibration import ModelMismatchWarning, calibrate
from . import screw
from .screw import ScrewConsistency, screw_consistency

# --- refinement and uncertainty --------------------------------------------------------------
from . import losses, noise, robust
from .noise import NoiseModel
from . import bound, mcmc, ml, sampling
from .bound import crlb, crlb_arrays
from .ml import refine_arrays, refine_batch, refine_fast
from .mcmc import ChainTooShortWarning
from .sampling import Posterior, posterior

# --- pose planning and online calibration ----------------------------------------------------
from . import online, planning, workspace
from .online import OnlineCalibration
from .planning import Plan, plan_poses
from .workspace import Candidates, TrackerView, Workspace, candidate_poses

# --- the time model between two streams -----------------------------------------------------
from . import timing
from .errors import TimingNotObservableError
from .pairing import PoseSpline
from .timing import TIME_MODELS, TimeModel

__all__ = [
    "lie",
    "se3",
    "synthetic",
    "check_poses",
    "check_pose_pairs",
    # --- closed form
    "diagnostics",
    "MotionDiagnostics",
    "motion_diagnostics",
    "check_observability",
    "io",
    "pairing",
    "read_pose_csv",
    "write_pose_csv",
    "read_pose_json",
    "write_pose_json",
    "read_pose_numpy",
    "write_pose_numpy",
    "to_opencv",
    "from_opencv",
    "interpolate_poses",
    "pair_streams",
    "estimate_time_offset",
    "axxb",
    "axzb",
    "closed_form",
    "solve_axxb",
    "solve_axzb",
    "AXXB_METHODS",
    "AXZB_METHODS",
    "PAIR_SCHEMES",
    "calibrate_hand_eye",
    "relative_motions",
    # --- the problem path
    "calibration",
    "errors",
    "estimate",
    "guard",
    "problem",
    "Problem",
    "eye_in_hand",
    "eye_to_hand",
    "robot_world",
    "from_motions",
    "from_streams",
    "calibrate",
    "Estimate",
    "diagnose",
    "Diagnosis",
    "DegenerateMotionError",
    "InconsistentDataError",
    "NotIdentifiableWarning",
    "ModelMismatchWarning",
    "screw",
    "screw_consistency",
    "ScrewConsistency",
    # --- refinement and uncertainty
    "losses",
    "noise",
    "robust",
    "NoiseModel",
    "crlb",
    "crlb_arrays",
    "refine_arrays",
    "refine_fast",
    "refine_batch",
    "posterior",
    "Posterior",
    "bound",
    "mcmc",
    "ml",
    "sampling",
    "ChainTooShortWarning",
    # --- pose planning and online calibration
    "planning",
    "online",
    "workspace",
    "Plan",
    "plan_poses",
    "OnlineCalibration",
    "Workspace",
    "TrackerView",
    "Candidates",
    "candidate_poses",
    # --- the time model between two streams
    "timing",
    "TimeModel",
    "TIME_MODELS",
    "PoseSpline",
    "TimingNotObservableError",
]
