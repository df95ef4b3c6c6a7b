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
  smoothing and friction model by blocked cross-validation), :mod:`dynid.overfitting` (the
  overfitting verdict by blocked cross-validation), :mod:`dynid.identification`
  (the result), :mod:`dynid.physical_fit`, :mod:`dynid.estimate` (:func:`identify`),
  :mod:`dynid.quasistatic` (:func:`identify_static`: logs without time, gravity and friction),
  :mod:`dynid.posterior`; :mod:`dynid.cli`.
"""

from typing import TYPE_CHECKING

# hecal first: it sets the XLA flag this jaxlib's results need before jax starts a backend
from hecal.lazy import attribute as _attribute

#: each public name and the module that defines it (imported when first read: hecal.lazy)
_EXPORTS = {
    "Robot": ".robot",
    "models": ".models",
    "robot_from_urdf": ".urdf",
    "robot_from_dh": ".dh",
    "robot_to_urdf": ".urdf",
    "base_parameters": ".base",
    "BaseParameters": ".base",
    "NormalEquations": ".lsq",
    "forward_kinematics": ".dynamics",
    "jacobian": ".dynamics",
    "inverse_dynamics": ".dynamics",
    "regressor": ".dynamics",
    "regressor_normal_equations": ".dynamics",
    "mass_matrix": ".dynamics",
    "gravity": ".dynamics",
    "coriolis": ".dynamics",
    "coriolis_matrix": ".dynamics",
    "forward_dynamics": ".dynamics",
    "normal_equations": ".lsq",
    "least_squares": ".lsq",
    "LeastSquares": ".lsq",
    "weighted_least_squares": ".lsq",
    "WeightedLeastSquares": ".lsq",
    "fourier_trajectory": ".excitation",
    "FourierTrajectory": ".excitation",
    "load_gaz_trajectory": ".excitation",
    "optimize_excitation": ".excitation",
    "ExcitationResult": ".excitation",
    "JointLog": ".log",
    "SamplingModel": ".log",
    "simulate_controller_log": ".log",
    "preprocess": ".samples",
    "estimate_torque_delay": ".samples",
    "Samples": ".samples",
    "identify": ".estimate",
    "identify_static": ".quasistatic",
    "Identification": ".identification",
    "NotExcitedError": ".problem",
    "TorqueUnitError": ".problem",
    "identification_setup": ".problem",
    "identification_posterior": ".posterior",
    "IdentificationPosterior": ".posterior",
    "FrictionModel": ".friction",
    "friction_model": ".friction",
    "relative_error": ".estimate",
    "rmse": ".estimate",
    "HighOrderResidual": ".residual",
    "ResidualFit": ".residual",
    "ResidualNotHelpfulWarning": ".residual",
    "OnlineResidual": ".residual",
    "online_residual": ".residual",
    "online_step": ".residual",
    "Transmission": ".transmission",
    "select_defaults": ".selection",
    "Selection": ".selection",
    "CrossValidation": ".overfitting",
    "cross_validate": ".overfitting",
}

if TYPE_CHECKING:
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
    from dynid.overfitting import CrossValidation, cross_validate
    from dynid.posterior import IdentificationPosterior, identification_posterior
    from dynid.problem import NotExcitedError, TorqueUnitError, identification_setup
    from dynid.quasistatic import identify_static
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

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    return _attribute(__name__, _EXPORTS, globals(), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
