"""hecal: hand-eye (AX = XB) and robot-world (AX = ZB) calibration in JAX.

Frames (``docs/conventions.md``): ``{r}`` robot base, ``{h}`` hand / flange, ``{c}`` tracker
(camera), ``{e}`` marker cluster. ``A_i = T_r_h(i)``, ``B_i = T_c_e(i)``, ``X = T_h_e``,
``Z = T_r_c``, and ``A_i X = Z B_i``; relative motions satisfy ``A_ij X = X B_ij``.

The path: ``problem = hecal.eye_to_hand(T_base_gripper, T_cam_target, noise=...)`` (or
``eye_in_hand``, ``robot_world``, ``from_motions``, ``from_streams``), then
``est = hecal.calibrate(problem)``, an ``hecal.Estimate``; ``hecal.crlb(problem, X, Z)``,
``hecal.posterior(est, problem)``, ``hecal.diagnose(problem)``; ``hecal.plan_poses`` and
``hecal.OnlineCalibration`` for choosing poses; the readers and writers of pose files. The array
layer under it, for ``jit`` / ``vmap`` and the sweeps, is :mod:`hecal.batch`.

The stages, one folder each: ``hecal.data`` (readers, pairing, the time model, synthetic poses),
``hecal.closed_form``, ``hecal.checks`` (motion diagnostics, the convention guard), ``hecal.ml``
(noise, losses, refinement, bound, posterior), ``hecal.planning``, ``hecal.cli``; the user's
objects beside them (``problem``, ``calibration``, ``estimate``, ``online``, ``errors``,
``report``). The SO(3)/SE(3) kernels and the runtime are the floor, :mod:`robocal`.
"""

from typing import TYPE_CHECKING

# before anything imports jax's backend: an XLA flag that this jaxlib's results need
from robocal.runtime import configure_xla as _configure_xla

_configure_xla()

from robocal.lazy import getattr_of as _getattr_of

#: each public name and the module that defines it (imported when first read: robocal.lazy)
_EXPORTS = {
    "MotionDiagnostics": ".checks.diagnostics",
    "motion_diagnostics": ".checks.diagnostics",
    "read_pose_csv": ".data.io",
    "write_pose_csv": ".data.io",
    "read_pose_json": ".data.io",
    "write_pose_json": ".data.io",
    "read_pose_numpy": ".data.io",
    "write_pose_numpy": ".data.io",
    "to_opencv": ".data.io",
    "from_opencv": ".data.io",
    "pair_streams": ".data.pairing",
    "calibrate_hand_eye": ".closed_form.solvers",
    "Problem": ".problem",
    "eye_in_hand": ".problem",
    "eye_to_hand": ".problem",
    "robot_world": ".problem",
    "from_motions": ".problem",
    "from_streams": ".problem",
    "calibrate": ".calibration",
    "Estimate": ".estimate",
    "diagnose": ".checks.guard",
    "Diagnosis": ".checks.guard",
    "DegenerateMotionError": ".errors",
    "InconsistentDataError": ".errors",
    "NotIdentifiableWarning": ".errors",
    "NoiseOverstatedWarning": ".errors",
    "ModelMismatchWarning": ".calibration",
    "screw_consistency": ".checks.consistency",
    "ScrewConsistency": ".checks.consistency",
    "NoiseModel": ".ml.noise",
    "crlb": ".uncertainty",
    "posterior": ".uncertainty",
    "Posterior": ".ml.bayes",
    "ChainTooShortWarning": "robocal.mcmc",
    "Plan": ".planning.design",
    "plan_poses": ".planning.design",
    "OnlineCalibration": ".online",
    "Workspace": ".planning.workspace",
    "TrackerView": ".planning.workspace",
    "Candidates": ".planning.workspace",
    "candidate_poses": ".planning.workspace",
    "workspace_from_dict": ".planning.workspace",
    "TimeModel": ".data.timing",
    "TimingNotObservableError": ".errors",
}

if TYPE_CHECKING:
    from robocal.mcmc import ChainTooShortWarning
    from hecal.calibration import calibrate, ModelMismatchWarning
    from hecal.checks.consistency import screw_consistency, ScrewConsistency
    from hecal.checks.diagnostics import motion_diagnostics, MotionDiagnostics
    from hecal.checks.guard import diagnose, Diagnosis
    from hecal.closed_form.solvers import calibrate_hand_eye
    from hecal.data.io import (
        from_opencv,
        read_pose_csv,
        read_pose_json,
        read_pose_numpy,
        to_opencv,
        write_pose_csv,
        write_pose_json,
        write_pose_numpy,
    )
    from hecal.data.pairing import pair_streams
    from hecal.data.timing import TimeModel
    from hecal.errors import (
        DegenerateMotionError,
        InconsistentDataError,
        NoiseOverstatedWarning,
        NotIdentifiableWarning,
        TimingNotObservableError,
    )
    from hecal.estimate import Estimate
    from hecal.ml.bayes import Posterior
    from hecal.ml.noise import NoiseModel
    from hecal.online import OnlineCalibration
    from hecal.planning.design import Plan, plan_poses
    from hecal.planning.workspace import (
        candidate_poses,
        Candidates,
        TrackerView,
        Workspace,
        workspace_from_dict,
    )
    from hecal.problem import (
        eye_in_hand,
        eye_to_hand,
        from_motions,
        from_streams,
        Problem,
        robot_world,
    )
    from hecal.uncertainty import crlb, posterior

__all__ = list(_EXPORTS)


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
