"""dynid: robot models, the dynamic regressor ``tau = W(q, qd, qdd) p``, base parameters and
identification from asynchronously sampled joint logs, in JAX.

Inertial parameters per link, about the link frame origin (Pinocchio's order):
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]``, then per joint optional rotor
inertia and friction (viscous, Coulomb, offset).
"""

# --- models, kinematics, dynamics, regressor, base parameters (issue 4) ----------------------

# --- excitation, logs, preprocessing, identification (issue 5) -------------------------------

__all__ = [
    # --- issue 4
    # --- issue 5
]
