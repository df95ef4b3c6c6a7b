"""dynid: robot models, the dynamic regressor ``tau = W(q, qd, qdd) p``, base parameters and
identification from asynchronously sampled joint logs, in JAX.

Inertial parameters per link, about the link frame origin (Pinocchio's order):
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]``, then per joint optional rotor
inertia and friction (viscous, Coulomb, offset).

Modules, bottom layer first (each imports only modules of its own or earlier bullets, never
later ones; tests/test_layers.py checks that the imports form no cycle):

* :mod:`dynid.inertia` inertial algebra and poses (numpy); :mod:`dynid.physical` log-Cholesky
  coordinates; :mod:`dynid.transmission` gear ratios and coupling of the motors;
  :mod:`dynid.friction` friction columns; :mod:`dynid.hac` the covariance of least squares
  for residuals correlated in time; :mod:`dynid.lsq` normal equations and (weighted) least
  squares;
* :mod:`dynid.kernels` single-sample kernels, :mod:`dynid.chain` the serial-chain fast path,
  :mod:`dynid.dynamics` the batched functions; :mod:`dynid.robot` the model (:class:`Robot`);
* loaders: :mod:`dynid.tree`, :mod:`dynid.urdf`, :mod:`dynid.dh`, :mod:`dynid.models`;
* :mod:`dynid.base` base parameters; :mod:`dynid.excitation`, :mod:`dynid.log`,
  :mod:`dynid.samples` (preprocessing);
* identification: :mod:`dynid.problem` (setup, regressor, checks), :mod:`dynid.residual` (a
  high-order neural residual beside the rigid body), :mod:`dynid.selection` (cutoff, Coulomb
  smoothing and friction model by blocked cross-validation), :mod:`dynid.identification`
  (the result), :mod:`dynid.physical_fit`, :mod:`dynid.estimate` (:func:`identify`),
  :mod:`dynid.posterior`; :mod:`dynid.cli`.
"""

# --- models, kinematics, dynamics, regressor, base parameters (issue 4) ----------------------
from dynid import models
from dynid.base import BaseParameters, base_parameters
from dynid.dh import robot_from_dh
from dynid.dynamics import (
    coriolis,
    coriolis_matrix,
    forward_dynamics,
    forward_kinematics,
    gravity,
    inverse_dynamics,
    jacobian,
    mass_matrix,
    regressor,
    regressor_normal_equations,
)
from dynid.lsq import (
    LeastSquares,
    NormalEquations,
    WeightedLeastSquares,
    least_squares,
    normal_equations,
    weighted_least_squares,
)
from dynid.robot import Robot
from dynid.urdf import robot_from_urdf, robot_to_urdf

# isort: split
# --- excitation, logs, preprocessing, identification (issue 5) -------------------------------
from dynid.estimate import identify, relative_error, rmse
from dynid.excitation import (
    ExcitationResult,
    FourierTrajectory,
    fourier_trajectory,
    load_gaz_trajectory,
    optimize_excitation,
)
from dynid.friction import FrictionModel, friction_model
from dynid.identification import Identification
from dynid.log import JointLog, SamplingModel, simulate_controller_log
from dynid.posterior import IdentificationPosterior, identification_posterior
from dynid.problem import NotExcitedError, identification_setup
from dynid.residual import (
    HighOrderResidual,
    OnlineResidual,
    ResidualFit,
    ResidualNotHelpfulWarning,
    online_residual,
    online_step,
)
from dynid.samples import Samples, estimate_torque_delay, preprocess
from dynid.selection import Selection, select_defaults
from dynid.transmission import Transmission

__all__ = [
    # --- issue 4
    "Robot",
    "models",
    "robot_from_urdf",
    "robot_from_dh",
    "robot_to_urdf",
    "base_parameters",
    "BaseParameters",
    "NormalEquations",
    "forward_kinematics",
    "jacobian",
    "inverse_dynamics",
    "regressor",
    "regressor_normal_equations",
    "mass_matrix",
    "gravity",
    "coriolis",
    "coriolis_matrix",
    "forward_dynamics",
    "normal_equations",
    "least_squares",
    "LeastSquares",
    "weighted_least_squares",
    "WeightedLeastSquares",
    # --- issue 5
    "fourier_trajectory",
    "FourierTrajectory",
    "load_gaz_trajectory",
    "optimize_excitation",
    "ExcitationResult",
    "JointLog",
    "SamplingModel",
    "simulate_controller_log",
    "preprocess",
    "estimate_torque_delay",
    "Samples",
    "identify",
    "Identification",
    "NotExcitedError",
    "identification_setup",
    "identification_posterior",
    "IdentificationPosterior",
    "FrictionModel",
    "friction_model",
    "relative_error",
    "rmse",
    # --- the high-order neural residual
    "HighOrderResidual",
    "ResidualFit",
    "ResidualNotHelpfulWarning",
    "OnlineResidual",
    "online_residual",
    "online_step",
    # --- motors, gears and coupled wrists
    "Transmission",
    # --- defaults chosen by blocked cross-validation
    "select_defaults",
    "Selection",
]
