"""Identification from logs without time: rows of joint positions and torques in time order,
recorded while the robot moves slowly (:func:`identify_static`), and their held-out
prediction by blocked cross-validation (:func:`held_out_predictions`).

Model. Without time stamps there is no velocity or acceleration, only the position change
between consecutive rows. At rest, or moving slowly enough, the joint torques are those of
gravity and friction:

    tau_t = W_g(q_t) beta_g + kappa m_t + F(s_t) beta_f + e_t,

* ``W_g(q) = W(q, 0, 0)[:, base]`` the gravity regressor's base columns: gravity acts through
  each link's mass and first moment ``m c`` alone, and only the combinations of them that the
  gravity torques see are identifiable, Gautier's numerical base set of the regressor stacked
  over random states at rest (``dynid.base_parameters(robot, static=True)``: 12 of the Med 7's
  70 inertial parameters, named after the first independent column of each group, e.g.
  ``link_2.m_cx``; ``BaseParameters.groups`` writes each as its combination);
* ``kappa m_t`` (``inertia=True``): the robot's *nominal* inertial and Coriolis torque
  computed with the per-row differences, times one coefficient ``kappa = 1 / dt^2`` (s^-2)
  for the unknown sample interval ``dt`` (:mod:`dynid.identification.setup`: exact for a constant
  ``dt``, since that torque is homogeneous of degree 2 in ``1 / dt``). A log recorded
  "slowly" may still carry inertial torques well above its friction (about 2 N m on the Med
  7's shoulder, whose log turns out to be sampled at 100 Hz); their parameters are not
  identified (a slow log does not excite them), the nominal model's are used, scaled;
* ``F(s_t) beta_f``: per joint a Coulomb coefficient on the friction state ``s_t`` in
  ``[-1, 1]`` (:func:`dynid.model.friction.friction_state`: the sign of the position change
  ``q_t - q_(t-1)``, a joint moving when that exceeds a threshold of 100 position-resolution
  steps; at rest no Coulomb term, ``at_rest="zero"``, or the last motion's, ``"hold"``;
  Dahl's pre-sliding with ``presliding=x0``) and a constant offset;
* ``e_t`` the error. Noise model: zero mean, a variance ``sigma_j^2`` per joint (joints
  differ by orders of magnitude: 0.03 to 0.7 N m on the Med 7's moving rows), independent
  between joints, and possibly correlated in time (torque ripple, vibration, model error
  that changes slowly along the path).

Estimate: ordinary least squares, or (default) Gautier's two steps, each joint's rows weighted by
``1 / sigma_j`` from the OLS residuals (:func:`robocal.lsq.weighted_least_squares`; without the
weights the joints with large torques set the shared gravity parameters and the small
wrist joints absorb their errors). Covariance: ``(Phi^T S^-1 Phi)^-1`` for white errors; for
errors correlated in time the estimate of :func:`robocal.hac.hac_covariance` (the residuals'
long-run covariance between joints, Parzen kernel, bandwidth from the residuals). Which one
(``covariance="auto"``, the default) is decided by the residuals' lag-1 autocorrelation
``rho_j = sum_t r_t r_(t-1) / sum_t r_t^2`` per joint: for independent errors ``sqrt(T) rho_j``
is approximately standard normal (Bartlett 1946; Box and Pierce 1970), so the residuals count
as correlated when ``max_j sqrt(T) |rho_j|`` exceeds the normal quantile ``1 - 0.01 / (2 n)``
(a two-sided test at 1 % over the ``n`` joints, Bonferroni; :func:`residuals_correlated`).
The stationary long-run covariance averages the error over the rows: where the error grows
with motion (on the Med 7, row to row, 0.001-0.03 N m at rest, 0.03-0.7 N m moving) the
covariance is that of an average row.

Held-out prediction (:func:`held_out_predictions`): ``k`` contiguous blocks of the rows in
turn (blocked cross-validation, Bergmeir and Benitez, "On the use of cross-validation for
time series predictor evaluation", Inf. Sci. 191, 2012), each predicted by a fit to the other
rows less ``gap`` rows on either side of the block, so that errors correlated in time do not
carry the held-out torques into the fit (Racine, "Consistent cross-validatory model-selection
for dependent data: hv-block cross-validation", J. Econometrics 99, 2000). The regressor of
every row is computed once from the whole position sequence: a row's friction state and
differences come from its neighbours' positions (inputs, not torques).

References: M. Gautier, "Numerical calculation of the base inertial parameters of robots",
J. Robotic Systems 8(4), 1991; M. Gautier and P. Poignet, "Extended Kalman filtering and
weighted least squares dynamic identification of robot", Control Eng. Practice 9, 2001;
M. S. Bartlett, "On the theoretical specification and sampling properties of autocorrelated
time-series", J. R. Stat. Soc. Suppl. 8, 1946; G. E. P. Box and D. A. Pierce, "Distribution of
residual autocorrelations in autoregressive-integrated moving average time series models",
J. Am. Stat. Assoc. 65, 1970.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import scipy.stats
from jaxtyping import Array, Float

from dynid.identification.result import Identification
from dynid.identification.setup import (
    IdentificationSetup,
    check_excitation,
    check_sample_states,
    check_torque_scale,
    condition_number,
    static_regressor,
    static_setup,
)
from dynid.model.base import base_parameters
from dynid.model.robot import Robot
from robocal.hac import COVARIANCES, autocovariance, hac_bandwidth, hac_covariance
from robocal.lsq import least_squares, weighted_least_squares

__all__ = [
    "identify_static",
    "fit_static",
    "residual_autocorrelation",
    "residuals_correlated",
    "CORRELATION_LEVEL",
    "blocked_folds",
    "HeldOut",
    "held_out_predictions",
]

CORRELATION_LEVEL = 0.01
"""Level of the test for correlated residuals over all joints (module docstring)."""

_METHODS = ("ols", "wls")


def identify_static(
    robot: Robot,
    q: Float[Array, "T n"],
    tau: Float[Array, "T n"],
    *,
    method: str = "wls",
    coulomb: bool = True,
    offsets: bool = True,
    at_rest: str = "zero",
    presliding: float = 0.0,
    inertia: bool = False,
    threshold=None,
    covariance: str = "auto",
    bandwidth: float | None = None,
    base=None,
    setup: IdentificationSetup | None = None,
    rcond: float | None = None,
    check_units: bool = True,
) -> Identification:
    """Identify the gravity base parameters and the friction of ``robot`` from rows of
    positions ``q (T, n)`` (rad) and joint torques ``tau (T, n)`` (N m) in time order, without
    time stamps (module docstring).

    ``method``: ``"wls"`` (default; Gautier's two steps) or ``"ols"``. ``coulomb``,
    ``offsets``: the friction columns; ``at_rest`` (``"zero"``: no Coulomb term on rows where
    the joint does not move; ``"hold"``: the last motion's), ``presliding`` (Dahl's length,
    rad; 0: Coulomb's sign), ``threshold`` (rad, scalar or per joint; default 100 steps of the
    positions' resolution): the friction state (:func:`dynid.model.friction.friction_state`).
    ``inertia=True``: the nominal inertial torque times a fitted ``inertia.kappa = 1 / dt^2``
    (s^-2). ``covariance``: ``"auto"`` (default: ``"hac"`` when the residuals are correlated
    in time, :func:`residuals_correlated`, else ``"white"``), ``"hac"`` or ``"white"``;
    ``bandwidth`` the HAC's (rows). ``base``: a precomputed ``dynid.base_parameters(robot,
    static=True)``; ``setup``: a precomputed :func:`dynid.identification.setup.static_setup`
    (overrides the model options). ``check_units``: refuse torques off the scale of the nominal
    gravity torques (:func:`dynid.identification.setup.check_torque_scale`).

    Returns a :class:`dynid.Identification` (``covariance_kind`` says which covariance;
    ``predict(q)`` predicts other rows in time order). Raises ``ValueError`` for wrong
    shapes, NaN or inf, :class:`dynid.TorqueUnitError`, and :class:`dynid.NotExcitedError`
    for a log that leaves base parameters unexcited (a joint that never moves has no
    Coulomb coefficient: ``coulomb=False``, or move it).
    """
    if method not in _METHODS:
        raise ValueError(f"method must be 'ols' or 'wls' for a log without time, got {method!r}")
    if covariance not in ("auto", *COVARIANCES):
        raise ValueError(f"covariance must be 'auto', 'hac' or 'white', got {covariance!r}")
    q, tau = check_sample_states(robot, q=q, tau=tau)
    if setup is None:
        setup = static_setup(
            robot, q, coulomb=coulomb, offsets=offsets, at_rest=at_rest,
            presliding=presliding, inertia=inertia, threshold=threshold, base=base,
        )  # fmt: skip
    elif setup.static is None:
        raise ValueError(
            "setup is that of a log with time (dynid.identification_setup): build a static "
            "one with dynid.identification.setup.static_setup(robot, q)"
        )
    elif setup.robot.n_joints != robot.n_joints:
        raise ValueError("setup was built for another robot")
    T, n = q.shape
    if T * n <= setup.n_base + n:
        raise ValueError(
            f"{T} rows x {n} joints = {T * n} equations for {setup.n_base} base parameters: "
            "need more rows than parameters (and many more for a useful estimate)"
        )
    if check_units:
        check_torque_scale(robot, q, tau)
    Phi = static_regressor(setup, q)
    return fit_static(setup, Phi, tau, method, covariance, bandwidth, rcond)


def fit_static(
    setup: IdentificationSetup,
    Phi: Float[Array, "T n P"],
    tau: Float[Array, "T n"],
    method: str = "wls",
    covariance: str = "auto",
    bandwidth: float | None = None,
    rcond: float | None = None,
    groups=None,
) -> Identification:
    """The estimate of :func:`identify_static` from its regressor ``Phi``
    (:func:`dynid.identification.setup.static_regressor`, or some of its rows) and torques ``tau``.
    ``groups (T,)``: the contiguous segment (0, 1, ...) of each row when the rows are not one
    run of the log (a fit around a held-out block): no products of residuals across them."""
    Phi, tau = jnp.asarray(Phi), jnp.asarray(tau)
    T, n = tau.shape
    check_excitation(Phi, setup.names, rcond)
    cond = condition_number(Phi)
    ols = least_squares(Phi, tau)
    if method == "ols":
        fitted, w, row_w = ols, jnp.ones(n, Phi.dtype), None
    else:
        fit = weighted_least_squares(Phi, tau, ols=ols)
        fitted, w = fit.wls, fit.weights
        row_w = w
    n_groups = 1 if groups is None else int(np.max(groups)) + 1
    kind = covariance
    if kind == "auto":
        # the residuals as the fit weighted them: each joint's rows at its own noise level
        r = np.asarray(fitted.residuals) * np.asarray(w)[None, :]
        kind = "hac" if residuals_correlated(r, groups=groups) else "white"
    bw = None
    cov = fitted.covariance
    if kind == "hac":
        h = hac_covariance(
            Phi, fitted.residuals, row_w, bandwidth,
            groups=None if groups is None else jnp.asarray(groups), n_groups=n_groups,
        )  # fmt: skip
        cov, bw = h.covariance, float(h.bandwidth)
    return Identification(
        setup, method, fitted.beta, cov, setup.names, fitted.beta, cov, fitted.residual_std, w,
        cond, T, covariance_kind=kind, hac_bandwidth=bw,
    )  # fmt: skip


def residual_autocorrelation(residuals: Float[Array, "T n"], groups=None) -> np.ndarray:
    """The lag-1 autocorrelation ``rho_j = sum_t r_t r_(t-1) / sum_t r_t^2`` of each joint's
    residuals ``(T, n)`` (pairs across the segments of ``groups (T,)`` left out)."""
    r = np.asarray(residuals, dtype=np.float64)
    pair = r[1:] * r[:-1]
    if groups is not None:
        g = np.asarray(groups)
        pair = pair * (g[1:] == g[:-1])[:, None]
    ss = np.sum(r * r, axis=0)
    return np.sum(pair, axis=0) / np.where(ss > 0, ss, 1.0)


def residuals_correlated(
    residuals: Float[Array, "T n"], level: float = CORRELATION_LEVEL, groups=None
) -> bool:
    """Whether residuals ``(T, n)`` are correlated in time: ``max_j sqrt(T) |rho_j|`` beyond
    the two-sided normal quantile at ``level / n`` (module docstring)."""
    r = np.asarray(residuals)
    T, n = r.shape
    rho = residual_autocorrelation(r, groups)
    z = scipy.stats.norm.ppf(1.0 - level / (2.0 * n))
    return bool(np.max(np.abs(rho)) * math.sqrt(T) > z)


def blocked_folds(T: int, folds: int = 5, gap: int = 0) -> list[tuple[np.ndarray, slice]]:
    """``folds`` contiguous blocks of ``T`` rows, each as ``(train_rows, test_block)``: the
    indices of the rows that fit (all but the block and ``gap`` rows on either side of it)
    and the block's slice."""
    if folds < 2 or folds > T:
        raise ValueError(f"folds must be between 2 and the {T} rows, got {folds}")
    if gap < 0:
        raise ValueError(f"gap must be >= 0 rows, got {gap}")
    edges = np.linspace(0, T, folds + 1).round().astype(int)
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        keep = np.ones(T, bool)
        keep[max(0, a - gap) : min(T, b + gap)] = False
        out.append((np.flatnonzero(keep), slice(int(a), int(b))))
    return out


class HeldOut(NamedTuple):
    """:func:`held_out_predictions`' result: ``predicted (T, n)`` (N m) every row's torque from
    the fit that left its block out, ``fold (T,)`` the block of each row, ``options`` the model
    options of each block's fit (chosen by the inner cross-validation when there were
    candidates), ``gap`` the rows left out on either side of each block."""

    predicted: np.ndarray
    fold: np.ndarray
    options: tuple[dict, ...]
    gap: int


def _score(pred, tau) -> float:
    # every joint counts the same, whatever its torque scale: mean log mean-squared error
    mse = np.mean((np.asarray(pred) - np.asarray(tau)) ** 2, axis=0)
    return float(np.mean(np.log(np.maximum(mse, np.finfo(np.float64).tiny))))


def _beta(Phi: np.ndarray, tau: np.ndarray, method: str, names) -> np.ndarray:
    """:func:`fit_static`'s estimate alone, in numpy: the many fits of a cross-validation
    have as many row counts, each a new compilation for the JAX solvers."""
    check_excitation(Phi, names, None)
    T, n, P = Phi.shape
    beta = np.linalg.lstsq(Phi.reshape(-1, P), tau.reshape(-1), rcond=None)[0]
    if method == "wls":
        # Gautier's second step, the weights of robocal.lsq.weighted_least_squares
        r = tau - Phi @ beta
        sigma = np.sqrt(np.sum(r * r, axis=0) / (T - P / n))
        w = 1.0 / np.maximum(sigma, np.finfo(np.float64).tiny)
        A = (Phi * w[None, :, None]).reshape(-1, P)
        beta = np.linalg.lstsq(A, (tau * w).reshape(-1), rcond=None)[0]
    return beta


def _gap(setup, Phi: np.ndarray, tau: np.ndarray, method: str) -> int:
    """The HAC bandwidth (rows, rounded up) of the residuals of the fit to every row: beyond
    it the kernel takes their correlation as spent (:func:`robocal.hac.hac_bandwidth`)."""
    T, n, P = Phi.shape
    r = tau - Phi @ _beta(Phi, tau, method, setup.names)
    r = r / np.maximum(np.sqrt(np.mean(r * r, axis=0)), np.finfo(np.float64).tiny)
    b = hac_bandwidth(autocovariance(jnp.asarray(r)))
    return int(math.ceil(float(b)))


def held_out_predictions(
    robot: Robot,
    q: Float[Array, "T n"],
    tau: Float[Array, "T n"],
    *,
    folds: int = 5,
    gap: int | None = None,
    candidates: Sequence[dict] | None = None,
    inner_folds: int = 4,
    method: str = "wls",
    check_units: bool = True,
    **options,
) -> HeldOut:
    """Predict each of ``folds`` contiguous blocks of the rows ``(q, tau)`` from a fit to the
    others, ``gap`` rows on either side of the block left out (module docstring; default: the
    HAC bandwidth of the residuals of the first candidate's fit to every row, rounded up: the
    rows over which the residuals are taken to stay correlated).

    ``options``: the model options of :func:`identify_static` (``inertia``, ``at_rest``,
    ``presliding``, ``threshold``, ``coulomb``, ``offsets``). ``candidates``: a list of such
    option dicts, among which each block's fit chooses by an inner blocked cross-validation
    (``inner_folds`` blocks of its own rows, the same ``gap``; the lowest mean over joints of
    the log held-out mean squared error), so that the choice never sees the block it predicts.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be 'ols' or 'wls' for a log without time, got {method!r}")
    q, tau = check_sample_states(robot, q=q, tau=tau)
    if check_units:
        check_torque_scale(robot, q, tau)
    T = q.shape[0]
    cands = [dict(options)] if candidates is None else [{**options, **c} for c in candidates]
    base = base_parameters(robot, include=("inertial",), static=True)  # one for every candidate
    setups = [static_setup(robot, q, base=base, **c) for c in cands]
    Phis = [np.asarray(static_regressor(s, q)) for s in setups]
    tau_np = np.asarray(tau)
    if gap is None:
        gap = _gap(setups[0], Phis[0], tau_np, method)
    predicted = np.zeros_like(tau_np)
    fold = np.zeros(T, int)
    chosen = []
    for k, (rows, block) in enumerate(blocked_folds(T, folds, gap)):
        best = 0
        if len(cands) > 1:
            scores = []
            for s, Phi in zip(setups, Phis, strict=True):
                pred = np.zeros((rows.size, tau_np.shape[1]))
                for inner, iblock in blocked_folds(rows.size, inner_folds, gap):
                    beta = _beta(Phi[rows[inner]], tau_np[rows[inner]], method, s.names)
                    pred[iblock] = Phi[rows[iblock]] @ np.asarray(beta)
                scores.append(_score(pred, tau_np[rows]))
            best = int(np.argmin(scores))
        beta = _beta(Phis[best][rows], tau_np[rows], method, setups[best].names)
        predicted[block] = Phis[best][block] @ np.asarray(beta)
        fold[block] = k
        chosen.append(cands[best])
    return HeldOut(predicted, fold, tuple(chosen), int(gap))
