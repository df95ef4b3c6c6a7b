"""dynid.batch: the array layer under ``dynid.identify``, for ``jit``, ``vmap`` and the sweeps.

What a Monte Carlo study of identification needs below the user's path, on plain arrays:

* the batched dynamics of a ``dynid.Robot`` over ``(N, n)`` states, unchecked (the methods of
  ``Robot`` check their states and take one state or many):
  :func:`forward_kinematics`, :func:`jacobian`, :func:`inverse_dynamics`, :func:`regressor`,
  :func:`mass_matrix`, :func:`gravity`, :func:`coriolis`, :func:`coriolis_matrix`,
  :func:`forward_dynamics`, and :func:`regressor_normal_equations` (``W^T W`` and ``W^T tau``
  accumulated in chunks, without writing ``W``);

* :func:`identification_regressor`: the base (or full) regressor ``(T, n, P)`` of an
  identification setup (``dynid.identification_setup``) at the samples ``q``, ``qd``, ``qdd``;
* :func:`rigid_body_columns`: the indices of the inertial (``10 n``) then armature (``n``) entries
  in a robot's full parameter vector;
* :func:`simulate_controller_arrays`: the noisy, asynchronous controller log of a trajectory as
  arrays, traceable (``dynid.simulate_controller_log`` returns it as a ``dynid.JointLog``).

The math of each is in its own module's docstring (``dynid.dynamics.batched``,
``dynid.identification.setup``, ``dynid.data.log``).
"""

from dynid.data.log import simulate_controller_arrays as simulate_controller_arrays
from dynid.dynamics.batched import coriolis as coriolis
from dynid.dynamics.batched import coriolis_matrix as coriolis_matrix
from dynid.dynamics.batched import forward_dynamics as forward_dynamics
from dynid.dynamics.batched import forward_kinematics as forward_kinematics
from dynid.dynamics.batched import gravity as gravity
from dynid.dynamics.batched import inverse_dynamics as inverse_dynamics
from dynid.dynamics.batched import jacobian as jacobian
from dynid.dynamics.batched import mass_matrix as mass_matrix
from dynid.dynamics.batched import regressor as regressor
from dynid.dynamics.batched import regressor_normal_equations as regressor_normal_equations
from dynid.identification.setup import identification_regressor as identification_regressor
from dynid.identification.setup import rigid_body_columns as rigid_body_columns

__all__ = [
    "coriolis",
    "coriolis_matrix",
    "forward_dynamics",
    "forward_kinematics",
    "gravity",
    "identification_regressor",
    "inverse_dynamics",
    "jacobian",
    "mass_matrix",
    "regressor",
    "regressor_normal_equations",
    "rigid_body_columns",
    "simulate_controller_arrays",
]
