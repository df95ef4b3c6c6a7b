r"""Maximum-likelihood refinement of X (and Z) on SE(3), with its Laplace covariance.

Problem. ``A_k X = X B_k`` on motion pairs (``Z0`` not given) or ``A_k X = Z B_k`` on absolute
poses; the cost is ``0.5 |r(delta)|^2`` with ``r`` the whitened ML residuals of
``hecal.ml.losses.whitened_residuals`` (noise on both A and B, Gauss-Helmert form; the module
docstring of ``hecal.ml.losses`` derives it).

Solver. The unknown is the tangent perturbation ``delta`` (6 or 12) in the chart
``X = X0 @ exp(delta[:6])``, ``Z = Z0 @ exp(delta[6:])`` at the initial guess: every
Gauss-Newton / Levenberg-Marquardt step linearises the residual through jaxlie's exponential at
the current iterate, i.e. solves for a perturbation and retracts. optimistix
(``LevenbergMarquardt`` / ``GaussNewton``, ``throw=False``, implicit adjoint) or jaxopt
(``LevenbergMarquardt`` / ``GaussNewton``, implicit differentiation) is chosen by ``backend``.
The chart is exact up to a rotation of pi away from ``X0``, far beyond what any closed-form
start is off by. Whether the solver met its tolerance is returned (``converged``), never hidden.

Covariance. At the optimum the Jacobian ``J`` of the whitened residuals in the tangent
coordinates of the *estimate* gives the Laplace covariance ``sigma^2 (J^T J)^-1`` of ``delta`` in
``T_true = T_estimate @ exp(delta)`` (6x6 or 12x12, X first, jaxlie order); ``sigma^2 = 1`` for a
known noise model, ``2 cost / (M - p)`` for an unknown one (all-zero ``NoiseModel``). Unobservable
directions get ``+inf`` variance (``hecal.ml.bound.covariance_from_information``).

This is the array layer under ``hecal.calibrate`` (which validates a ``hecal.Problem`` and
calls it): ``refine_arrays`` (Levenberg-Marquardt / Gauss-Newton with the Laplace covariance,
jit-compiled once per shape and static options, vmappable, differentiable w.r.t. the
measurements), ``refine_fast`` (a chord iteration to the same optimum for batches) and
``refine_batch`` (``refine_fast`` over problems and starts, with its Gauss-Newton fallback).
All return ``hecal.Estimate``.

Time model. ``refine_time`` adds the clock offset and drift of a problem built from two
streams (``hecal.data.timing``) to the unknowns: ``y = (delta_X, delta_Z, d phi)`` with the pairs
``(A_i(phi), B_i(phi))`` re-interpolated at every evaluation (``hecal.data.pairing.PoseSpline``,
C1, so the residuals are differentiable in ``phi``); the same solvers, and the Laplace covariance of
the joint ``J`` (``hecal.ml.bound.covariance_from_information`` on ``phi = (tau, delta D)``, whose
entries carry information of one scale, then returned in ``(s, dimensionless)``). The noise of
the pairs is the problem's, propagated at the start's pairing: the interpolated poses move by
the timing's correction only (milliseconds of motion), far below what changes their
covariance. Reference: Furgale, Rehder & Siegwart, IROS 2013 (Kalibr: the temporal offset inside
the batch ML).
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from hecal.data.timing import TimeModel
from hecal.estimate import Estimate
from hecal.ml import losses
from hecal.ml import robust as robust_mod
from hecal.ml.bound import default_rtol, laplace_covariance
from hecal.ml.noise import NoiseModel
from robocal.programs import persistent_jit

__all__ = [
    "refine_arrays",
    "refine_fast",
    "refine_batch",
    "refine_time",
    "evaluate",
    "first_order_stationary",
    "SOLVERS",
    "BACKENDS",
]

SOLVERS = ("lm", "gn")
BACKENDS = ("optimistix", "jaxopt")


class _Residual(eqx.Module):
    """Whitened (optionally robustified, weighted) residuals in the chart at ``(X0, Z0)``."""

    robust: str | None = eqx.field(static=True)

    def __call__(self, y, args):
        X0, Z0, A, B, noise, w, c2 = args
        r = losses.whitened_residuals(y, X0, Z0, A, B, noise).reshape(-1, 6)
        if self.robust is not None:
            r = robust_mod.robust_residuals(r, self.robust, c2)
        return (r * jnp.sqrt(w)[:, None]).reshape(-1)


def _tolerances(dtype, rtol, atol):
    if dtype == jnp.float64:
        d = 1e-10
    else:
        d = 1e-5
    return (d if rtol is None else rtol), (d if atol is None else atol)


def _solve(res, y0, args, solver, backend, max_steps, rtol, atol):
    if backend == "optimistix":
        opt = (
            optx.LevenbergMarquardt(rtol=rtol, atol=atol)
            if solver == "lm"
            else optx.GaussNewton(rtol=rtol, atol=atol)
        )
        sol = optx.least_squares(
            res,
            opt,
            y0,
            args=args,
            max_steps=max_steps,
            throw=False,
            adjoint=optx.ImplicitAdjoint(),
        )
        ok = sol.result == optx.RESULTS.successful
        return sol.value, ok, jnp.asarray(sol.stats["num_steps"])
    if backend == "jaxopt":
        import jaxopt  # only when asked for: importing it warns that it is unmaintained

        fun = lambda y, a: res(y, a)  # noqa: E731 (jaxopt passes args positionally)
        if solver == "lm":
            opt = jaxopt.LevenbergMarquardt(
                residual_fun=fun,
                maxiter=max_steps,
                stop_criterion="madsen-nielsen",
                xtol=rtol,
                gtol=atol * 1e-3,
                solver="cholesky",
                materialize_jac=True,
                implicit_diff=True,
            )
            y, state = opt.run(y0, args)
            ok = state.iter_num < max_steps
        else:
            opt = jaxopt.GaussNewton(
                residual_fun=fun, maxiter=max_steps, tol=atol, implicit_diff=True
            )
            y, state = opt.run(y0, args)
            ok = state.error <= atol
        ok = ok & jnp.all(jnp.isfinite(y))
        return y, ok, jnp.asarray(state.iter_num)
    raise ValueError(f"backend={backend!r}; use one of {BACKENDS}.")


@persistent_jit(static_argnames=("solver", "backend", "max_steps", "robust", "rtol", "atol"))
def _solve_chart(A, B, X0, Z0, noise, w, c2, solver, backend, max_steps, robust, rtol, atol):
    p = 6 if Z0 is None else 12
    rtol, atol = _tolerances(A.dtype, rtol, atol)
    y, ok, steps = _solve(
        _Residual(robust),
        jnp.zeros(p, A.dtype),
        (X0, Z0, A, B, noise, w, c2),
        solver,
        backend,
        max_steps,
        rtol,
        atol,
    )
    X = losses.retract(X0, y[:6])
    Z = None if Z0 is None else losses.retract(Z0, y[6:12])
    return X, Z, ok, steps


@persistent_jit(static_argnames=("robust",))
def _laplace(A, B, X, Z, noise, w, c2, robust):
    """Residuals, cost and Laplace covariance in the tangent space of the estimate itself.

    Compiled apart from the solvers so that every solver / backend shares it.
    """
    p = 6 if Z is None else 12
    res = _Residual(robust)
    args = (X, Z, A, B, noise, w, c2)
    zero = jnp.zeros(p, A.dtype)
    r = res(zero, args)
    J = jax.jacfwd(lambda d: res(d, args))(zero)
    cost = 0.5 * jnp.sum(r**2)
    dof = jnp.maximum(6 * jnp.sum(w > 0) - p, 1)
    sigma2 = jnp.where(noise.is_unspecified, 2 * cost / dof, jnp.ones((), A.dtype))
    # First-order optimality at the result, independent of the solver's own (step-based) test:
    # the Gauss-Newton step delta = J^+ r and its predicted decrease 0.5 |J delta|^2.
    delta = jnp.linalg.lstsq(J, r)[0]
    dec = 0.5 * jnp.sum((J @ delta) ** 2)
    stationary = first_order_stationary(cost, delta, dec, A.dtype) & jnp.isfinite(cost)
    return r, cost, sigma2, laplace_covariance(J, sigma2), stationary, dof.astype(jnp.int32), w > 0


#: the compiled programs of ``hecal.calibrate``'s refinement and covariance
PROGRAMS = (_solve_chart, _laplace)


def first_order_stationary(f, delta, dec, dtype, rtol=None):
    """First-order stopping test: the predicted decrease ``dec`` of the step ``delta`` is below
    ``rtol f`` (the cost's scale is arbitrary for unknown noise), or, for (near) noise-free data
    where ``f -> 0``, the step is below ``xtol`` rad / m in every component."""
    rtol_d, xtol = (1e-12, 1e-10) if dtype == jnp.float64 else (1e-5, 1e-5)
    rtol = rtol_d if rtol is None else rtol
    return jnp.isfinite(dec) & ((dec <= rtol * f) | (jnp.max(jnp.abs(delta)) <= xtol))


def refine_arrays(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X0: Float[Array, "4 4"],
    Z0: Float[Array, "4 4"] | None,
    noise: NoiseModel,
    weights: Float[Array, " N"] | None = None,
    c2=robust_mod.CHI2_6[0.95],
    *,
    solver: str = "lm",
    backend: str = "optimistix",
    max_steps: int = 100,
    robust: str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> Estimate:
    """Pure-array refinement core (no validation; jit / vmap over problems with ``in_axes``).

    ``weights`` (0/1 per measurement, default all ones) select the measurements; ``robust`` is
    ``None``, ``"huber"`` or ``"cauchy"`` with scale ``c2`` on ``|r_k|^2``. Returns an ``Estimate``
    whose ``Z`` is ``None`` when ``Z0`` is. Made of two jitted pieces (the solve, compiled per
    solver / backend / shape, and the Laplace step, shared by all solvers).
    """
    n = A.shape[0]
    w = jnp.ones(n, A.dtype) if weights is None else jnp.asarray(weights, A.dtype)
    c2 = np.asarray(c2, A.dtype) if not isinstance(c2, jax.core.Tracer) else c2.astype(A.dtype)
    X, Z, ok, steps = _solve_chart(
        A, B, X0, Z0, noise, w, c2, solver, backend, max_steps, robust, rtol, atol
    )
    r, cost, sigma2, cov, stationary, dof, inliers = _laplace(A, B, X, Z, noise, w, c2, robust)
    del ok  # LM's own step test can miss a stall at the optimum; one criterion for every solver
    return _laplace_estimate(X, Z, cov, stationary, cost, steps, dof, r, sigma2, inliers)


def _laplace_estimate(
    X, Z, cov, converged, cost, steps, dof, r, sigma2, inliers, **extra
) -> Estimate:
    """The :class:`Estimate` of a point with its Laplace covariance ``cov`` (``extra``: the
    time fields of a timed problem, whose ``covariance`` is the joint one's (X, Z) block)."""
    return Estimate(
        X=X,
        Z=Z,
        covariance=extra.pop("covariance", cov.covariance),
        converged=converged,
        cost=cost,
        num_steps=steps,
        dof=dof,
        residuals=r,
        sigma2=sigma2,
        rank=cov.rank,
        identifiable=cov.identifiable,
        null_space=cov.null_space,
        inliers=inliers,
        **extra,
    )


def evaluate(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"] | None,
    noise: NoiseModel,
    weights: Float[Array, " N"] | None = None,
) -> Estimate:
    """An :class:`~hecal.estimate.Estimate` at a given ``(X, Z)`` without iterating (a closed
    form's): whitened residuals, cost, and the Laplace covariance at that point. ``converged``
    is True and ``num_steps`` 0: there is no solver whose tolerance could be missed."""
    n = A.shape[0]
    w = jnp.ones(n, A.dtype) if weights is None else jnp.asarray(weights, A.dtype)
    c2 = jnp.asarray(robust_mod.CHI2_6[0.95], A.dtype)
    r, cost, sigma2, cov, _, dof, inliers = _laplace(A, B, X, Z, noise, w, c2, None)
    steps = jnp.zeros((), jnp.int32)
    return _laplace_estimate(X, Z, cov, jnp.isfinite(cost), cost, steps, dof, r, sigma2, inliers)


def refine_fast(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X0: Float[Array, "4 4"],
    Z0: Float[Array, "4 4"] | None,
    noise: NoiseModel,
    *,
    max_steps: int = 12,
    rtol: float | None = None,
    hessian: str = "first_order",
) -> Estimate:
    r"""The same maximum-likelihood (X, Z) as :func:`refine_arrays`, for batched sweeps.

    A chord (fixed-Hessian quasi-Newton) iteration on the cost ``f = 0.5 |r|^2`` of
    ``hecal.ml.losses.whitened_residuals``:

        delta = -H^-1 grad f(X, Z),   X <- X exp(delta_X),   Z <- Z exp(delta_Z),

    with the *exact* gradient (including the dependence of the whitening on X; in closed form,
    ``hecal.ml.losses.absolute_cost_and_gradient``, for absolute poses, reverse mode otherwise) and
    ``H = sum_k J_k^T S_k^-1 J_k`` from the first-order Jacobian
    ``hecal.ml.losses.first_order_jacobian`` and the residual covariances at the start
    (``hecal.ml.losses.first_order_information``), built and
    factorised once. Its fixed points are exactly the stationary points of ``f``, the same optimum
    as Levenberg-Marquardt's. The model Hessian differs from the Gauss-Newton one by terms of
    the order of the residuals (small at the noise level), so the iteration converges linearly
    and fast: at the default study's noise, from a Park-Martin start, the step shrinks about
    30-fold per iteration and 3-5 steps meet the tolerance in float64. It stops
    when, at the last accepted iterate, the predicted decrease ``0.5 g^T H^-1 g`` is below
    ``rtol f`` (1e-12 in float64, 1e-5 in float32) or the next step is below 1e-10
    (float32: 1e-5) rad / m in every component, or after ``max_steps``. A step
    that fails the Armijo test is retried at a quarter of its length, so the cost never
    increases (``-H^-1 g`` is a descent direction: ``H`` is positive definite), which keeps far
    starts and outliers from diverging. Under ``jax.vmap`` the loop runs until the slowest
    member stops, finished members frozen. No covariance (``hecal.ml.bound.crlb_arrays`` or
    :func:`refine_arrays` give it). A degenerate motion set (rank-deficient ``H``) ends with
    ``converged=False`` and ``identifiable=False``.

    ``hessian="gauss_newton"`` recomputes ``H = J^T J`` from the exact Jacobian (``jax.jacfwd``)
    at every accepted step instead: a damped Gauss-Newton method, several times the cost of
    a step, for starts far from the optimum and data with gross outliers, where the first-order
    model is poor.
    """
    absolute = Z0 is not None
    dtype = A.dtype
    p = 12 if absolute else 6
    eye = jnp.eye(p, dtype=dtype)

    def inverse(H):
        return jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(0.5 * (H + H.T)), True), eye)

    def residuals(d, X, Z):
        return losses.whitened_residuals(d, X, Z, A, B, noise)

    if hessian not in ("first_order", "gauss_newton"):
        raise ValueError(f"hessian={hessian!r}; use 'first_order' or 'gauss_newton'.")
    H = losses.first_order_information(X0, B, noise, absolute)
    # The first-order information depends on the motions only: a (near) null direction means
    # the data do not determine the unknowns (planar motion, pure translation), whatever the
    # solver reports, the same rank test as ``hecal.crlb``.
    lam = jnp.linalg.eigvalsh(0.5 * (H + H.T))
    rank = jnp.sum(lam > default_rtol(dtype, p) * lam[-1]).astype(jnp.int32)
    identifiable = rank == p

    if hessian == "first_order":
        Hinv_first_order = inverse(H)

    def value_and_grad(X, Z):
        def cost(d):
            return 0.5 * jnp.sum(residuals(d, X, Z) ** 2)

        if absolute:  # the same gradient in closed form, several times cheaper
            f, g = losses.absolute_cost_and_gradient(X, Z, A, B, noise)
        else:
            f, g = jax.value_and_grad(cost)(jnp.zeros(p, dtype))
        if hessian == "first_order":
            Hinv = Hinv_first_order
        else:
            J = jax.jacfwd(residuals)(jnp.zeros(p, dtype), X, Z)
            Hinv = inverse(J.T @ J)
        d = -Hinv @ g
        return f, d, -0.5 * jnp.dot(g, d)

    def move(X, Z, d):
        return losses.retract(X, d[:6]), (losses.retract(Z, d[6:12]) if absolute else Z)

    slack = 8 * jnp.finfo(dtype).eps

    def small(f, d, dec):
        return first_order_stationary(f, d, dec, dtype, rtol)

    def body(c):
        i, X, Z, f, d, dec, alpha, _ = c
        Xc, Zc = move(X, Z, alpha * d)
        fc, dc, decc = value_and_grad(Xc, Zc)
        # Armijo test (g.d = -2 dec); rounding slack so that a converged point is not refused
        accept = fc <= f - 2e-4 * alpha * dec + slack * (1 + jnp.abs(f))
        keep = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
        X, Z = keep(Xc, X), (keep(Zc, Z) if absolute else Z)
        f, d, dec = keep(fc, f), keep(dc, d), keep(decc, dec)
        alpha = jnp.where(accept, 1.0, 0.25 * alpha).astype(dtype)
        done = (accept & small(f, d, dec)) | ~jnp.isfinite(dec)
        return i + 1, X, Z, f, d, dec, alpha, done

    def cond(c):
        i, *_, done = c
        return (i < max_steps) & ~done

    f0, d0, dec0 = value_and_grad(X0, Z0)
    one = jnp.ones((), dtype)
    init = (jnp.zeros((), jnp.int32), X0, Z0, f0, d0, dec0, one, jnp.zeros((), bool))
    i, X, Z, f, d, dec, _, _ = jax.lax.while_loop(cond, body, init)
    finite = jnp.isfinite(dec) & jnp.all(jnp.isfinite(X))
    if absolute:
        finite = finite & jnp.all(jnp.isfinite(Z))
    dof = jnp.maximum(6 * A.shape[0] - p, 1)
    sigma2 = jnp.where(noise.is_unspecified, 2 * f / dof, jnp.ones((), dtype))
    return Estimate(
        X=X,
        Z=Z if absolute else None,
        converged=finite & small(f, d, dec),
        identifiable=identifiable,
        rank=rank,
        cost=f,
        num_steps=i,
        dof=jnp.asarray(dof, jnp.int32),
        sigma2=sigma2,
    )


def refine_batch(A, B, X0, Z0, noise: NoiseModel, noise_axis: int | None = 0) -> Estimate:
    """ML ``(X, Z)`` of a batch of absolute-pose problems, several starts each (jit-friendly).

    Shapes: ``A, B (C, N, 4, 4)``, starts ``X0, Z0 (C, M, 4, 4)`` (``M`` starts per problem, e.g.
    one per closed form); ``noise`` batched along its leading axis (``noise_axis=0``) or shared
    (``None``). Returns an :class:`~hecal.estimate.Estimate` of shape ``(C, M)`` (no covariance).

    :func:`refine_fast` with its fixed first-order Hessian for every start; where that has not
    converged in 12 steps (gross outliers make the first-order model poor), the same solver with
    the Gauss-Newton Hessian recomputed at every step, from the same start, replaces it. The
    fallback is a branch at the batch level (``lax.cond`` on "any identifiable member failed"), so
    batches of clean problems never pay for the Jacobians; every member's result depends on its
    own data only (finished members are frozen), whatever else is in its batch. An
    unidentifiable member converges under no Hessian: it keeps its first-order iterate, is
    reported not identifiable, and does not send its batch to the fallback.
    """
    per_start = (None, None, 0, 0, None)
    per_problem = (0, 0, 0, 0, noise_axis)

    def solve(**kw):
        def one(A, B, X0, Z0, nz):
            return refine_fast(A, B, X0, Z0, nz, **kw)

        return jax.vmap(jax.vmap(one, per_start), per_problem)(A, B, X0, Z0, noise)

    first = solve()
    keep = first.converged | ~first.identifiable

    def fallback(_):
        second = solve(hessian="gauss_newton", max_steps=50)
        return jax.tree.map(
            lambda a, b: jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - keep.ndim)), a, b),
            first,
            second,
        )

    return jax.lax.cond(jnp.all(keep), lambda _: first, fallback, None)


# ------------------------------------------------------------------------- with a time model


class _TimedResidual(eqx.Module):
    """Whitened residuals of ``A_i(phi) X = Z B_i(phi)`` in the chart at ``(X0, Z0, phi0)``."""

    setup: str = eqx.field(static=True)
    robust: str | None = eqx.field(static=True)

    def __call__(self, y, args):
        X0, Z0, timing, phi0, noise, w, c2 = args
        k = timing.n_params
        phi = phi0.at[:k].add(y[12 : 12 + k])
        A, B = timing.pairs(self.setup, phi)
        r = losses.whitened_residuals(y[:12], X0, Z0, A, B, noise).reshape(-1, 6)
        if self.robust is not None:
            r = robust_mod.robust_residuals(r, self.robust, c2)
        return (r * jnp.sqrt(w)[:, None]).reshape(-1)


@partial(jax.jit, static_argnames=("setup", "solver", "backend", "max_steps", "robust", "iterate"))
def _refine_time(timing, X0, Z0, noise, w, c2, setup, solver, backend, max_steps, robust, iterate):
    k = timing.n_params
    dtype = X0.dtype
    phi0 = timing.params(timing.start[0], timing.start[1]).astype(dtype)
    res = _TimedResidual(setup, robust)
    steps = jnp.zeros((), jnp.int32)
    X, Z, phi = X0, Z0, phi0
    if iterate:
        rtol, atol = _tolerances(dtype, None, None)
        y, _, steps = _solve(
            res,
            jnp.zeros(12 + k, dtype),
            (X0, Z0, timing, phi0, noise, w, c2),
            solver,
            backend,
            max_steps,
            rtol,
            atol,
        )
        X, Z, phi = losses.retract(X0, y[:6]), losses.retract(Z0, y[6:12]), phi0.at[:k].add(y[12:])
    args = (X, Z, timing, phi, noise, w, c2)
    zero = jnp.zeros(12 + k, dtype)
    r = res(zero, args)
    J = jax.jacfwd(lambda d: res(d, args))(zero)
    cost = 0.5 * jnp.sum(r**2)
    dof = jnp.maximum(6 * jnp.sum(w > 0) - 12 - k, 1)
    sigma2 = jnp.where(noise.is_unspecified, 2 * cost / dof, jnp.ones((), dtype))
    delta = jnp.linalg.lstsq(J, r)[0]
    dec = 0.5 * jnp.sum((J @ delta) ** 2)
    stationary = first_order_stationary(cost, delta, dec, dtype) | (not iterate)
    cov = laplace_covariance(J, sigma2)
    joint = timing.covariance_in_seconds(cov.covariance)
    return X, Z, phi * timing.scale(dtype), r, cost, sigma2, cov, joint, stationary, dof, steps


def refine_time(
    timing: TimeModel,
    setup: str,
    X0: Float[Array, "4 4"],
    Z0: Float[Array, "4 4"],
    noise: NoiseModel,
    weights: Float[Array, " N"] | None = None,
    c2=robust_mod.CHI2_6[0.95],
    *,
    solver: str = "lm",
    backend: str = "optimistix",
    max_steps: int = 100,
    robust: str | None = None,
    iterate: bool = True,
) -> Estimate:
    """Joint ML of ``X``, ``Z`` and the time parameters of ``timing`` (module docstring).

    ``setup`` is the problem's (absolute poses: ``eye_in_hand``, ``eye_to_hand`` or
    ``robot_world``); ``(X0, Z0)`` and ``timing.start`` the start, ``noise`` the problem's
    (propagated) noise, ``weights`` 0/1 per pair. ``iterate=False`` evaluates the residuals and
    the Laplace covariance at the start. Returns an :class:`~hecal.estimate.Estimate` with
    ``time_offset`` (s), ``clock_drift``, ``joint_covariance`` (``12 + k`` square: X, Z, then the
    offset in s and the drift) and ``covariance`` its ``(X, Z)`` block; ``rank``,
    ``identifiable`` and ``null_space`` are the joint ones (``p = 12 + k``,
    ``hecal.estimate.describe_directions`` names them). No validation (the array layer).
    """
    n = timing.n
    dtype = X0.dtype
    w = jnp.ones(n, dtype) if weights is None else jnp.asarray(weights, dtype)
    X, Z, theta, r, cost, sigma2, cov, joint, stationary, dof, steps = _refine_time(
        timing,
        X0,
        Z0,
        noise,
        w,
        jnp.asarray(c2, dtype),
        setup,
        solver,
        backend,
        max_steps,
        robust,
        iterate,
    )
    return _laplace_estimate(
        X,
        Z,
        cov,
        stationary & jnp.isfinite(cost),
        cost,
        steps,
        dof.astype(jnp.int32),
        r,
        sigma2,
        w > 0,
        covariance=joint[:12, :12],
        time_offset=theta[0],
        clock_drift=theta[1],
        joint_covariance=joint,
        time_model=timing.kind,
    )
