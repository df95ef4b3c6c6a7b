"""The physically consistent estimate: maximum a-posteriori over log-Cholesky coordinates.

The *full* parameter vector ``p = [pi (10 n), Ia (n), friction (n m)]`` (``setup.full_names``) is
parametrised by ``theta`` (:func:`full_from_theta`): each pseudo-inertia ``U U^T`` is positive
definite by construction (:mod:`dynid.physical`); rotor inertia, viscous and Coulomb coefficients
are ``softplus`` of free variables, hence positive. With the WLS weights,

    theta* = argmin  1/2 |S^-1/2 (Phi_full p(theta) - tau)|^2 + 1/2 |theta - theta_0|^2 / s_0^2.

``Phi_full = [W_rb, F]`` is linear in ``p``, so its normal equations ``G = Phi^T S^-1 Phi``,
``b = Phi^T S^-1 tau`` are formed once (:func:`dynid.lsq.normal_equations`) and factored
``G = R^T R`` (eigendecomposition, :func:`dynid.lsq.factor_normal_equations`); the
Levenberg-Marquardt iterations (optimistix) then work on the small residual ``R p(theta) - z``
(``P`` entries instead of ``M``). The prior term (``theta_0`` from the robot's own, e.g. CAD,
parameters; ``s_0 = prior_std = 1``: a factor ``e`` in mass, a metre in centre of mass) fixes
the directions the data do not see (the non-base combinations), and is negligible against the
``M ~ 10^4-10^5`` data rows elsewhere. Compare: Wensing, Kim and Slotine, RA-L 2018; Rucker and
Wensing, RA-L 2022; Gaz et al., RA-L 2019 (penalty-based feasibility for the same Panda).
The covariance is the Laplace approximation at the optimum, pushed through ``p(theta)``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from dynid import physical
from dynid.identification import Identification
from dynid.lsq import factor_normal_equations, normal_equations
from dynid.problem import IdentificationSetup, full_layout, full_to_base, rigid_body_columns

__all__ = [
    "full_from_theta",
    "theta_from_full",
    "PhysicalProblem",
    "physical_residual",
    "COST_TOL",
    "solve_physical",
    "identify_physical",
    "default_initial",
]

_DEBUG = False


def full_from_theta(setup: IdentificationSetup, theta: Array) -> Array:
    """The full physical vector ``[pi (10 n), Ia (n), friction (n m)]`` of coordinates ``theta``."""
    n, m, nonneg = full_layout(setup)
    pi = physical.log_cholesky_to_inertial(theta[: 10 * n].reshape(n, 10)).reshape(-1)
    ia = physical.softplus(theta[10 * n : 11 * n])
    fr = theta[11 * n :]
    fr = jnp.where(jnp.asarray(nonneg), physical.softplus(fr), fr)
    return jnp.concatenate([pi, ia, fr])


def theta_from_full(setup: IdentificationSetup, p: np.ndarray, floor: float = 1e-4) -> np.ndarray:
    """Coordinates of a full vector; non-PD bodies are first moved to the nearest PD
    pseudo-inertia (eigenvalues clipped at ``1e-6`` of the largest) and non-positive
    coefficients raised to ``floor``."""
    n, m, nonneg = full_layout(setup)
    p = np.asarray(p, dtype=np.float64)
    J = np.asarray(physical.pseudo_inertia(p[: 10 * n].reshape(n, 10)))
    w, V = np.linalg.eigh(J)
    w = np.maximum(w, 1e-6 * np.maximum(w[:, -1:], 1e-9))
    J = np.einsum("bij,bj,bkj->bik", V, w, V)
    pi = np.asarray(physical.inertial_from_pseudo_inertia(J))
    lc = np.asarray(physical.inertial_to_log_cholesky(pi)).reshape(-1)
    ia = np.asarray(physical.softplus_inverse(np.maximum(p[10 * n : 11 * n], floor)))
    fr = p[11 * n :].copy()
    fr[nonneg] = np.asarray(physical.softplus_inverse(np.maximum(fr[nonneg], floor)))
    return np.concatenate([lc, ia, fr])


class PhysicalProblem(NamedTuple):
    """The data of the physical estimate: the whitened factor ``R, z`` of the normal equations
    (:func:`dynid.lsq.factor_normal_equations`) and the prior ``theta0``, ``prior_std``."""

    R: Array
    z: Array
    theta0: Array
    prior_std: Array


def physical_residual(theta, args):
    """Residual ``[R p(theta) - z, (theta - theta0) / prior_std]`` of ``args = (setup, prob)``."""
    setup, prob = args
    p = full_from_theta(setup, theta)
    return jnp.concatenate([prob.R @ p - prob.z, (theta - prob.theta0) / prob.prior_std])


def _positive_mask(setup: IdentificationSetup) -> np.ndarray:
    """Entries of theta that pass through softplus (armature, viscous, Coulomb)."""
    n, m, nonneg = full_layout(setup)
    return np.concatenate([np.zeros(10 * n, bool), np.ones(n, bool), nonneg])


@eqx.filter_jit
def _lm_block(setup, prob, theta, tol, block):
    """``block`` Levenberg-Marquardt steps from ``theta``, then the projected Newton decrement.

    optimistix stops on small steps in both ``theta`` and every residual entry; a coefficient
    that the data push to zero (``softplus(raw) -> 0``, ``raw -> -inf``) keeps taking ever
    smaller steps and never meets that test. The decrement ``g_F^T H_FF^-1 g_F`` over the free
    entries (all but the positive ones already near zero with the gradient pointing outward, a
    KKT condition) is the cost decrease a Newton step could still bring.
    """
    solver = optx.LevenbergMarquardt(rtol=tol, atol=tol)
    sol = optx.least_squares(
        physical_residual,
        solver,
        theta,
        args=(setup, prob),
        max_steps=block,
        throw=False,
    )
    th = sol.value
    r = physical_residual(th, (setup, prob))
    J = jax.jacfwd(physical_residual)(th, (setup, prob))
    g = J.T @ r
    H = J.T @ J
    pos = jnp.asarray(_positive_mask(setup))
    at_bound = pos & (jax.nn.sigmoid(th) < 1e-2) & (g > 0)
    free = ~at_bound
    Hf = jnp.where(free[:, None] & free[None, :], H, jnp.eye(H.shape[0], dtype=H.dtype))
    gf = jnp.where(free, g, 0.0)
    dec = gf @ jnp.linalg.solve(Hf, gf)
    ok = sol.result == optx.RESULTS.successful
    return th, ok, sol.stats["num_steps"], dec, 0.5 * (r @ r), J


#: cost units are whitened squared torque / 2 (one unit = one standard deviation in
#: log-posterior terms): a change below this is statistically irrelevant
COST_TOL = 1e-2


def solve_physical(setup, prob, theta, tol, max_steps, block=25):
    """LM in blocks of ``block`` steps until converged or out of steps.

    Converged: optimistix's own test, or a projected Newton decrement below :data:`COST_TOL`,
    or a block of ``block`` steps that lowers the cost by less than :data:`COST_TOL`. The last
    case is the common one on real data: when least squares is not physical, the constrained
    optimum lies on the boundary of the PD cone, which the log-Cholesky chart puts at infinity
    (only the prior keeps it finite), and LM approaches it with ever smaller gains; once those
    gains are far below one standard deviation of the data the estimate is done.
    Returns ``(theta, converged, steps, J)``."""
    steps = 0
    last = np.inf
    while True:
        theta, ok, k, dec, cost, J = _lm_block(setup, prob, theta, tol, block)
        steps += int(k)
        cost = float(cost)
        if _DEBUG:
            print("LM block", steps, bool(ok), float(dec), cost)
        converged = bool(ok) or float(dec) < COST_TOL or last - cost < COST_TOL
        if converged or steps >= max_steps:
            return theta, converged, steps, J
        last = cost


def identify_physical(setup, Phi_f, tau, w, wls, cond, initial, prior_std, max_steps, bar):
    """The ``"physical"`` :class:`dynid.identification.Identification` from the full regressor
    ``Phi_f (T, n, d)`` of the samples, their torques, the WLS weights ``w`` and fit ``wls``
    (its ``beta`` starts the default ``initial``), the condition number ``cond`` of the base
    regressor, and ``bar`` a progress callback (stage name). Keeps the weighted normal equations
    for :func:`dynid.identification_posterior`."""
    T, n = tau.shape
    ne = normal_equations(Phi_f, tau, w)
    R, z = factor_normal_equations(ne)
    if initial is None:
        initial = default_initial(setup, np.asarray(wls.beta, dtype=np.float64))
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != (len(setup.full_names),):
        raise ValueError(
            f"initial has shape {initial.shape}, expected ({len(setup.full_names)},): "
            "[10 inertial per link, Ia per joint, friction coefficients per joint]"
        )
    dtype = Phi_f.dtype
    theta0 = jnp.asarray(theta_from_full(setup, initial), dtype)
    prob = PhysicalProblem(
        jnp.asarray(R, dtype), jnp.asarray(z, dtype), theta0, jnp.asarray(prior_std, dtype)
    )
    eps = float(jnp.finfo(dtype).eps)
    tol = max(1e-10, 10 * eps)
    theta, ok, steps, J = solve_physical(setup, prob, theta0, tol, max_steps)
    bar("physical (Levenberg-Marquardt)")
    p = full_from_theta(setup, theta)
    # Laplace covariance on theta pushed through p(theta) and the base projection.
    Jn = np.asarray(J, dtype=np.float64)
    cov_theta = np.linalg.pinv(Jn.T @ Jn)
    Jp = np.asarray(jax.jacfwd(lambda t: full_from_theta(setup, t))(theta), dtype=np.float64)
    cov_p = Jp @ cov_theta @ Jp.T
    Kf = full_to_base(setup)
    beta = Kf @ np.asarray(p, dtype=np.float64)
    r = np.asarray(tau) - np.einsum("tnp,p->tn", np.asarray(Phi_f), np.asarray(p))
    resid_std = np.sqrt(np.sum(r * r, axis=0) / (T - len(setup.names) / n))
    return Identification(
        setup=setup,
        method="physical",
        parameters=p,
        covariance=jnp.asarray(cov_p, dtype),
        names=setup.full_names,
        base_parameters=jnp.asarray(beta, dtype),
        base_covariance=jnp.asarray(Kf @ cov_p @ Kf.T, dtype),
        residual_std=jnp.asarray(resid_std, dtype),
        joint_weights=w,
        condition_number=cond,
        n_samples=T,
        converged=bool(ok),
        n_steps=int(steps),
        normal_equations=ne,
    )


def default_initial(setup: IdentificationSetup, beta: np.ndarray) -> np.ndarray:
    """The robot's inertials; its armature, or the least-squares one where ``Ia_j`` is a base
    parameter of its own; the least-squares friction. Positive entries start at >= 10 % of the
    median magnitude of their kind, where softplus still has slope (a start at ~0 would freeze)."""
    robot = setup.robot
    n = robot.n_joints
    n_rb = len(setup.rb_names)
    ia = np.asarray(robot.armature, dtype=np.float64).copy()
    K = np.asarray(setup.K_rb, dtype=np.float64)
    for k, c in enumerate(setup.base_columns):
        j = (c - 10 * n) // 4
        if c >= 10 * n and np.count_nonzero(K[k]) == 1 and ia[j] <= 0:
            ia[j] = beta[k]
    fr = beta[n_rb:].copy()
    _, m, nonneg = full_layout(setup)
    ia = _raise_floor(ia)
    for c in range(m):
        sel = (np.arange(n * m) % m == c) & nonneg
        if sel.any():
            fr[sel] = _raise_floor(fr[sel])
    p_rb = np.asarray(robot.parameters, dtype=np.float64)[rigid_body_columns(n)]
    p_rb[10 * n :] = ia
    p_cad = np.concatenate([p_rb, fr])
    # Move the prior values by the least change that reproduces the least-squares base
    # parameters (a null-space-minimal correction); theta_from_full then clips the result to
    # the nearest PD pseudo-inertias. This starts LM next to the optimum when LS is nearly
    # physical, and keeps the unidentifiable combinations at their prior values.
    Kf = full_to_base(setup)
    p_ls = p_cad + np.linalg.pinv(Kf) @ (beta - Kf @ p_cad)
    p_ls[10 * n : 11 * n] = _raise_floor(p_ls[10 * n : 11 * n])
    frl = p_ls[11 * n :]
    for c in range(m):
        sel = (np.arange(n * m) % m == c) & nonneg
        if sel.any():
            frl[sel] = _raise_floor(frl[sel])
    return p_ls


def _raise_floor(x: np.ndarray) -> np.ndarray:
    mag = np.median(np.abs(x)) if np.any(x != 0) else 1e-2
    return np.maximum(x, 0.1 * max(mag, 1e-6))
