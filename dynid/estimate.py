"""Identification of the base dynamic parameters: :func:`identify`, OLS, weighted LS or
physically consistent, and the figures of merit :func:`rmse`, :func:`relative_error`.

The model (regressor columns, base reduction, excitation check) is :mod:`dynid.problem`'s; the
estimators are :func:`dynid.lsq.least_squares` (``"ols"``), Gautier's two-step
:func:`dynid.lsq.weighted_least_squares` (``"wls"``) and the MAP estimate over log-Cholesky
coordinates of :mod:`dynid.physical_fit` (``"physical"``), with the WLS weights; the result is a
:class:`dynid.identification.Identification`.

- ``"ols"``: ``beta = argmin |Phi beta - tau|^2`` by QR. Covariance (Gautier 1991, and Swevers
  et al. 1997) ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (M - P)``; the relative standard
  deviation ``100 sigma_i / |beta_i|`` (%). This covariance assumes white, equal noise on every
  row; filtered and resampled data have correlated residuals, so treat it as a lower bound there.
- ``"wls"`` (Gautier, "Numerical calculation of the base inertial parameters of robots", 1991,
  and Gautier & Poignet 2001): two steps. OLS first, then each joint's rows weighted by
  ``1 / sigma_j`` with ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals of joint ``j``;
  covariance ``(Phi^T S^-1 Phi)^-1``, ``S = diag(sigma_j^2)``.
- ``"physical"``: the maximum a-posteriori estimate of the *full* parameter vector (PD
  pseudo-inertias, positive rotor inertia, viscous and Coulomb coefficients), see
  :mod:`dynid.physical_fit`.

With ``residual=dynid.HighOrderResidual(...)`` (``"ols"``/``"wls"``) a high-order neural
residual is identified jointly with the base parameters, by regularised least squares with the
prior chosen on these samples (:mod:`dynid.residual`); where blocked cross-validation finds that
it does not lower the held-out error, a :class:`dynid.residual.ResidualNotHelpfulWarning` says so
and the rigid-body estimate is returned unchanged (with the fit's figures in ``.residual``).
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from dynid.friction import FrictionModel
from dynid.identification import Identification
from dynid.lsq import least_squares, weighted_least_squares
from dynid.physical_fit import identify_physical
from dynid.problem import (
    IdentificationSetup,
    base_selection,
    check_excitation,
    check_sample_states,
    condition_number,
    identification_regressor,
    identification_setup,
    sample_arrays,
)
from dynid.residual import warn_not_helpful
from dynid.robot import Robot

__all__ = ["identify", "rmse", "relative_error"]

Method = Literal["ols", "wls", "physical"]


def identify(
    robot: Robot,
    samples,
    method: Method = "wls",
    friction: str | FrictionModel = "viscous+coulomb",
    eps: float = 0.01,
    offsets: bool = True,
    base=None,
    setup: IdentificationSetup | None = None,
    initial=None,
    prior_std: float = 1.0,
    rcond: float | None = None,
    max_steps: int = 100,
    progress: bool = False,
    residual=None,
) -> Identification:
    """Identify the base parameters of ``robot`` from ``samples`` (see the module docstring).

    ``samples`` has ``q, qd, qdd, tau`` arrays ``(T, n)`` (``dynid.preprocess(log)``).
    ``method``: ``"ols"``, ``"wls"`` (default) or ``"physical"``. ``friction``, ``eps`` (rad/s,
    the Coulomb smoothing ``tanh(qd / eps)``) and ``offsets`` choose the friction columns
    (:mod:`dynid.friction`). ``base``: a precomputed ``dynid.base_parameters(robot)``;
    ``setup``: a precomputed :func:`identification_setup` (overrides friction/eps/offsets/base).
    For ``"physical"``: ``initial`` a full vector ``[pi (10 n), Ia (n), friction]`` to start
    from (default: the robot's inertials and armature, the friction of the least-squares
    estimate), ``prior_std`` the prior's width in log-Cholesky coordinates, ``max_steps`` the
    Levenberg-Marquardt budget. ``residual``: a residual model (``dynid.HighOrderResidual()``)
    identified jointly with the base parameters of ``"ols"``/``"wls"`` (module docstring).
    Raises ``ValueError`` for wrong shapes, NaN, and :class:`NotExcitedError` for data that
    leave base parameters unexcited.
    """
    if method not in ("ols", "wls", "physical"):
        raise ValueError(f"method must be 'ols', 'wls' or 'physical', got {method!r}")
    if residual is not None:
        if not callable(getattr(residual, "fit", None)):
            raise TypeError(
                "residual must be a residual model such as dynid.HighOrderResidual(order=2), "
                f"got {type(residual).__name__}"
            )
        if method == "physical":
            raise ValueError(
                "residual= works with method='ols' or 'wls' (a linear joint fit); the physical "
                "estimate has no residual model"
            )
    if setup is None:
        setup = identification_setup(robot, friction, eps=eps, offsets=offsets, base=base)
    elif setup.robot.n_joints != robot.n_joints:
        raise ValueError("setup was built for another robot")
    q, qd, qdd, tau = check_sample_states(
        robot, **dict(zip(("q", "qd", "qdd", "tau"), sample_arrays(samples), strict=True))
    )
    T, n = q.shape
    P = setup.n_base
    if T * n <= P + n:
        raise ValueError(
            f"{T} samples x {n} joints = {T * n} equations for {P} base parameters: need more "
            "samples than parameters (and many more for a useful estimate)"
        )
    bar = _progress(progress, 4 if method == "physical" else 3)
    Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
    Phi = Phi_full[..., jnp.asarray(base_selection(setup))]
    bar("regressor")
    check_excitation(Phi, setup.names, rcond)
    cond = condition_number(Phi)
    ols = least_squares(Phi, tau)
    bar("least squares")
    if method == "ols":
        bar("done")
        est = Identification(
            setup, "ols", ols.beta, ols.covariance, setup.names, ols.beta, ols.covariance,
            ols.residual_std, jnp.ones(n, Phi.dtype), cond, T,
        )  # fmt: skip
        return est if residual is None else _with_residual(est, residual, Phi, tau, q, qd)
    _, w, wls = weighted_least_squares(Phi, tau, ols=ols)
    bar("weighted least squares")
    if method == "wls":
        est = Identification(
            setup, "wls", wls.beta, wls.covariance, setup.names, wls.beta, wls.covariance,
            wls.residual_std, w, cond, T,
        )  # fmt: skip
        return est if residual is None else _with_residual(est, residual, Phi, tau, q, qd)
    return identify_physical(setup, Phi_full, tau, w, wls, cond, initial, prior_std, max_steps, bar)


def _with_residual(est: Identification, residual, Phi, tau, q, qd) -> Identification:
    # OLS keeps one pooled noise level (no per-joint reweighting); WLS re-estimates it
    fit = residual.fit(
        est.setup,
        Phi,
        tau,
        q,
        qd,
        est.joint_weights,
        reweight=None if est.method == "wls" else False,
    )
    if not fit.helps:
        warn_not_helpful(fit)
        return eqx.tree_at(lambda e: e.residual, est, fit, is_leaf=lambda x: x is None)
    P = fit.beta.shape[0]
    return Identification(
        est.setup, est.method, fit.beta, fit.covariance[:P, :P], est.names, fit.beta,
        fit.covariance[:P, :P], fit.noise_std, fit.joint_weights, est.condition_number,
        est.n_samples, residual=fit,
    )  # fmt: skip


def _progress(enabled: bool, total: int):
    if not enabled:
        return lambda stage: None
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc="identify", unit="stage")

    def step(stage: str):
        bar.set_postfix_str(stage)
        bar.update(1)
        if bar.n >= bar.total:
            bar.close()

    return step


# --------------------------------------------------------------------------------------------
# Figures of merit


def rmse(predicted, measured) -> np.ndarray:
    """Per-joint root-mean-square error (N m)."""
    e = np.asarray(predicted) - np.asarray(measured)
    return np.sqrt(np.mean(e * e, axis=0))


def relative_error(predicted, measured) -> float:
    """``|tau_pred - tau_meas|_F / |tau_meas|_F`` over all samples and joints."""
    e = np.asarray(predicted) - np.asarray(measured)
    return float(np.linalg.norm(e) / np.linalg.norm(np.asarray(measured)))
