"""dynid: robot models, the dynamic regressor ``tau = W(q, qd, qdd) p``, base parameters and
identification from asynchronously sampled joint logs, in JAX.

Inertial parameters per link, about the link frame origin (Pinocchio's order):
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]``, then per joint optional rotor
inertia and friction (viscous, Coulomb, offset).

Modules, bottom layer first (each imports only modules of its own or earlier bullets, never
later ones; tests/test_layers.py checks that the imports form no cycle):

* :mod:`dynid.model.inertia` inertial algebra and poses (numpy); :mod:`dynid.model.physical`
  log-Cholesky coordinates; :mod:`dynid.model.transmission` gear ratios and coupling of the motors;
  :mod:`dynid.model.friction` friction columns; :mod:`robocal.hac` the covariance of least squares
  for residuals correlated in time; :mod:`robocal.lsq` normal equations and (weighted) least
  squares;
* :mod:`dynid.dynamics.kernels` single-sample kernels, :mod:`dynid.dynamics.chain` the serial-chain
  fast path, :mod:`dynid.dynamics.batched` the batched functions; :mod:`dynid.model.robot` the model
  (:class:`Robot`);
* loaders: :mod:`dynid.model.tree`, :mod:`dynid.model.urdf`, :mod:`dynid.model.dh`,
  :mod:`dynid.models`;
* :mod:`dynid.model.base` base parameters; :mod:`dynid.data.excitation`, :mod:`dynid.data.log`,
  :mod:`dynid.data.samples` (preprocessing);
* identification: :mod:`dynid.identification.setup` (setup, regressor, checks),
  :mod:`dynid.identification.residual` (a high-order neural residual beside the rigid body),
  :mod:`dynid.identification.selection` (cutoff, Coulomb smoothing and friction model by blocked
  cross-validation), :mod:`dynid.identification.overfitting` (the overfitting verdict by blocked
  cross-validation), :mod:`dynid.identification.result` (the result),
  :mod:`dynid.identification.physical_fit`, :mod:`dynid.identification.pipeline` (:func:`identify`),
  :mod:`dynid.identification.quasistatic` (:func:`identify_static`: logs without time, gravity and
  friction), :mod:`dynid.identification.posterior`; :mod:`dynid.cli`.
"""

from typing import TYPE_CHECKING

# hecal first: it sets the XLA flag this jaxlib's results need before jax starts a backend
from robocal.lazy import getattr_of as _getattr_of

#: each public name and the module that defines it (imported when first read: robocal.lazy)
_EXPORTS = {
    "Robot": ".model.robot",
    "models": ".models",
    "robot_from_urdf": ".model.urdf",
    "robot_from_dh": ".model.dh",
    "robot_to_urdf": ".model.urdf",
    "base_parameters": ".model.base",
    "BaseParameters": ".model.base",
    "NormalEquations": "robocal.lsq",
    "Reachability": ".dynamics.ik",
    "normal_equations": "robocal.lsq",
    "least_squares": "robocal.lsq",
    "LeastSquares": "robocal.lsq",
    "weighted_least_squares": "robocal.lsq",
    "WeightedLeastSquares": "robocal.lsq",
    "fourier_trajectory": ".data.excitation",
    "FourierTrajectory": ".data.excitation",
    "load_gaz_trajectory": ".data.excitation",
    "optimize_excitation": ".data.excitation",
    "ExcitationResult": ".data.excitation",
    "JointLog": ".data.log",
    "SamplingModel": ".data.log",
    "simulate_controller_log": ".data.log",
    "preprocess": ".data.samples",
    "estimate_torque_delay": ".data.samples",
    "Samples": ".data.samples",
    "identify": ".identification.pipeline",
    "identify_static": ".identification.quasistatic",
    "Identification": ".identification.result",
    "NotExcitedError": ".identification.setup",
    "TorqueUnitError": ".identification.setup",
    "identification_setup": ".identification.setup",
    "identification_posterior": ".identification.posterior",
    "IdentificationPosterior": ".identification.posterior",
    "FrictionModel": ".model.friction",
    "friction_model": ".model.friction",
    "relative_error": ".identification.pipeline",
    "rmse": ".identification.pipeline",
    "HighOrderResidual": ".identification.residual",
    "ResidualFit": ".identification.residual",
    "ResidualNotHelpfulWarning": ".identification.residual",
    "OnlineResidual": ".identification.residual",
    "online_residual": ".identification.residual",
    "online_step": ".identification.residual",
    "Transmission": ".model.transmission",
    "select_defaults": ".identification.selection",
    "Selection": ".identification.selection",
    "CrossValidation": ".identification.overfitting",
    "cross_validate": ".identification.overfitting",
}

if TYPE_CHECKING:
    from robocal.lsq import (
        least_squares,
        LeastSquares,
        normal_equations,
        NormalEquations,
        weighted_least_squares,
        WeightedLeastSquares,
    )
    from dynid import models
    from dynid.data.excitation import (
        ExcitationResult,
        fourier_trajectory,
        FourierTrajectory,
        load_gaz_trajectory,
        optimize_excitation,
    )
    from dynid.data.log import JointLog, SamplingModel, simulate_controller_log
    from dynid.data.samples import estimate_torque_delay, preprocess, Samples
    from dynid.dynamics.ik import Reachability
    from dynid.identification.overfitting import cross_validate, CrossValidation
    from dynid.identification.pipeline import identify, relative_error, rmse
    from dynid.identification.posterior import identification_posterior, IdentificationPosterior
    from dynid.identification.quasistatic import identify_static
    from dynid.identification.residual import (
        HighOrderResidual,
        online_residual,
        online_step,
        OnlineResidual,
        ResidualFit,
        ResidualNotHelpfulWarning,
    )
    from dynid.identification.result import Identification
    from dynid.identification.selection import select_defaults, Selection
    from dynid.identification.setup import identification_setup, NotExcitedError, TorqueUnitError
    from dynid.model.base import base_parameters, BaseParameters
    from dynid.model.dh import robot_from_dh
    from dynid.model.friction import friction_model, FrictionModel
    from dynid.model.robot import Robot
    from dynid.model.transmission import Transmission
    from dynid.model.urdf import robot_from_urdf, robot_to_urdf

__all__ = list(_EXPORTS)


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
