"""The physically consistent estimate: a convex problem over the physical set, solved by a
log-barrier interior point with a certified duality gap.

The *full* parameter vector ``p = [pi (10 n), Ia (n), friction (n m)]`` (``setup.full_names``)
is physical when every body's pseudo-inertia ``J_i(p)`` is positive semidefinite (Wensing, Kim
and Slotine, RA-L 2018; :mod:`dynid.model.physical`) and the rotor inertias, viscous and Coulomb
coefficients ``c_k`` are non-negative. ``J_i`` is linear in ``p``, so with the WLS weights

    p* = argmin  f0(p) = 1/2 |S^-1/2 (Phi_full p - tau)|^2 + 1/2 |(p - p0) / s|^2
         subject to  J_i(p) >= 0 (PSD),  c_k >= 0

is a convex quadratic problem under linear matrix inequalities. ``Phi_full = [W_rb, F]`` is
linear in ``p``, so its normal equations ``G = Phi^T S^-1 Phi``, ``b = Phi^T S^-1 tau`` are
formed once (:func:`robocal.lsq.normal_equations`) and factored ``G = R^T R``
(:func:`robocal.lsq.factor_normal_equations`): ``f0`` works on the small residual ``R p - z``.
The Gaussian prior (centre ``p0`` from the robot's own, e.g. CAD, parameters corrected to the
least-squares base parameters; widths :func:`prior_widths`) fixes the directions the data do
not see (the non-base combinations) and makes ``f0`` strictly convex.

When least squares is not physical the optimum lies on the boundary (a body whose mass lies on
a plane, a friction coefficient at 0): :func:`solve_physical` follows the barrier's central
path towards it and stops on a certified gap ``f0(p) - f0(p*) <= COST_TOL``, from an explicit
dual point, whatever the boundary; the constraints it ends on are named in
``Identification.active_constraints``. Compare: Wensing, Kim and Slotine, RA-L 2018 (the LMI
and its semidefinite program); Gaz et al., RA-L 2019 (penalty-based feasibility for the same
Panda); Boyd and Vandenberghe, *Convex Optimization*, ch. 11 (barrier method, duality gap).
The covariance is the Laplace approximation at the estimate. The log-Cholesky chart of
:mod:`dynid.model.physical` (:func:`full_from_theta`) gives the start and the posterior's
coordinates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from dynid.identification.result import Identification
from dynid.identification.setup import (
    IdentificationSetup,
    full_layout,
    full_to_base,
    rigid_body_columns,
)
from dynid.model import physical
from robocal.lsq import factor_normal_equations, normal_equations

__all__ = [
    "full_from_theta",
    "theta_from_full",
    "PhysicalProblem",
    "BarrierSolution",
    "COST_TOL",
    "solve_physical",
    "prior_widths",
    "active_constraint_names",
    "identify_physical",
    "default_initial",
]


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


def _positive_mask(setup: IdentificationSetup) -> np.ndarray:
    """Entries of the full vector that must be non-negative (armature, viscous, Coulomb)."""
    n, m, nonneg = full_layout(setup)
    return np.concatenate([np.zeros(10 * n, bool), np.ones(n, bool), nonneg])


#: cost units are whitened squared torque / 2 (one unit = one standard deviation in
#: log-posterior terms): a certified sub-optimality below this is statistically irrelevant
COST_TOL = 1e-2

#: barrier weight growth per centring; the central path's slack of an active constraint
#: shrinks by this factor per stage, an inactive one's tends to its limit (ratio 1)
_T_GROWTH = 10.0

#: centring stops when half the squared Newton decrement of the barrier problem is below this
#: (the decrement bounds the distance to the centre in the barrier's own metric)
_CENTRE_TOL = 1e-8


class PhysicalProblem(NamedTuple):
    """The convex problem ``min f0(p) = 1/2 |R p - z|^2 + 1/2 |(p - p0) / s|^2`` over physical
    ``p``: the whitened factor ``R, z`` of the normal equations
    (:func:`robocal.lsq.factor_normal_equations`), the prior's centre ``p0`` and widths ``s``."""

    R: np.ndarray
    z: np.ndarray
    p0: np.ndarray
    s: np.ndarray


class BarrierSolution(NamedTuple):
    """Result of :func:`solve_physical`.

    ``p`` strictly feasible; ``gap`` a certified bound ``f0(p) - min f0 <= gap`` (the Lagrange
    dual of the barrier's multipliers); ``converged = gap <= COST_TOL``; ``steps`` Newton
    steps; ``t`` the last barrier weight; ``multipliers`` ``(Lambda (n, 4, 4), mu (k,))`` the
    dual point; ``active_bodies (n,)`` how many eigenvalues of each pseudo-inertia, and
    ``active_positive (k,)`` which positive entries, are on the boundary at the optimum (their
    slack shrank like ``1 / t`` along the central path); ``hessian`` that of
    ``f0 + barrier / t`` at ``p``."""

    p: np.ndarray
    gap: float
    converged: bool
    steps: int
    t: float
    multipliers: tuple
    active_bodies: np.ndarray
    active_positive: np.ndarray
    hessian: np.ndarray


_E = np.asarray(physical.pseudo_inertia(np.eye(10)))  # J(pi) = sum_a pi_a E_a (linear)


def _barrier(p, n, pos):
    """``-sum log det J_i(p) - sum log c_k`` with gradient and Hessian; ``None`` if infeasible.

    For the linear map ``J = sum_a pi_a E_a``: ``d/dpi_a = -tr(J^-1 E_a)``,
    ``d2/dpi_a dpi_b = tr(J^-1 E_a J^-1 E_b)`` (Boyd & Vandenberghe, sec. 11.6)."""
    J = np.einsum("na,aij->nij", p[: 10 * n].reshape(n, 10), _E)
    c = p[pos]
    try:
        Lc = np.linalg.cholesky(J)
    except np.linalg.LinAlgError:
        return None
    if np.any(c <= 0):
        return None
    val = -2.0 * np.sum(np.log(np.diagonal(Lc, axis1=1, axis2=2))) - np.sum(np.log(c))
    Ji = np.linalg.inv(J)
    M = np.einsum("nij,ajk->naik", Ji, _E)
    g = np.zeros_like(p)
    g[: 10 * n] = -np.einsum("naii->na", M).reshape(-1)
    g[pos] = -1.0 / c
    H = np.zeros((p.size, p.size))
    Hb = np.einsum("naij,nbji->nab", M, M)
    for i in range(n):
        H[10 * i : 10 * i + 10, 10 * i : 10 * i + 10] = Hb[i]
    k = np.flatnonzero(pos)
    H[k, k] = 1.0 / c**2
    return val, g, H, J, Ji


def solve_physical(setup, prob: PhysicalProblem, p, max_steps) -> BarrierSolution:
    """Log-barrier interior point for the convex physical estimate (Boyd & Vandenberghe,
    *Convex Optimization*, sec. 11.3 and 11.6; the LMI form is Wensing, Kim and Slotine 2018).

    Minimises ``t f0(p) - sum_i log det J_i(p) - sum_k log c_k`` by Newton's method (exact
    Hessian; feasibility kept by backtracking) for ``t`` growing by :data:`_T_GROWTH` from
    ``m / (f0(p) - min f0 unconstrained)``, ``m = 4 n + k`` the barrier's degree. At any
    strictly feasible ``p``, ``Lambda_i = J_i^-1 / t`` and ``mu_k = 1 / (t c_k)`` are dual
    feasible (PSD, positive) and, ``J`` and ``c`` being linear in ``p`` with ``f0`` quadratic
    with Hessian ``H0``, their dual function is in closed form, which bounds the
    sub-optimality by

        gap = m / t + 1/2 (g0 - a)^T H0^-1 (g0 - a),   a = sum_i A_i^*(Lambda_i) + mu,

    ``g0 = grad f0(p)`` (the second term is the stationarity residual; 0 on the central path).
    Stops once ``gap <= COST_TOL`` (converged) or after ``max_steps`` Newton steps."""
    n = setup.robot.n_joints
    pos = _positive_mask(setup)
    m_bar = 4 * n + int(pos.sum())
    R, z, p0, s = (np.asarray(x, dtype=np.float64) for x in prob)
    W = 1.0 / s**2
    H0 = R.T @ R + np.diag(W)
    L0 = np.linalg.cholesky(H0)
    solve0 = lambda v: np.linalg.solve(L0.T, np.linalg.solve(L0, v))  # noqa: E731
    Rtz = R.T @ z

    def f0(x):
        r = R @ x - z
        d = (x - p0) / s
        return 0.5 * (r @ r + d @ d)

    def grad0(x):
        return R.T @ (R @ x) - Rtz + W * (x - p0)

    p = np.asarray(p, dtype=np.float64).copy()
    p_free = solve0(Rtz + W * p0)
    t = m_bar / max(f0(p) - f0(p_free), m_bar * COST_TOL)
    steps = 0
    slack_prev = None

    def certificate(x, t, bar):
        a = -bar[1] / t  # sum_i A_i^*(J_i^-1 / t) + mu: the dual point's linear term
        res = grad0(x) - a
        return m_bar / t + 0.5 * res @ solve0(res)

    bar = _barrier(p, n, pos)
    if bar is None:
        raise ValueError("the starting point is not strictly physical (pass one inside)")
    while True:
        # centre for this t
        while steps < max_steps:
            val, gb, Hb, _, _ = bar
            g = t * grad0(p) + gb
            H = t * H0 + Hb
            dx = -np.linalg.solve(H, g)
            dec = -(g @ dx)
            if 0.5 * dec <= _CENTRE_TOL:
                break
            phi = t * f0(p) + val
            step = 1.0
            while True:
                trial = _barrier(p + step * dx, n, pos)
                ok = trial is not None
                if ok and t * f0(p + step * dx) + trial[0] <= phi - 0.25 * step * dec:
                    break
                step *= 0.5
                if step < 1e-12:
                    trial = None
                    break
            steps += 1
            if trial is None:
                break  # rounding: the centre is as good as float64 makes it
            p = p + step * dx
            bar = trial
        gap = certificate(p, t, bar)
        J = bar[3]
        slack = (np.linalg.eigvalsh(J), p[pos].copy())
        # two centres at least: the active set is read from the slack's rate between them
        if (gap <= COST_TOL and slack_prev is not None) or steps >= max_steps:
            break
        slack_prev = slack
        t *= _T_GROWTH
    # Active: slack that shrank like 1 / t over the last stage (ratio below the geometric
    # midpoint between 1 / _T_GROWTH, the active constraints' rate, and 1, the inactive ones').
    cut = 1.0 / np.sqrt(_T_GROWTH)
    if slack_prev is None:
        act_b = np.zeros(n, int)
        act_c = np.zeros(int(pos.sum()), bool)
    else:
        act_b = np.sum(slack[0] < cut * slack_prev[0], axis=1)
        act_c = slack[1] < cut * slack_prev[1]
    _, gb, Hb, J, Ji = bar
    return BarrierSolution(
        p=p,
        gap=float(gap),
        converged=bool(gap <= COST_TOL),
        steps=steps,
        t=float(t),
        multipliers=(Ji / t, -gb[pos] / t),
        active_bodies=act_b,
        active_positive=act_c,
        hessian=H0 + Hb / t,
    )


def prior_widths(setup: IdentificationSetup, p0: np.ndarray, prior_std: float) -> np.ndarray:
    """Widths ``s`` of the Gaussian prior around ``p0``, relative to the body's own scale (as
    Rucker and Wensing's chart with unit width is: "a factor e in mass"): ``prior_std`` times
    ``m0`` for the mass, ``m0 r0`` for ``m c``, ``m0 r0^2`` for the inertia, with ``r0 =
    sqrt(tr Sigma0 / m0)`` the body's radius of gyration about its frame origin; for the
    armature and friction ``prior_std`` times ``max(|p0_k|, median |p0| of the joint terms)``.
    It only decides the directions the data do not see (the non-base combinations): next to
    ``M ~ 10^4`` data rows it is negligible elsewhere."""
    n = setup.robot.n_joints
    p0 = np.asarray(p0, dtype=np.float64)
    pi = p0[: 10 * n].reshape(n, 10)
    mass = np.maximum(pi[:, 0], 1e-6)
    tr_sigma = 0.5 * (pi[:, 4] + pi[:, 6] + pi[:, 9])  # tr Sigma = tr I / 2
    r0 = np.sqrt(np.maximum(tr_sigma, 1e-12) / mass)
    rb = np.concatenate(
        [
            mass[:, None],
            np.repeat((mass * r0)[:, None], 3, 1),
            np.repeat((mass * r0**2)[:, None], 6, 1),
        ],
        1,
    ).reshape(-1)
    rest = np.abs(p0[10 * n :])
    rest = np.maximum(rest, max(float(np.median(rest)), 1e-6))
    return prior_std * np.concatenate([rb, rest])


def active_constraint_names(setup: IdentificationSetup, sol: BarrierSolution) -> tuple:
    """Names of the constraints active at the optimum: ``"link_3: pseudo-inertia rank 3 (a
    body thin along [0.00, 1.00, 0.00])"`` (one zero eigenvalue: the mass lies on a plane
    whose normal is the eigenvector's direction part), ``rank 2`` (a line), ``rank 1`` (a
    point), ``rank 0`` (no mass); ``"joint_2.coulomb >= 0"`` for a positive coefficient."""
    n = setup.robot.n_joints
    out = []
    J = np.linalg.inv(sol.multipliers[0])  # Lambda_i = J_i^-1 / t, so this is t J_i
    for i in range(n):
        k = int(sol.active_bodies[i])
        if k == 0:
            continue
        body = setup.full_names[10 * i].rsplit(".", 1)[0]
        what = {1: "a plane", 2: "a line", 3: "a point", 4: "no mass"}[k]
        name = f"{body}: pseudo-inertia rank {4 - k} ({what}"
        if k == 1:
            w, V = np.linalg.eigh(J[i])
            v = V[:3, 0] / max(np.linalg.norm(V[:3, 0]), 1e-300)
            name += ", thin along [" + ", ".join(f"{x:.2f}" for x in v) + "] in its frame"
        out.append(name + ")")
    names = np.asarray(setup.full_names)[_positive_mask(setup)]
    out += [f"{nm} >= 0" for nm, a in zip(names, sol.active_positive, strict=True) if a]
    return tuple(out)


def identify_physical(setup, Phi_f, tau, w, wls, cond, initial, prior_std, max_steps, bar):
    """The ``"physical"`` :class:`dynid.identification.result.Identification` from the full
    regressor ``Phi_f (T, n, d)`` of the samples, their torques, the WLS weights ``w`` and fit
    ``wls`` (its ``beta`` starts the default ``initial``), the condition number ``cond`` of the base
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
    # the start (and prior centre): initial moved strictly inside the physical set
    p0 = np.asarray(full_from_theta(setup, jnp.asarray(theta_from_full(setup, initial))))
    prob = PhysicalProblem(
        np.asarray(R, np.float64), np.asarray(z, np.float64), p0, prior_widths(setup, p0, prior_std)
    )
    sol = solve_physical(setup, prob, p0, max_steps)
    bar("physical (interior point)")
    p = sol.p
    # Laplace covariance: the inverse Hessian of f0 + barrier / t at the estimate (the barrier
    # term pins the directions held by active constraints, as the boundary does)
    cov_p = np.linalg.inv(sol.hessian)
    cov_p = 0.5 * (cov_p + cov_p.T)
    Kf = full_to_base(setup)
    beta = Kf @ p
    r = np.asarray(tau) - np.einsum("tnp,p->tn", np.asarray(Phi_f), p)
    resid_std = np.sqrt(np.sum(r * r, axis=0) / (T - len(setup.names) / n))
    return Identification(
        setup=setup,
        method="physical",
        parameters=jnp.asarray(p, dtype),
        covariance=jnp.asarray(cov_p, dtype),
        names=setup.full_names,
        base_parameters=jnp.asarray(beta, dtype),
        base_covariance=jnp.asarray(Kf @ cov_p @ Kf.T, dtype),
        residual_std=jnp.asarray(resid_std, dtype),
        joint_weights=w,
        condition_number=cond,
        n_samples=T,
        converged=sol.converged,
        n_steps=int(sol.steps),
        normal_equations=ne,
        active_constraints=active_constraint_names(setup, sol),
        duality_gap=sol.gap,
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
