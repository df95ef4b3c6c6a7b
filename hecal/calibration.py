r"""``hecal.calibrate``: one path from a :class:`~hecal.problem.Problem` to an
:class:`~hecal.estimate.Estimate` that cannot be silently wrong.

The steps, each of which refuses or flags what it cannot vouch for:

1. **Conventions** (``hecal.guard``): the closed form of every reading of the data (either pose
   stack inverted, the other setup) is scored against the noise; when the data as given are far
   outside their chi-square distribution and a one-side-inverted reading fits at least 100 times
   better, ``hecal.InconsistentDataError`` names that reading and the fix.
2. **Identifiability** (``hecal.diagnostics.check_observability`` on the motions, then the rank of
   the information matrix at the result): by default ``hecal.DegenerateMotionError`` names the
   unobservable direction; ``on_degenerate="warn"`` returns the estimate with
   ``identifiable=False``, infinite variance along that direction and a
   ``hecal.NotIdentifiableWarning``.
3. **Closed-form start**: ``method`` (one of ``hecal.AXZB_METHODS`` for absolute poses, or of
   ``hecal.AXXB_METHODS``, whose ``X`` from the motions of all pairs of poses, or consecutive ones
   above 64 poses, gives ``Z`` by ``hecal.axzb.z_from_x``); default Shah for absolute poses, Park
   for motions. ``robust="ransac"`` starts from consensus over minimal sets instead.
4. **ML refinement** (``hecal.ml.refine_arrays``: Levenberg-Marquardt or Gauss-Newton, optimistix
   or jaxopt) with the Laplace covariance; ``refine=False`` returns the closed form alone, with the
   Laplace covariance at it. The measurements are padded to a size bucket (256, 512, then
   multiples of 512) with zero-weight copies, so one compiled program serves every number of
   poses in a bucket (``robust="ransac"`` runs on the measurements as they are).
5. **Time model** (problems of ``hecal.from_streams(..., time_model=...)``): the joint ML of
   ``X``, ``Z`` and the clock offset (and drift), ``hecal.ml.refine_time``, started from step 4's
   estimate on the pairs at the start offset, with the joint Laplace covariance; a singular joint
   information along a time direction raises ``hecal.TimingNotObservableError`` (or warns, with
   ``on_degenerate="warn"``). A fixed offset (``on_unobservable="fix"``) is carried as given.
6. **Fit**: ``Estimate.chi2`` against ``Estimate.dof``; a p-value below 1e-6 under a stated noise
   model is reported by a ``hecal.ModelMismatchWarning`` (the noise is understated, or outliers:
   try ``robust=``).
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import axxb, axzb, ml, screw
from . import robust as robust_mod
from .closed_form import relative_motions
from .diagnostics import check_observability
from .errors import (
    DegenerateMotionError,
    InconsistentDataError,
    NotIdentifiableWarning,
    TimingNotObservableError,
)
from .estimate import Estimate, describe_directions
from .guard import convention_message, diagnose_problem
from .padding import bucket, pad_measurements, pad_pairs
from .problem import Problem
from .programs import persistent_jit

__all__ = [
    "calibrate",
    "ModelMismatchWarning",
    "ON_DEGENERATE",
    "default_method",
    "bucket",
    "pad_measurements",
]

ON_DEGENERATE = ("raise", "warn")
#: p-value of the chi-square statistic below which the data are called far outside the model
P_FAR = 1e-6
#: with unknown noise, an RMS rotation residual above this (deg) is far outside any pose sensor
UNKNOWN_NOISE_FAR_DEG = 0.5


class ModelMismatchWarning(UserWarning):
    """The residuals are far outside their chi-square distribution under the stated noise."""


def default_method(problem: Problem) -> str:
    """The closed form ``calibrate`` starts from: Shah (``A X = Z B``) or Park (``A X = X B``)."""
    return "shah" if problem.absolute else "park"


def _far_off(reading, dof: int, noise_known: bool) -> bool:
    if noise_known:
        from scipy.special import chdtrc  # the chi-square survival function (scipy.stats: 0.4 s)

        return bool(chdtrc(dof, reading.chi2_dof * dof) < P_FAR)
    return reading.rms_rotation_deg > UNKNOWN_NOISE_FAR_DEG


def _check_choices(method, robust, solver, backend, on_degenerate, problem):
    from .closed_form import AXXB_METHODS, AXZB_METHODS

    if method is not None:
        allowed = (AXZB_METHODS + AXXB_METHODS) if problem.absolute else AXXB_METHODS
        if method not in allowed:
            what = "A X = Z B (absolute poses)" if problem.absolute else "A X = X B (motions)"
            raise ValueError(f"method={method!r} for {what}; use one of {', '.join(allowed)}.")
    robust_mod.check_kind(robust)
    if solver not in ml.SOLVERS:
        raise ValueError(f"solver={solver!r}; use one of {ml.SOLVERS}.")
    if backend not in ml.BACKENDS:
        raise ValueError(f"backend={backend!r}; use one of {ml.BACKENDS}.")
    if on_degenerate not in ON_DEGENERATE:
        raise ValueError(f"on_degenerate={on_degenerate!r}; use one of {ON_DEGENERATE}.")


def _closed_form(problem: Problem, method: str, A=None, B=None, weights=None):
    """The unchecked closed form (the checks ran before), on the padded stacks ``A``, ``B`` with
    their ``weights`` when given (one compiled program per size bucket), else on the problem's."""
    if method in (screw.METHOD, screw.METHOD_AXZB):  # weighted by the problem's noise
        return screw.solve_problem(problem)
    if A is None:
        A, B, weights = problem.A, problem.B, None
    A, B = jnp.asarray(A), jnp.asarray(B)
    if not problem.absolute:
        if weights is not None:  # the padding as identity motions, which add nothing
            pad = jnp.asarray(weights)[:, None, None] == 0
            eye = jnp.eye(4, dtype=A.dtype)
            A, B = jnp.where(pad, eye, A), jnp.where(pad, eye, B)
        return _axxb_jit(A, B, method), None
    if method in axzb.METHODS:
        return _axzb_jit(A, B, method, weights)
    # the motion pairs among the real poses, padded with the identity pair (0, 0)
    n = problem.n
    i, j = axxb.pair_indices(n, "all" if n <= 64 else "consecutive")
    if weights is not None:
        i, j = pad_pairs(i, j)
    X = _pairs_jit(A, B, jnp.asarray(i), jnp.asarray(j), method)
    return X, _z_from_x_jit(A, B, X, weights)


_axxb_jit = persistent_jit(axxb.solve, static_argnames="method")
_axzb_jit = persistent_jit(axzb.solve, static_argnames="method")
_pairs_jit = persistent_jit(axxb.solve_on_pairs, static_argnames="method")
_z_from_x_jit = persistent_jit(axzb.z_from_x)


def _unpad(est: Estimate, n: int) -> Estimate:
    """``est`` without the zero-weight measurements that padded ``n`` to its bucket."""
    # sliced in numpy: an eager slice would compile once per n
    return dataclasses.replace(
        est,
        residuals=jnp.asarray(np.asarray(est.residuals)[: 6 * n]),
        inliers=jnp.asarray(np.asarray(est.inliers)[:n]),
    )


def _finite(X, Z) -> bool:
    return bool(np.all(np.isfinite(X))) and (Z is None or bool(np.all(np.isfinite(Z))))


def _degenerate_error(est: Estimate, p: int) -> DegenerateMotionError:
    words = describe_directions(np.asarray(est.null_space), p - int(est.rank), p)
    return DegenerateMotionError(
        f"the data do not determine {p - int(est.rank)} direction(s) of the unknowns: {words} "
        "(the information matrix is singular there). Add poses that rotate about other, "
        "non-parallel axes; or pass on_degenerate='warn' for the estimate with infinite "
        "variance along those directions.",
        kind="rank",
        direction=words,
    )


def calibrate(
    problem: Problem,
    method: str | None = None,
    *,
    robust: str | None = None,
    solver: str = "lm",
    backend: str = "optimistix",
    refine: bool = True,
    start=None,
    on_degenerate: str = "raise",
    check_conventions: bool = True,
    max_steps: int = 100,
    key=None,
    n_hypotheses: int = 128,
) -> Estimate:
    """Calibrate: closed form, ML refinement, Laplace covariance and checks (module docstring).

    Args:
        problem: from ``hecal.eye_in_hand`` / ``eye_to_hand`` / ``robot_world`` /
            ``from_motions`` / ``from_streams``.
        method: the closed-form start (``None``: :func:`default_method`).
        robust: ``None``, ``"huber"``, ``"cauchy"`` (robust losses on whitened residual blocks)
            or ``"ransac"`` (consensus over minimal sets, Cauchy refinement on the consensus set,
            then plain ML on the chi-square inliers; needs a stated noise model).
        solver, backend: ``"lm"`` / ``"gn"`` with ``"optimistix"`` / ``"jaxopt"``.
        refine: ``False`` returns the closed form alone (with its Laplace covariance).
        start: ``X0`` or ``(X0, Z0)`` instead of a closed form (skips the convention check).
        on_degenerate: ``"raise"`` (default) or ``"warn"`` (see the module docstring).
        check_conventions: score the other readings of the data when the fit is poor.
        max_steps: iteration limit of the solver.
        key: PRNG key of ``robust="ransac"`` (default ``PRNGKey(0)``).

    Returns ``hecal.Estimate``: ``X``, ``Z`` (the frames of ``problem.frames``), ``covariance``
    of ``delta`` in ``T_true = T_est @ exp(delta)`` (12x12 X then Z, or 6x6), ``converged``,
    ``identifiable``, ``rank``, ``residuals``, ``chi2`` / ``dof``.
    """
    if not isinstance(problem, Problem):
        raise TypeError(
            f"calibrate takes a hecal.Problem, got {type(problem).__name__}: build one with "
            "hecal.eye_to_hand(T_base_gripper, T_cam_target, noise=...) (or eye_in_hand, "
            "robot_world, from_motions, from_streams)."
        )
    _check_choices(method, robust, solver, backend, on_degenerate, problem)
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}.")
    method = default_method(problem) if method is None else method
    A, B, noise = problem.A, problem.B, problem.noise
    absolute, n, dtype = problem.absolute, problem.n, problem.A.dtype
    p = 12 if absolute else 6
    noise_known = not bool(noise.is_unspecified)

    # 1. conventions, before anything that would refuse inconsistent data for another reason
    if check_conventions and start is None:
        diag = diagnose_problem(problem)
        if diag.inverted_fits() and _far_off(diag.given(), max(6 * n - p, 1), noise_known):
            raise InconsistentDataError(convention_message(diag), diag.best.name, diag)

    # 2. identifiability of the motions
    degenerate = None
    try:
        An, Bn = np.asarray(A), np.asarray(B)  # numpy: no program compiled per number of poses
        check_observability(*((An, Bn) if not absolute else relative_motions(An, Bn, "star")))
    except DegenerateMotionError as err:
        if on_degenerate == "raise":
            raise
        degenerate = err

    # 3. start
    weights = np.ones(n, dtype)
    # padded to a size bucket with zero-weight copies of the first measurement: one compiled
    # program serves nearby numbers of poses; the estimate is that of the n real ones
    Ap, Bp, noise_p, wp = pad_measurements(A, B, noise, np.ones(n, dtype))
    if start is not None:
        X0, Z0 = start if isinstance(start, tuple) else (start, None)
        if absolute and Z0 is None:
            Z0 = axzb.z_from_x(A, B, jnp.asarray(X0, dtype))
        if not absolute:
            Z0 = None
    elif robust == "ransac":
        if not noise_known:
            raise ValueError(
                "robust='ransac' needs a noise model for its inlier threshold: build the "
                "problem with noise=hecal.NoiseModel(rot_A=..., trans_A=..., rot_B=..., "
                "trans_B=...)."
            )
        key = jax.random.PRNGKey(0) if key is None else key
        cons = robust_mod.consensus(key, A, B, noise, absolute, n_hypotheses=n_hypotheses)
        X0, Z0 = cons.X, (cons.Z if absolute else None)
        weights = jnp.asarray(cons.inliers, dtype)
        if degenerate is not None and not _finite(X0, Z0):  # no minimal set is determined
            X0, Z0 = _closed_form(problem, "daniilidis", Ap, Bp, wp)
            weights = np.ones(n, dtype)
    else:
        X0, Z0 = _closed_form(problem, method, Ap, Bp, wp)
        if degenerate is not None and not _finite(X0, Z0):
            # Exactly degenerate motions leave most closed forms singular (their translation
            # normal equations); Daniilidis' dual-quaternion SVD still returns a finite start.
            X0, Z0 = _closed_form(problem, "daniilidis", Ap, Bp, wp)
    from .lie import check_poses

    X0 = jnp.asarray(check_poses(np.asarray(X0), "start X0"), dtype)
    Z0 = None if Z0 is None else jnp.asarray(check_poses(np.asarray(Z0), "start Z0"), dtype)

    # 4. refinement
    kw = dict(solver=solver, backend=backend, max_steps=max_steps)
    if robust != "ransac":
        Ap, Bp, wp = jnp.asarray(Ap), jnp.asarray(Bp), jnp.asarray(wp)
        if not refine:
            est = ml.evaluate(Ap, Bp, X0, Z0, noise_p, wp)
        else:
            est = ml.refine_arrays(Ap, Bp, X0, Z0, noise_p, wp, robust=robust, **kw)
        est = _unpad(est, n)
    elif not refine:
        est = ml.evaluate(A, B, X0, Z0, noise, weights)
    else:
        est = ml.refine_arrays(A, B, X0, Z0, noise, weights, robust="cauchy", **kw)
        # final inliers: the chi-square test of every measurement at the robust estimate
        from . import losses

        r = losses.whitened_residuals(jnp.zeros(p, dtype), est.X, est.Z, A, B, noise)
        s = np.asarray(jnp.sum(r.reshape(n, 6) ** 2, axis=-1))
        weights = jnp.asarray(s <= robust_mod.CHI2_6[0.999], dtype)
        if float(weights.sum()) < (3 if absolute else 2):
            raise InconsistentDataError(
                f"robust='ransac': only {int(weights.sum())} of {n} measurements are consistent "
                "with the noise model; check the noise model's units, the conventions "
                "(hecal.diagnose) or the data."
            )
        est = ml.refine_arrays(A, B, est.X, est.Z, noise, weights, **kw)

    # 5. the time model, from the estimate on the start's pairs
    if problem.timing is not None:
        est = _with_time(est, problem, refine, robust, kw, on_degenerate)
        p = 12 + problem.timing.n_params

    # 6. identifiability of the result, one policy for every path
    if not bool(est.identifiable) or degenerate is not None:
        if on_degenerate == "raise":
            raise _degenerate_error(est, p)
        what = degenerate.direction if degenerate is not None else est_null_words(est, p)
        warnings.warn(
            f"hecal.calibrate: the data do not determine {what}; the estimate is returned with "
            "identifiable=False and infinite variance there.",
            NotIdentifiableWarning,
            stacklevel=2,
        )
        if bool(est.identifiable):  # the motion test is stricter than the rank at the noise
            est = _mark_unidentifiable(est)
    if refine and not bool(est.converged):
        warnings.warn(
            f"hecal.calibrate: the {backend} {solver} solver did not meet its tolerance in "
            f"{max_steps} steps (cost {float(est.cost):.4g}); the estimate is its last iterate "
            "(converged=False). Increase max_steps or give a better start.",
            RuntimeWarning,
            stacklevel=2,
        )
    if noise_known and robust is None and bool(est.identifiable):
        pval = float(est.chi2_pvalue())
        if pval < P_FAR:
            warnings.warn(
                f"hecal.calibrate: the whitened residuals are far outside their chi-square "
                f"distribution (chi2 {float(est.chi2):.4g} for {int(est.dof)} degrees of freedom, "
                f"p = {pval:.2g}): the residuals are about "
                f"{np.sqrt(float(est.chi2) / int(est.dof)):.3g} times the stated noise. The noise "
                "model is understated, or some measurements are outliers (try robust='ransac'); "
                "the covariance assumes the stated noise.",
                ModelMismatchWarning,
                stacklevel=2,
            )
    return est


def _with_time(est: Estimate, problem: Problem, refine, robust, kw, on_degenerate) -> Estimate:
    """The joint estimate of X, Z and the time parameters (step 5 of the module docstring)."""
    timing = problem.timing
    if timing.n_params == 0:  # fixed by the user: carried, not estimated
        return dataclasses.replace(
            est,
            time_offset=timing.start[0],
            clock_drift=timing.start[1],
            time_model=timing.kind,
        )
    joint = ml.refine_time(
        timing,
        problem.setup,
        est.X,
        est.Z,
        problem.noise,
        jnp.asarray(est.inliers, est.X.dtype),
        robust=None if robust == "ransac" else robust,
        iterate=refine,
        **kw,
    )
    p = 12 + timing.n_params
    n_null = p - int(joint.rank)
    null = np.asarray(joint.null_space)[:, :n_null]
    if n_null and np.abs(null[12:]).max() > 0.1:
        words = describe_directions(np.asarray(joint.null_space), n_null, p)
        message = (
            f"the data do not determine the time parameters: the joint information of X, Z and "
            f"the clock is singular along {words} (a shift in time is taken up by X: motion "
            "with a constant body twist). Record motion whose rotation axis or speed changes, "
            "or fix the offset: hecal.from_streams(..., time_offset=<seconds>, "
            "on_unobservable='fix')."
        )
        if on_degenerate == "raise":
            raise TimingNotObservableError("hecal.calibrate: " + message, kind="rank")
    return joint


def est_null_words(est: Estimate, p: int) -> str:
    """The null directions of ``est`` in words."""
    return describe_directions(np.asarray(est.null_space), p - int(est.rank), p)


def _mark_unidentifiable(est: Estimate) -> Estimate:
    """Flag an estimate the motion test refused although its information has full rank (the
    motions are degenerate to within the noise): ``identifiable=False``, covariance kept."""
    return dataclasses.replace(est, identifiable=jnp.zeros((), bool))
