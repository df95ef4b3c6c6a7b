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

from typing import TYPE_CHECKING

# before anything imports jax's backend: an XLA flag that this jaxlib's results need
from .runtime import configure_xla as _configure_xla

_configure_xla()

from .lazy import attribute as _attribute

#: each public name and the module that defines it (imported when first read: hecal.lazy)
_EXPORTS = {
    "lie": ".lie",
    "se3": ".se3",
    "synthetic": ".synthetic",
    "check_poses": ".lie",
    "check_pose_pairs": ".lie",
    "diagnostics": ".diagnostics",
    "MotionDiagnostics": ".diagnostics",
    "motion_diagnostics": ".diagnostics",
    "check_observability": ".diagnostics",
    "io": ".io",
    "pairing": ".pairing",
    "read_pose_csv": ".io",
    "write_pose_csv": ".io",
    "read_pose_json": ".io",
    "write_pose_json": ".io",
    "read_pose_numpy": ".io",
    "write_pose_numpy": ".io",
    "to_opencv": ".io",
    "from_opencv": ".io",
    "interpolate_poses": ".pairing",
    "pair_streams": ".pairing",
    "estimate_time_offset": ".pairing",
    "axxb": ".axxb",
    "axzb": ".axzb",
    "closed_form": ".closed_form",
    "solve_axxb": ".closed_form",
    "solve_axzb": ".closed_form",
    "AXXB_METHODS": ".closed_form",
    "AXZB_METHODS": ".closed_form",
    "PAIR_SCHEMES": ".closed_form",
    "calibrate_hand_eye": ".closed_form",
    "relative_motions": ".closed_form",
    "calibration": ".calibration",
    "errors": ".errors",
    "estimate": ".estimate",
    "guard": ".guard",
    "problem": ".problem",
    "Problem": ".problem",
    "eye_in_hand": ".problem",
    "eye_to_hand": ".problem",
    "robot_world": ".problem",
    "from_motions": ".problem",
    "from_streams": ".problem",
    "calibrate": ".calibration",
    "Estimate": ".estimate",
    "diagnose": ".guard",
    "Diagnosis": ".guard",
    "DegenerateMotionError": ".errors",
    "InconsistentDataError": ".errors",
    "NotIdentifiableWarning": ".errors",
    "NoiseOverstatedWarning": ".errors",
    "ModelMismatchWarning": ".calibration",
    "screw": ".screw",
    "screw_consistency": ".screw",
    "ScrewConsistency": ".screw",
    "losses": ".losses",
    "noise": ".noise",
    "robust": ".robust",
    "NoiseModel": ".noise",
    "crlb": ".bound",
    "crlb_arrays": ".bound",
    "refine_arrays": ".ml",
    "refine_fast": ".ml",
    "refine_batch": ".ml",
    "posterior": ".sampling",
    "Posterior": ".sampling",
    "bound": ".bound",
    "mcmc": ".mcmc",
    "ml": ".ml",
    "sampling": ".sampling",
    "ChainTooShortWarning": ".mcmc",
    "planning": ".planning",
    "online": ".online",
    "workspace": ".workspace",
    "Plan": ".planning",
    "plan_poses": ".planning",
    "OnlineCalibration": ".online",
    "Workspace": ".workspace",
    "TrackerView": ".workspace",
    "Candidates": ".workspace",
    "candidate_poses": ".workspace",
    "timing": ".timing",
    "TimeModel": ".timing",
    "TIME_MODELS": ".timing",
    "PoseSpline": ".pairing",
    "TimingNotObservableError": ".errors",
}

if TYPE_CHECKING:
    from . import lie, se3, synthetic
    from .lie import check_pose_pairs, check_poses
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
    from . import calibration, errors, estimate, guard, problem
    from .errors import (
        DegenerateMotionError,
        InconsistentDataError,
        NoiseOverstatedWarning,
        NotIdentifiableWarning,
    )
    from .problem import Problem, eye_in_hand, eye_to_hand, from_motions, from_streams, robot_world
    from .estimate import Estimate
    from .guard import Diagnosis, diagnose
    from .calibration import ModelMismatchWarning, calibrate
    from . import screw
    from .screw import ScrewConsistency, screw_consistency
    from . import losses, noise, robust
    from .noise import NoiseModel
    from . import bound, mcmc, ml, sampling
    from .bound import crlb, crlb_arrays
    from .ml import refine_arrays, refine_batch, refine_fast
    from .mcmc import ChainTooShortWarning
    from .sampling import Posterior, posterior
    from . import online, planning, workspace
    from .online import OnlineCalibration
    from .planning import Plan, plan_poses
    from .workspace import Candidates, TrackerView, Workspace, candidate_poses
    from . import timing
    from .errors import TimingNotObservableError
    from .pairing import PoseSpline
    from .timing import TIME_MODELS, TimeModel

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    return _attribute(__name__, _EXPORTS, globals(), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
