"""dynid: robot models, the dynamic regressor ``tau = W(q, qd, qdd) p``, base parameters and
identification from asynchronously sampled joint logs, in JAX.

Inertial parameters per link, about the link frame origin (Pinocchio's order):
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]``, then per joint optional rotor
inertia and friction (viscous, Coulomb, offset).
"""

# --- models, kinematics, dynamics, regressor, base parameters (issue 4) ----------------------
from dynid import models  # noqa: E402
from dynid.base import BaseParameters, base_parameters  # noqa: E402
from dynid.robot import (  # noqa: E402
    NormalEquations,
    Robot,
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

# isort: split
# --- excitation, logs, preprocessing, identification (issue 5) -------------------------------
from dynid.excitation import (  # noqa: E402
    ExcitationResult,
    FourierTrajectory,
    fourier_trajectory,
    load_gaz_trajectory,
    optimize_excitation,
)
from dynid.log import JointLog, SamplingModel, simulate_controller_log  # noqa: E402
from dynid.preprocess import Samples, estimate_torque_delay, preprocess  # noqa: E402
from dynid.friction import FrictionModel, friction_model  # noqa: E402
from dynid.identify import (  # noqa: E402
    Identification,
    NotExcitedError,
    identification_setup,
    identify,
    relative_error,
    rmse,
)
from dynid.posterior import IdentificationPosterior, identification_posterior  # noqa: E402

__all__ = [
    # --- issue 4
    "Robot",
    "models",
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
]
