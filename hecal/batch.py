"""hecal.batch: the array layer under ``hecal.calibrate``, for ``jit``, ``vmap`` and the sweeps.

Everything here takes stacks of 4x4 poses (``(..., N, 4, 4)``, metres and radians) and a
``hecal.NoiseModel`` instead of a ``hecal.Problem``, so that many problems run as one program:

* closed forms, checked once and vmapped over every batch axis: :func:`solve_axxb` (``A_ij X =
  X B_ij``), :func:`solve_axzb` (``A_i X = Z B_i``), :func:`relative_motions` and the method and
  pair-scheme names :data:`AXXB_METHODS`, :data:`AXZB_METHODS`, :data:`PAIR_SCHEMES`; unchecked,
  for use inside a traced trial: :func:`closed_forms` (every method at once),
  :func:`axzb_closed_form` (one AX = ZB method, optionally weighted) and :func:`z_from_x`;
* maximum-likelihood refinement on SE(3): :func:`refine_arrays` (one problem, any solver),
  :func:`refine_fast` (the fused chord solver), :func:`refine_batch` (many problems, padded to a
  size bucket) and :func:`refine_time` (with the clock offset and drift);
* the Cramer-Rao bound and the covariance of an information matrix: :func:`crlb_arrays`,
  :func:`information_factors`, :func:`covariance_from_information`;
* the residuals of the likelihood: :func:`absolute_residuals`, :func:`motion_residuals`,
  :func:`whitened_residuals`;
* the input checks the user's path runs first: :func:`check_poses`, :func:`check_pose_pairs`,
  :func:`check_observability`;
* simulated data for the sweeps: :func:`random_pose`, :func:`perturb`, :func:`sample_problem`,
  :func:`sample_streams`, :func:`expected_sensor_poses`; the time model of two streams and its
  start, :func:`build_time_model`, :func:`estimate_time_offset`; the per-candidate information
  of the planner, :func:`candidate_information`.

The math of each is in its own module's docstring (``hecal.closed_form``, ``hecal.ml``).
"""

from hecal.checks.diagnostics import check_observability as check_observability
from hecal.closed_form.axzb import solve as axzb_closed_form  # the unchecked kernel
from hecal.closed_form.axzb import z_from_x as z_from_x
from hecal.closed_form.solvers import AXXB_METHODS as AXXB_METHODS
from hecal.closed_form.solvers import AXZB_METHODS as AXZB_METHODS
from hecal.closed_form.solvers import PAIR_SCHEMES as PAIR_SCHEMES
from hecal.closed_form.solvers import closed_forms as closed_forms
from hecal.closed_form.solvers import relative_motions as relative_motions
from hecal.closed_form.solvers import solve_axxb as solve_axxb
from hecal.closed_form.solvers import solve_axzb as solve_axzb
from hecal.data.pairing import estimate_time_offset as estimate_time_offset
from hecal.data.synthetic import perturb as perturb
from hecal.data.synthetic import random_pose as random_pose
from hecal.data.synthetic import sample_problem as sample_problem
from hecal.data.synthetic import sample_streams as sample_streams
from hecal.data.timing import build_time_model as build_time_model
from hecal.ml.bound import covariance_from_information as covariance_from_information
from hecal.ml.bound import crlb_arrays as crlb_arrays
from hecal.ml.bound import information_factors as information_factors
from hecal.ml.losses import absolute_residuals as absolute_residuals
from hecal.ml.losses import motion_residuals as motion_residuals
from hecal.ml.losses import whitened_residuals as whitened_residuals
from hecal.ml.refine import refine_arrays as refine_arrays
from hecal.ml.refine import refine_batch as refine_batch
from hecal.ml.refine import refine_fast as refine_fast
from hecal.ml.refine import refine_time as refine_time
from hecal.planning.design import candidate_information as candidate_information
from hecal.planning.design import expected_sensor_poses as expected_sensor_poses
from robocal.lie import check_pose_pairs as check_pose_pairs
from robocal.lie import check_poses as check_poses

__all__ = [
    "AXXB_METHODS",
    "AXZB_METHODS",
    "PAIR_SCHEMES",
    "absolute_residuals",
    "axzb_closed_form",
    "build_time_model",
    "candidate_information",
    "check_observability",
    "check_pose_pairs",
    "check_poses",
    "closed_forms",
    "covariance_from_information",
    "crlb_arrays",
    "estimate_time_offset",
    "expected_sensor_poses",
    "information_factors",
    "motion_residuals",
    "perturb",
    "random_pose",
    "refine_arrays",
    "refine_batch",
    "refine_fast",
    "refine_time",
    "relative_motions",
    "sample_problem",
    "sample_streams",
    "solve_axxb",
    "solve_axzb",
    "whitened_residuals",
    "z_from_x",
]
