"""Identification of the base dynamic parameters: :func:`identify`, OLS, weighted LS or
physically consistent, and the figures of merit :func:`rmse`, :func:`relative_error`.

The model (regressor columns, base reduction, excitation check) is
:mod:`dynid.identification.setup`'s; the
estimators are :func:`robocal.lsq.least_squares` (``"ols"``), Gautier's two-step
:func:`robocal.lsq.weighted_least_squares` (``"wls"``) and the convex estimate under the LMIs of
physical consistency of :mod:`dynid.identification.physical_fit` (``"physical"``, an interior point
with a certified duality gap), with the WLS weights; the result is a
:class:`dynid.identification.result.Identification`.

- ``"ols"``: ``beta = argmin |Phi beta - tau|^2`` by QR. Covariance (Gautier 1991, and Swevers
  et al. 1997) ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (M - P)``; the relative standard
  deviation ``100 sigma_i / |beta_i|`` (%). This covariance assumes white, equal noise on every
  row; filtered and resampled data have correlated residuals, for which it is a lower bound
  (``covariance="white"``; the default ``"hac"`` is below).
- ``"wls"`` (Gautier, "Numerical calculation of the base inertial parameters of robots", 1991,
  and Gautier & Poignet 2001): two steps. OLS first, then each joint's rows weighted by
  ``1 / sigma_j`` with ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals of joint ``j``;
  covariance ``(Phi^T S^-1 Phi)^-1``, ``S = diag(sigma_j^2)`` for white residuals.
- ``covariance="hac"`` (default for ``"ols"``/``"wls"``): the estimate's covariance for
  residuals correlated in time, as :func:`dynid.preprocess`'s resampling and zero-phase filter
  make them: ``B^-1 (sum_kl Omega_kl N_kl) B^-1`` with ``Omega`` the residuals' long-run
  covariance between joints (Parzen kernel, bandwidth from the residuals' own correlation),
  corrected for the dimensions the fit removed (:mod:`robocal.hac`). On the default TX90
  impairment sweep the white covariance is optimistic by a factor of 4-8 in variance.
- ``"physical"``: the maximum a-posteriori estimate of the *full* parameter vector (PD
  pseudo-inertias, positive rotor inertia, viscous and Coulomb coefficients), see
  :mod:`dynid.identification.physical_fit`.

With ``residual=dynid.HighOrderResidual(...)`` (``"ols"``/``"wls"``) a high-order neural
residual is identified jointly with the base parameters, by regularised least squares with the
prior chosen on these samples (:mod:`dynid.identification.residual`); where blocked
cross-validation finds that it does not lower the held-out error, a
:class:`dynid.identification.residual.ResidualNotHelpfulWarning` says so
and the rigid-body estimate is returned unchanged (with the fit's figures in ``.residual``).

Before any estimate the data are checked at the boundary, because a wrong input fits as well as
a right one: non-finite values are refused with the column and the first bad row
(:class:`dynid.JointLog`, :func:`dynid.identification.setup.check_sample_states`), and the torques'
scale is compared with the gravity torques of the robot's nominal inertials at the logged positions
(:func:`dynid.identification.setup.check_torque_scale`; a torque log in mN m fits to 0.07 % with
every parameter 1000 times too large). A ratio beyond 30 either way raises
:class:`dynid.identification.setup.TorqueUnitError` naming the likely factor; ``check_units=False``
skips the check for a robot whose nominal inertials are known to be far off.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from dynid.data.log import JointLog
from dynid.identification.overfitting import N_FOLDS, cross_validate
from dynid.identification.physical_fit import identify_physical
from dynid.identification.residual import warn_not_helpful
from dynid.identification.result import Identification
from dynid.identification.selection import Selection, select_defaults
from dynid.identification.setup import (
    IdentificationSetup,
    base_selection,
    check_excitation,
    check_sample_states,
    check_torque_scale,
    condition_number,
    identification_regressor,
    identification_setup,
    sample_arrays,
)
from dynid.model.friction import FrictionModel
from dynid.model.robot import Robot
from dynid.model.transmission import motor_columns
from robocal.hac import COVARIANCES, hac_covariance
from robocal.lsq import least_squares, weighted_least_squares

__all__ = ["identify", "rmse", "relative_error"]

Method = Literal["ols", "wls", "physical"]


def identify(
    robot: Robot,
    samples,
    method: Method = "wls",
    friction: str | FrictionModel | None = None,
    eps: float | None = None,
    offsets: bool = True,
    base=None,
    setup: IdentificationSetup | None = None,
    initial=None,
    prior_std: float = 1.0,
    rcond: float | None = None,
    max_steps: int = 100,
    progress: bool = False,
    residual=None,
    log_offsets: bool = False,
    currents: bool = False,
    gains=None,
    payloads=None,
    selection: Selection | None = None,
    covariance: str = "hac",
    bandwidth: float | None = None,
    check_units: bool = True,
    cv_folds: int = N_FOLDS,
) -> Identification:
    """Identify the base parameters of ``robot`` from ``samples`` (see the module docstring).

    ``samples`` has ``q, qd, qdd, tau`` arrays ``(T, n)`` (``dynid.preprocess(log)``), or is the
    raw identification :class:`dynid.JointLog` itself: then the preprocessing cutoff, the
    Coulomb smoothing and the friction model are chosen by blocked cross-validation on that log
    alone (:func:`dynid.select_defaults`, :mod:`dynid.identification.selection`;
    ``friction``/``eps`` given fix those choices, ``selection=`` a precomputed or custom-grid one),
    the log is preprocessed with the chosen cutoff (``selection.preprocess(log)``, which also
    prepares new logs to predict) and ``Identification.selection`` reports every candidate's score
    and the choice. ``method``: ``"ols"``, ``"wls"`` (default) or ``"physical"``. ``friction``,
    ``eps`` (rad/s, the Coulomb smoothing ``tanh(qd / eps)``, ``0``: ``sign(qd)``) and ``offsets``
    choose the friction columns (:mod:`dynid.model.friction`; for samples the defaults are
    ``"viscous+coulomb"``
    and ``eps = 0.01``). ``base``: a precomputed ``dynid.base_parameters(robot)``;
    ``setup``: a precomputed :func:`identification_setup` (overrides friction/eps/offsets/base).
    For ``"physical"``: ``initial`` a full vector ``[pi (10 n), Ia (n), friction]`` to start
    from (default: the robot's inertials and armature, the friction of the least-squares
    estimate), ``prior_std`` the prior's width relative to each body's scale
    (:func:`dynid.identification.physical_fit.prior_widths`), ``max_steps`` the interior point's
    Newton budget. ``residual``: a residual model (``dynid.HighOrderResidual()``)
    identified jointly with the base parameters of ``"ols"``/``"wls"`` (module docstring).
    Several logs: ``samples`` a list ``[samples_1, samples_2, ...]`` (different trajectories,
    days, payloads) of the same robot, identified together (:func:`_identify_logs`): one set of
    base parameters; for ``"wls"``/``"physical"`` each log's rows weighted by its own noise per
    joint, estimated from the OLS residuals (``Identification.log_noise_std``); with
    ``log_offsets=True`` a torque offset per log and joint (a sensor or current offset that
    drifts between sessions; ``Identification.log_offsets``).
    Currents (:func:`_identify_drive_gains`): with ``currents=True`` the ``tau`` arrays of the
    samples hold motor currents (A, one per motor: the joints' without a transmission) and the
    motor torques are ``gains * current``. Known ``gains (n,)`` (N m / A at the motor) convert
    them; without them the gains are identified with the base parameters from several logs of
    which at least one carries a known payload: ``payloads`` (one entry per log: ``None`` or
    the payload's 10 inertial parameters on the last link, about its frame origin, Pinocchio's
    order). ``payloads`` with torque logs subtracts the payloads' known torques.
    ``Identification.drive_gains``/``drive_gains_std`` report the gains.
    ``covariance``: ``"hac"`` (default) or ``"white"``, the covariance of an ``"ols"``/``"wls"``
    estimate for residuals correlated in time or independent (module docstring); ``bandwidth``
    the HAC's Parzen bandwidth in samples (default: from the residuals, :mod:`robocal.hac`).
    ``Identification.covariance_kind`` says which was used.
    ``check_units`` (default ``True``): refuse torques whose scale is not that of the robot's
    nominal gravity torques (median over the gravity-loaded joints of the ratio of RMS measured
    to RMS nominal gravity torque outside ``[1 / 30, 30]``: 10 for nominal masses within an
    order of magnitude, times 3 for the dynamic and friction share; a unit prefix error is 1000)
    with :class:`dynid.identification.setup.TorqueUnitError`, which names the likely factor (1000:
    mN m given for N m; for currents, mA or gains in the wrong unit). It runs on every log, on the
    raw log before the cross-validation, and on currents times the stated ``gains``; currents
    without gains (gains identified) have no scale to check. Pass ``False`` when the nominal
    inertials are known to be far off. ``cv_folds`` (default 5; ``0``: off): the blocked
    cross-validation of the estimate on that
    many contiguous blocks of each log, whose verdict on overfitting is
    ``Identification.cross_validation`` (:mod:`dynid.identification.overfitting`: held-out against
    in-sample error and each parameter's spread over the folds against their exact law under the
    fit's noise model, the share of the noise the fit absorbs; a ``"physical"`` estimate is
    cross-validated with WLS). For preprocessed samples
    (:class:`dynid.Samples`) a fold's fit leaves out ``2 rate / cutoff`` samples on either side
    of its held-out block, which the low-pass filter correlates with it.
    Raises ``ValueError`` for wrong shapes, NaN or inf (naming the column and the first bad
    row), :class:`dynid.identification.setup.TorqueUnitError` for torques in an implausible unit and
    :class:`NotExcitedError` for data that leave base parameters unexcited.
    """
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
    if not (isinstance(cv_folds, int) and (cv_folds == 0 or cv_folds >= 2)):
        raise ValueError(f"cv_folds must be 0 (off) or an integer >= 2, got {cv_folds!r}")
    if method not in ("ols", "wls", "physical"):
        raise ValueError(f"method must be 'ols', 'wls' or 'physical', got {method!r}")
    if isinstance(samples, JointLog) or selection is not None:
        if currents or payloads is not None or log_offsets:
            raise ValueError(
                "currents, payloads and log_offsets take preprocessed samples: choose the "
                "defaults with dynid.select_defaults(robot, log) and pass selection.preprocess(log)"
            )
        if check_units and isinstance(samples, JointLog):
            # on the raw log, before the cross-validation spends minutes on it
            q, tau = check_sample_states(robot, q=samples.q, tau=samples.tau)
            check_torque_scale(robot, q, tau)
        return _identify_log(
            robot, samples, method, friction, eps, offsets, base, setup, selection,
            dict(initial=initial, prior_std=prior_std, rcond=rcond, max_steps=max_steps,
                 progress=progress, residual=residual, covariance=covariance,
                 bandwidth=bandwidth, check_units=False, cv_folds=cv_folds),
        )  # fmt: skip
    friction = "viscous+coulomb" if friction is None else friction
    eps = 0.01 if eps is None else eps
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
    elif setup.static is not None:
        raise ValueError(
            "setup is that of a log without time (dynid.identification.setup.static_setup): "
            "identify it "
            "with dynid.identify_static(robot, q, tau, setup=setup)"
        )
    if currents or payloads is not None:
        logs = list(samples) if isinstance(samples, list | tuple) else [samples]
        payloads = _check_payloads(payloads, len(logs), robot.n_joints)
        if currents and gains is None:
            if method == "physical" or residual is not None or log_offsets:
                raise ValueError(
                    "identifying drive gains works with method='ols'/'wls' alone (no residual=, "
                    "no log_offsets): identify them first, then pass gains= to the others"
                )
            return _identify_drive_gains(robot, setup, logs, payloads, method, rcond)
        g = None
        if currents:
            g = np.asarray(gains, dtype=np.float64).reshape(-1)
            if g.shape != (robot.n_joints,) or not np.all(np.isfinite(g)) or np.any(g == 0):
                raise ValueError(
                    f"gains must be {robot.n_joints} finite non-zero drive gains (N m / A at the "
                    f"motor), got {np.asarray(gains).tolist()}"
                )
        logs = [
            _joint_torques(robot, setup, smp, g, pl) for smp, pl in zip(logs, payloads, strict=True)
        ]
        if check_units:
            # the joint torques the currents and gains stand for, payloads removed
            for k, lg in enumerate(logs):
                where = f"log {k + 1} of {len(logs)}: " if len(logs) > 1 else ""
                check_torque_scale(
                    robot, lg.q, lg.tau, setup.friction, currents=g is not None, where=where
                )
        samples = logs if isinstance(samples, list | tuple) else logs[0]
        est = identify(
            robot, samples, method, setup=setup, initial=initial, prior_std=prior_std,
            rcond=rcond, max_steps=max_steps, progress=progress, residual=residual,
            log_offsets=log_offsets, covariance=covariance, bandwidth=bandwidth,
            check_units=False, cv_folds=cv_folds,
        )  # fmt: skip
        if g is None:
            return est
        dt = est.base_parameters.dtype
        return eqx.tree_at(
            lambda e: (e.drive_gains, e.drive_gains_std),
            est,
            (jnp.asarray(g, dt), jnp.zeros(g.shape, dt)),
            is_leaf=lambda x: x is None,
        )
    if isinstance(samples, list | tuple):
        if residual is not None:
            raise ValueError(
                "residual= takes one log; identify several logs without it, or concatenate them"
            )
        return _identify_logs(
            robot, list(samples), method, setup, log_offsets, initial, prior_std, rcond,
            max_steps, _progress(progress, 4 if method == "physical" else 3),
            covariance=covariance, bandwidth=bandwidth, check_units=check_units,
            cv_folds=cv_folds, gap=_cv_gap(samples),
        )  # fmt: skip
    if log_offsets:
        raise ValueError("log_offsets=True needs several logs: pass samples as a list")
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
    if check_units:
        check_torque_scale(robot, q, tau, setup.friction)
    bar = _progress(progress, 4 if method == "physical" else 3)
    Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
    Phi = Phi_full[..., jnp.asarray(base_selection(setup))]
    bar("regressor")
    check_excitation(Phi, setup.names, rcond)
    cond = condition_number(Phi)
    ols = least_squares(Phi, tau)
    bar("least squares")
    gap = _cv_gap([samples])
    if method == "ols":
        bar("done")
        cov, kind = _covariance(covariance, bandwidth, ols.covariance, Phi, ols.residuals, ols.beta)
        est = Identification(
            setup, "ols", ols.beta, cov, setup.names, ols.beta, cov, ols.residual_std,
            jnp.ones(n, Phi.dtype), cond, T, covariance_kind=kind[0], hac_bandwidth=kind[1],
        )  # fmt: skip
        if residual is not None:
            est = _with_residual(est, residual, Phi, tau, q, qd)
        return _with_cross_validation(est, cv_folds, Phi, tau, ols.beta, cov, "ols", gap=gap)
    fit = weighted_least_squares(Phi, tau, ols=ols)
    w, wls = fit.weights, fit.wls
    bar("weighted least squares")
    cov, kind = (None, None) if method == "physical" and not cv_folds else _covariance(
        covariance, bandwidth, wls.covariance, Phi, wls.residuals, wls.beta, w
    )  # fmt: skip
    if method == "wls":
        est = Identification(
            setup, "wls", wls.beta, cov, setup.names, wls.beta, cov, wls.residual_std, w, cond,
            T, covariance_kind=kind[0], hac_bandwidth=kind[1],
        )  # fmt: skip
        if residual is not None:
            est = _with_residual(est, residual, Phi, tau, q, qd)
    else:
        est = identify_physical(
            setup, Phi_full, tau, w, wls, cond, initial, prior_std, max_steps, bar
        )
    return _with_cross_validation(est, cv_folds, Phi, tau, wls.beta, cov, "wls", w, gap=gap)


def _identify_log(robot, log, method, friction, eps, offsets, base, setup, selection, options):
    """``identify(robot, log)`` of a raw log: the defaults chosen by blocked cross-validation
    on it (:func:`dynid.select_defaults`, unless ``selection`` is given), then the
    identification of its samples preprocessed with the chosen cutoff, the choice recorded."""
    if not isinstance(log, JointLog):
        raise TypeError(
            f"selection= goes with the raw dynid.JointLog it was chosen on, got "
            f"{type(log).__name__}; for preprocessed samples pass friction= and eps= instead"
        )
    if setup is not None:
        friction, base = setup.friction, None
    if selection is None:
        grid = {} if friction is None else {"frictions": friction}
        grid.update({} if eps is None else {"eps": eps})
        selection = select_defaults(robot, log, method=method, offsets=offsets, base=base, **grid)
    est = identify(
        robot, selection.preprocess(log), method, friction=selection.friction, base=base,
        setup=setup, **options,
    )  # fmt: skip
    return dataclasses.replace(est, selection=selection)


def _covariance(
    kind, bandwidth, white, Phi, residuals, beta, weights=None, groups=None, n_groups=1
):
    """The estimate's covariance of ``kind`` (``"white"``: the fit's own ``white``; ``"hac"``:
    :func:`robocal.hac.hac_covariance`) and ``(kind, bandwidth)`` for the Identification."""
    if kind == "white":
        return white, ("white", None)
    h = hac_covariance(
        Phi, residuals, weights, bandwidth, groups=groups, n_groups=n_groups, beta=beta
    )
    return h.covariance, ("hac", float(h.bandwidth))


def _identify_logs(
    robot, logs, method, setup, log_offsets, initial, prior_std, rcond, steps, bar,
    covariance="white", bandwidth=None, check_units=True, cv_folds=N_FOLDS, gap=0,
):  # fmt: skip
    """Identification from ``L`` logs (Gautier's WLS with a noise level per log and joint).

    The logs' regressors are stacked, ``[Phi_1; ...; Phi_L] beta = [tau_1; ...; tau_L]``; OLS,
    then every row of log ``l`` and joint ``j`` weighted by ``1 / sigma_lj`` with
    ``sigma_lj^2`` its log's residual sum of squares over its share of the degrees of freedom
    (:func:`robocal.lsq.group_noise_std`). With ``log_offsets`` each offset column ``c`` is split
    into ``L`` columns ``c 1[row in log l]``: the base parameters keep log 1's offsets, the
    others are in ``log_offsets``. The cross-validation (``cv_folds``) holds out block ``k`` of
    every log in fold ``k``, and refits with the logs' own noise levels."""
    if not logs:
        raise ValueError("samples is an empty list: pass one or more logs")
    arrays = []
    for k, smp in enumerate(logs):
        try:
            arrays.append(
                check_sample_states(
                    robot, **dict(zip(("q", "qd", "qdd", "tau"), sample_arrays(smp), strict=True))
                )
            )
        except (TypeError, ValueError) as e:
            raise type(e)(f"log {k + 1} of {len(logs)}: {e}") from None
        if check_units:
            q_k, tau_k = arrays[-1][0], arrays[-1][3]
            check_torque_scale(
                robot, q_k, tau_k, setup.friction, where=f"log {k + 1} of {len(logs)}: "
            )
    L = len(arrays)
    q, qd, qdd, tau = (jnp.concatenate([a[i] for a in arrays]) for i in range(4))
    groups = np.concatenate([np.full(a[0].shape[0], k) for k, a in enumerate(arrays)])
    T, n = q.shape
    P = setup.n_base
    Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
    Phi = Phi_full[..., jnp.asarray(base_selection(setup))]
    bar("regressor")
    names = setup.names
    off = [k for k, nm in enumerate(names) if nm.endswith(".offset")]
    if log_offsets:
        if not off:
            raise ValueError("log_offsets=True needs offset columns: identify with offsets=True")
        if method == "physical":
            raise ValueError(
                "log_offsets=True works with method='ols' or 'wls'; the physical estimate has "
                "one offset per joint"
            )
        member = jnp.asarray(groups[:, None, None] == np.arange(L)[None, None, :], Phi.dtype)
        own = Phi.at[..., jnp.asarray(off)].multiply(member[..., 0:1])
        extra = [Phi[..., jnp.asarray(off)] * member[..., l : l + 1] for l in range(1, L)]
        Phi = jnp.concatenate([own, *extra], axis=-1)
        names = names + tuple(f"{names[k]}[log {l + 1}]" for l in range(1, L) for k in off)
    check_excitation(Phi, names, rcond)
    cond = condition_number(Phi)
    ols = least_squares(Phi, tau)
    bar("least squares")
    if method == "ols":
        beta, cov, w_log = ols.beta, ols.covariance, None
        resid_std, w = ols.residual_std, jnp.ones(n, Phi.dtype)
    else:
        fit = weighted_least_squares(Phi, tau, ols=ols, groups=groups, n_groups=L)
        w_log, wls = fit.weights, fit.wls
        bar("weighted least squares")
        beta, cov, resid_std = wls.beta, wls.covariance, wls.residual_std
        w = 1.0 / jnp.maximum(ols.residual_std, jnp.finfo(Phi.dtype).tiny)
    fitted = ols if method == "ols" else wls
    row_w = None if w_log is None else w_log[jnp.asarray(groups)]
    if method != "physical" or cv_folds:
        cov, kind = _covariance(
            covariance, bandwidth, cov, Phi, fitted.residuals, fitted.beta, row_w,
            jnp.asarray(groups), L,
        )  # fmt: skip

    def validated(est):
        return _with_cross_validation(
            est, cv_folds, Phi, tau, fitted.beta, cov, "ols" if method == "ols" else "wls",
            row_w, groups, L, gap, names,
        )  # fmt: skip

    if method == "physical":
        est = identify_physical(
            setup, Phi_full, tau, row_w, wls, cond, initial, prior_std, steps, bar,
        )  # fmt: skip
        return validated(
            eqx.tree_at(
                lambda e: (e.joint_weights, e.log_noise_std),
                est,
                (w, 1.0 / w_log),
                is_leaf=lambda x: x is None,
            )
        )
    bar("done")
    sd = jnp.sqrt(jnp.clip(jnp.diag(cov), 0.0))
    offsets = offsets_std = None
    if log_offsets:
        k = len(off)
        offsets = jnp.concatenate([beta[None, jnp.asarray(off)], beta[P:].reshape(L - 1, k)])
        offsets_std = jnp.concatenate([sd[None, jnp.asarray(off)], sd[P:].reshape(L - 1, k)])
    return validated(
        Identification(
            setup, method, beta[:P], cov[:P, :P], setup.names, beta[:P], cov[:P, :P], resid_std,
            w, cond, T, log_noise_std=None if w_log is None else 1.0 / w_log,
            log_offsets=offsets, log_offsets_std=offsets_std, covariance_kind=kind[0],
            hac_bandwidth=kind[1],
        )
    )  # fmt: skip


def _cv_gap(logs) -> int:
    """Samples a fold's fit leaves out on either side of its held-out block: ``2 rate /
    cutoff`` of preprocessed samples (the low-pass filter's memory, as
    :mod:`dynid.identification.selection`
    leaves out), the largest over the logs; 0 for samples without them."""
    gaps = [0]
    for smp in logs:
        rate, cutoff = getattr(smp, "rate", math.nan), getattr(smp, "cutoff", math.nan)
        if isinstance(rate, float | int) and isinstance(cutoff, float | int):
            if math.isfinite(rate) and math.isfinite(cutoff) and cutoff > 0:
                gaps.append(math.ceil(2.0 * rate / cutoff))
    return max(gaps)


def _with_cross_validation(
    est, n_folds, Phi, tau, beta, cov, method, weights=None, groups=None, n_groups=1, gap=0,
    names=None,
):  # fmt: skip
    """``est`` with its :func:`dynid.identification.overfitting.cross_validate` verdict
    (``n_folds`` 0: none; a residual model in use: none, the residual reports its own held-out
    figures)."""
    if not n_folds or est.uses_residual:
        return est
    T = Phi.shape[0]
    lengths = [T] if groups is None else np.bincount(np.asarray(groups), minlength=n_groups)
    if min(lengths) < n_folds * max(2, 2 * gap + 1):
        # too short for the blocks and their gaps: say nothing rather than a verdict on crumbs
        return est
    cv = cross_validate(
        Phi, tau, beta, cov, est.setup.names if names is None else names, method,
        weights=weights, groups=groups, n_groups=n_groups, n_folds=n_folds, gap=gap,
    )  # fmt: skip
    return dataclasses.replace(est, cross_validation=cv)


class _Torques(NamedTuple):
    q: Array
    qd: Array
    qdd: Array
    tau: Array


def _check_payloads(payloads, n_logs: int, n: int) -> list:
    if payloads is None:
        return [None] * n_logs
    payloads = list(payloads)
    if len(payloads) != n_logs:
        raise ValueError(
            f"payloads has {len(payloads)} entries for {n_logs} logs: one per log (None where "
            "the log carries no payload)"
        )
    out = []
    for k, pl in enumerate(payloads):
        if pl is not None:
            pl = np.asarray(pl, dtype=np.float64).reshape(-1)
            if pl.shape != (10,) or not np.all(np.isfinite(pl)):
                raise ValueError(
                    f"payload of log {k + 1}: expected 10 inertial parameters [m, m c_x, m c_y, "
                    "m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz] about the last link's frame, got "
                    f"shape {pl.shape}"
                )
        out.append(pl)
    return out


def _payload_torque(setup, Phi_full, payload):
    # the payload is rigid on the last link: its torque is that link's inertial columns times it
    n = setup.robot.n_joints
    return jnp.einsum("tjp,p->tj", Phi_full[..., 10 * (n - 1) : 10 * n], payload)


def _current_columns(robot, current):
    # motor k's torque per unit gain, g_k i_k, reaches the joints through T^T e_k
    return motor_columns(current[..., None], robot.transmission)


def _joint_torques(robot, setup, smp, gains, payload) -> _Torques:
    """The joint torques of the payload-free robot from a log's torques or currents."""
    # the tau arrays hold currents when gains convert them: say so in a refusal's message
    names = ("q", "qd", "qdd", "tau" if gains is None else "current")
    q, qd, qdd, tau = check_sample_states(
        robot, **dict(zip(names, sample_arrays(smp), strict=True))
    )
    if gains is not None:
        tau = jnp.einsum("tjk,k->tj", _current_columns(robot, tau), jnp.asarray(gains, tau.dtype))
    if payload is not None:
        Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
        tau = tau - _payload_torque(setup, Phi_full, jnp.asarray(payload, tau.dtype))
    return _Torques(q, qd, qdd, tau)


def _identify_drive_gains(robot, setup, logs, payloads, method, rcond) -> Identification:
    """Base parameters and drive gains from current logs, one at least with a known payload.

    Gautier and Briot ("Global identification of joint drive gains and dynamic parameters of
    robots", ASME J. Dyn. Syst. Meas. Control 136, 2014): every log ``l`` obeys
    ``Phi_l beta + y_l - D_l g = 0`` with ``y_l`` the known payload's torque (zero without one),
    ``D_l = T^T diag(i_l)`` the currents' columns and ``g`` the gains. Without a payload the
    system is homogeneous and ``(beta, g)`` only known up to scale; the payload fixes the scale.
    Total least squares (the currents are measured, so the errors are in the columns): the right
    singular vector ``v`` of the smallest singular value of the column-scaled
    ``[Phi, y, -D]``, normalised to ``v_y = 1``. Exact on noise-free data, but column-scaled
    TLS assumes equal errors in every column while only the currents are noisy, so it is only
    the start of the maximum-likelihood fit of the currents, ``i = h T^-T (Phi beta + y) + e``
    with ``h = 1 / g`` (bilinear: Gauss-Newton), rows weighted per motor by ``1 / sigma_k``
    (``"wls"``: from a first, unweighted pass). Covariance: the Gauss-Newton
    ``(J^T S^-1 J)^-1``, pushed to ``g`` by ``dg = -g^2 dh``."""
    if not any(pl is not None for pl in payloads):
        raise ValueError(
            "drive gains and dynamic parameters scale together: with currents alone they are "
            "known only up to a common factor. Add a log with a known payload (payloads=[None, "
            "payload_inertial]) or pass the known gains= (N m / A)"
        )
    arrays = [
        check_sample_states(
            robot, **dict(zip(("q", "qd", "qdd", "current"), sample_arrays(smp), strict=True))
        )
        for smp in logs
    ]
    q, qd, qdd, cur = (jnp.concatenate([a[i] for a in arrays]) for i in range(4))
    T, n = q.shape
    P = setup.n_base
    Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
    Phi = Phi_full[..., jnp.asarray(base_selection(setup))]
    check_excitation(Phi, setup.names, rcond)
    y = jnp.zeros((T, n), Phi.dtype)
    start = 0
    for a, pl in zip(arrays, payloads, strict=True):
        stop = start + a[0].shape[0]
        if pl is not None:
            y = y.at[start:stop].set(_payload_torque(setup, Phi_full[start:stop], pl))
        start = stop
    D = _current_columns(robot, cur)
    A = np.asarray(jnp.concatenate([Phi, y[..., None], -D], axis=-1), dtype=np.float64)
    Aw = A.reshape(T * n, -1)
    scale = np.linalg.norm(Aw, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    x = np.linalg.svd(Aw / scale, full_matrices=False)[2][-1] / scale
    x = x / x[P]
    beta, h = x[:P], 1.0 / x[P + 1 :]
    # Maximum likelihood from there: the noise is in the currents, i = h * T^-T (Phi beta + y)
    # + e with h = 1 / g, bilinear in (beta, h): Gauss-Newton, rows weighted per motor
    Tm = np.eye(n) if robot.transmission is None else np.asarray(robot.transmission.matrix)
    TiT = np.linalg.inv(Tm).T
    Pm = np.einsum("kj,tjp->tkp", TiT, np.asarray(Phi, np.float64))
    ym = np.asarray(y, np.float64) @ TiT.T
    i_m = np.asarray(cur, np.float64)
    w = np.ones(n)
    for _ in range(1 if method == "ols" else 2):
        for _ in range(50):
            u = np.einsum("tkp,p->tk", Pm, beta) + ym
            e = i_m - h * u
            J = np.concatenate([-h[None, :, None] * Pm, -u[..., None] * np.eye(n)], -1)
            Jw = (J * w[None, :, None]).reshape(T * n, -1)
            step = np.linalg.lstsq(Jw, -(e * w).reshape(-1), rcond=None)[0]
            beta, h = beta + step[:P], h + step[P:]
            if np.all(np.abs(step) <= 1e-12 * (np.abs(np.concatenate([beta, h])) + 1e-12)):
                break
        e = i_m - h * (np.einsum("tkp,p->tk", Pm, beta) + ym)
        sigma = np.sqrt(np.sum(e * e, axis=0) / (T - (P + n) / n))  # A, per motor
        w = 1.0 / np.maximum(sigma, np.finfo(np.float64).tiny)
    u = np.einsum("tkp,p->tk", Pm, beta) + ym
    J = np.concatenate([-h[None, :, None] * Pm, -u[..., None] * np.eye(n)], -1)
    Jw = (J * w[None, :, None]).reshape(T * n, -1)
    cov = np.linalg.inv(Jw.T @ Jw)
    if method == "ols":
        cov = cov * (np.sum(e * e) / (T * n - P - n))  # one pooled noise level
    g = 1.0 / h
    dg = -g * g  # dg / dh
    cov_g = dg[:, None] * cov[P:, P:] * dg[None, :]
    # the joint torques' residual std, for predictions: the current noise through g and T^T
    r = (
        np.einsum("tjp,p->tj", np.asarray(Phi, np.float64), beta)
        + np.asarray(y)
        - (np.einsum("tjk,k->tj", np.asarray(D, np.float64), g))
    )
    sigma_tau = np.sqrt(np.sum(r * r, axis=0) / (T - (P + n) / n))
    dt = Phi.dtype
    a = lambda v: jnp.asarray(v, dt)  # noqa: E731
    return Identification(
        setup, method, a(beta), a(cov[:P, :P]), setup.names, a(beta), a(cov[:P, :P]),
        a(sigma_tau), a(1.0 / sigma_tau), condition_number(Phi), T, drive_gains=a(g),
        drive_gains_std=a(np.sqrt(np.diag(cov_g))),
    )  # fmt: skip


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
