r"""``hecal.calibrate``: one path from a :class:`~hecal.problem.Problem` to an
:class:`~hecal.estimate.Estimate` that cannot be silently wrong.

The steps, each of which refuses or flags what it cannot vouch for:

1. **Conventions** (``hecal.checks.guard``): the closed form of every reading of the data (either
   pose stack inverted, the other setup, one file's translations in mm or m, its quaternions in the
   other order) is scored against the noise; when the data as given are far outside their chi-square
   distribution and another reading fits at least 100 times better, ``hecal.InconsistentDataError``
   names that reading and the fix, unless that reading's motions
   are degenerate too (rotation about a single axis, for one, is degenerate in every reading:
   its closed forms are arbitrary along the free direction and their fits say nothing about the
   conventions), which step 2 then names.
2. **Identifiability** (``hecal.checks.diagnostics.check_observability`` on the motions, then the
   rank of the information matrix at the result): by default ``hecal.DegenerateMotionError`` names
   the unobservable direction; ``on_degenerate="warn"`` returns the estimate with
   ``identifiable=False``, infinite variance along that direction and a
   ``hecal.NotIdentifiableWarning``.
3. **Closed-form start**: ``method`` (one of ``hecal.batch.AXZB_METHODS`` for absolute poses, or of
   ``hecal.batch.AXXB_METHODS``, whose ``X`` from the motions of all pairs of poses, or consecutive
   ones above 64 poses, gives ``Z`` by ``hecal.closed_form.axzb.z_from_x``); default Shah for
   absolute poses, Park for motions. ``robust="ransac"`` starts from consensus over minimal sets
   instead.
4. **ML refinement** (``hecal.ml.refine.refine_arrays``: Levenberg-Marquardt or Gauss-Newton,
   optimistix or jaxopt) with the Laplace covariance; ``refine=False`` returns the closed form
   alone, with the Laplace covariance at it. The measurements are padded to a size bucket (256, 512,
   then multiples of 512) with zero-weight copies, so one compiled program serves every number of
   poses in a bucket (``robust="ransac"`` runs on the measurements as they are).
5. **Time model** (problems of ``hecal.from_streams(..., time_model=...)``): the joint ML of
   ``X``, ``Z`` and the clock offset (and drift), ``hecal.ml.refine.refine_time``, started from
   step 4's estimate on the pairs at the start offset, with the joint Laplace covariance; a singular
   joint information along a time direction raises ``hecal.TimingNotObservableError`` (or warns,
   with ``on_degenerate="warn"``). A fixed offset (``on_unobservable="fix"``) is carried as given.
6. **Fit**: ``Estimate.chi2`` against ``Estimate.dof`` under a stated noise model.

   * Above its distribution (upper-tail p-value below ``P_FAR = 1e-6``): the other
     explanations are fitted by maximum likelihood too, the two stacks swapped
     (``hecal.checks.guard.swapped_problem``: the same equation with X and Z inverted, the noise
     model on the other stacks) and the noise of either stack read in its other frame (``frame_A`` /
     ``frame_B``: the same numbers as a left perturbation instead of a right one). An
     explanation fits when its chi2 lies within its distribution (upper-tail p-value at least
     ``P_FITS = 1e-3``: below ``chi2.ppf(0.999, dof)``). When the swap alone fits,
     ``hecal.InconsistentDataError`` says to swap the two; a frame fits the same data as often
     (a swap and a misplaced frame both move the tracker's rotation noise across the lever arm
     of X), and then the data cannot tell them apart. Otherwise a
     ``hecal.ModelMismatchWarning`` gives the factor ``sqrt(chi2 / dof)`` between the
     residuals and the stated noise, per block (rotation, translation) too, the explanations
     that fit, and the likely causes: understated noise, outliers (``robust=``), translations
     in mm read as m (``units=``), the quaternion order (``quat_order=``), inverted or swapped
     stacks.
   * Below it (lower-tail p-value below ``P_LOW = 1e-3``: chi2 under ``chi2.ppf(1e-3, dof)``): a
     ``hecal.errors.NoiseOverstatedWarning``: the stated noise looks too large by about
     ``1 / sqrt(chi2 / dof)`` on the standard deviations, and so is the covariance. It names
     the unit slips that explain it, the fewest changes of the stated model (rotation noise in
     degrees, a factor 180 / pi = 57.3 on the standard deviation, the usual cause; translation
     noise in mm, a factor 1000; on the robot's side, the sensor's or both) under which the
     rotation and the translation block chi2 both lie within their central 0.998 interval.

   The per-block chi2 is ``sum_k e_k^T S_k^-1 e_k`` over the rotation (translation) rows of the
   residual ``e_k`` and its 3x3 block of the residual covariance ``S_k``
   (``hecal.ml.losses.residual_covariances``), against ``3 n - p / 2`` degrees of freedom (each
   block carries half of the ``p`` estimated parameters, an approximation the 0.998 interval
   absorbs).

An estimate called identifiable is finite: a non-finite ``X``, ``Z`` or covariance with full
rank (which only overflowing input can give: the builders refuse it) raises ``ValueError``.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from hecal.checks.diagnostics import check_observability
from hecal.checks.guard import PROGRAMS as GUARD_PROGRAMS
from hecal.checks.guard import (
    convention_message,
    diagnose_problem,
    reading_poses,
    swap_message,
    swapped_problem,
)
from hecal.closed_form import axxb, axzb, screw
from hecal.closed_form.solvers import relative_motions
from hecal.errors import (
    DegenerateMotionError,
    InconsistentDataError,
    NoiseOverstatedWarning,
    NotIdentifiableWarning,
    TimingNotObservableError,
)
from hecal.estimate import Estimate, describe_directions
from hecal.ml import refine as ml
from hecal.ml import robust as robust_mod
from hecal.ml.padding import bucket, pad_measurements, pad_pairs
from hecal.problem import Problem
from hecal.setups import ARGUMENTS
from robocal.programs import persistent_jit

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
#: upper-tail p-value at or above which a fit lies within its chi-square distribution
P_FITS = 1e-3
#: lower-tail p-value below which the residuals are far smaller than the stated noise
P_LOW = 1e-3
#: with unknown noise, an RMS rotation residual above this (deg) is far outside any pose sensor
UNKNOWN_NOISE_FAR_DEG = 0.5
#: with unknown noise, an RMS translation residual above this (mm) is too: a pose sensor fit
#: for hand-eye calibration errs by millimetres (a file in mm read as m, by metres)
UNKNOWN_NOISE_FAR_MM = 50.0


class ModelMismatchWarning(UserWarning):
    """The residuals are far above their chi-square distribution under the stated noise."""


def default_method(problem: Problem) -> str:
    """The closed form ``calibrate`` starts from: Shah (``A X = Z B``) or Park (``A X = X B``)."""
    return "shah" if problem.absolute else "park"


def _far_off(reading, dof: int, noise_known: bool) -> bool:
    if noise_known:
        from scipy.special import chdtrc  # the chi-square survival function (scipy.stats: 0.4 s)

        return bool(chdtrc(dof, reading.chi2_dof * dof) < P_FAR)
    return (
        reading.rms_rotation_deg > UNKNOWN_NOISE_FAR_DEG
        or reading.rms_translation_mm > UNKNOWN_NOISE_FAR_MM
    )


def _degenerate_reading(problem: Problem, name: str) -> bool:
    """Whether the motions of ``problem``'s poses under the reading ``name`` are degenerate
    (``hecal.checks.diagnostics.check_observability``), so that no closed form's fit of them means
    anything."""
    A, B = reading_poses(problem, name)
    try:
        check_observability(*((A, B) if not problem.absolute else relative_motions(A, B, "star")))
    except DegenerateMotionError:
        return True
    return False


def _block_chi2(problem: Problem, est: Estimate):
    """``(chi2_rotation, chi2_translation, chi2, dof_block)`` of the estimate (module docstring,
    step 6; ``chi2`` of all six rows, the estimate's own under the problem's noise), in numpy;
    ``None`` where the problem's poses are not those of the estimate (a time model pairs them
    anew)."""
    from hecal.ml.losses import numpy_residuals
    from robocal.se3 import numpy_adjoint, numpy_inverse

    if problem.timing is not None:
        return None
    X = np.asarray(est.X, np.float64)
    e = numpy_residuals(X, est.Z if problem.absolute else None, problem.A, problem.B)
    SA, SB = (np.asarray(S, np.float64) for S in problem.noise.covariances(problem.n, np.float64))
    Ad = numpy_adjoint(numpy_inverse(X))
    S = Ad @ SA @ Ad.T + SB
    w = np.asarray(est.inliers, np.float64)

    def block(sl):
        u = np.linalg.solve(S[:, sl, sl], e[:, sl, None])[..., 0]
        return float(np.sum(w * np.sum(e[:, sl] * u, -1)))

    p = 12 if problem.absolute else 6
    d = max(int(3 * w.sum() - p // 2), 1)
    return block(slice(3, 6)), block(slice(0, 3)), block(slice(0, 6)), d


def _within(chi2: float, dof: int, q: float = P_LOW) -> bool:
    """``chi2`` lies within the central ``1 - 2 q`` interval of its distribution."""
    from scipy.special import chdtri  # the inverse survival function (scipy.stats: 0.4 s)

    return bool(chdtri(dof, 1 - q) <= chi2 <= chdtri(dof, q))


def _factors_words(blocks) -> str:
    if blocks is None:
        return ""
    chi2_r, chi2_t, _, d = blocks
    return (
        f"; per block, the rotation residuals are {np.sqrt(chi2_r / d):.3g} times and the "
        f"translation residuals {np.sqrt(chi2_t / d):.3g} times their stated noise"
    )


def _far_above_message(est: Estimate, pval: float, blocks, fits=()) -> str:
    chi2, dof = float(est.chi2), int(est.dof)
    fit = ""
    if len(fits) == 1:
        fit = f" The data fit their distribution with {fits[0]} instead: check whether it holds."
    elif fits:
        fit = (
            " The data fit their distribution with " + ", or with ".join(fits) + " instead: the "
            "data cannot tell these apart, so check which holds."
        )
    mm = ""
    if blocks is not None and _within(blocks[1] / 1e6, blocks[3]):
        mm = (
            " The translation residuals are about 1000 times their stated noise: translations in "
            "millimetres read as metres (give every pose in metres: units='mm' in the "
            "hecal.data.io "
            "readers, hecal calibrate --units mm)."
        )
    return (
        f"hecal.calibrate: the whitened residuals are far outside their chi-square distribution "
        f"(chi2 {chi2:.4g} for {dof} degrees of freedom, p = {pval:.2g}): the residuals are "
        f"about {np.sqrt(chi2 / dof):.3g} times the stated noise (sqrt(chi2/dof))"
        f"{_factors_words(blocks)}.{mm}{fit} Likely causes: the noise model is understated "
        "(or stated in the wrong frame, frame_A / frame_B); some "
        "measurements are outliers (try robust='ransac'); translations in millimetres read as "
        "metres (units='mm'); quaternions read in the wrong order (quat_order='wxyz' or "
        "'xyzw'); a pose stack inverted or the two swapped (hecal.diagnose prints how each "
        "reading fits). The covariance assumes the stated noise."
    )


#: the unit slips a noise model is checked for when the residuals are far below it: the block
#: of the standard deviations, the factor that undoes the slip, and its words
_UNIT_SLIPS = {
    "rot": (1 / np.rad2deg(1.0), "in degrees where radians are expected (180/pi = 57.3 times)"),
    "trans": (1e-3, "in millimetres where metres are expected (1000 times)"),
}


def _scaled_noise(noise, changes):
    """``noise`` with, for each ``(block, sides)`` of ``changes``, the ``block`` (``"rot"`` or
    ``"trans"``) standard deviations of ``sides`` (``"A"``, ``"B"`` or ``"AB"``) multiplied by
    that block's :data:`_UNIT_SLIPS` factor."""
    from hecal.ml.noise import NoiseModel

    kw = {k: getattr(noise, k) for k in ("rot_A", "trans_A", "rot_B", "trans_B", "cov_A", "cov_B")}
    for block, sides in changes:
        factor = _UNIT_SLIPS[block][0]
        for side in sides:
            kw[f"{block}_{side}"] = np.asarray(kw[f"{block}_{side}"]) * factor
            cov = kw[f"cov_{side}"]
            if cov is not None:  # D Sigma D with D scaling that block's axes
                d = np.ones(6)
                d[slice(3, 6) if block == "rot" else slice(0, 3)] = factor
                kw[f"cov_{side}"] = np.asarray(cov) * d[:, None] * d[None, :]
    return NoiseModel(**kw, frame_A=noise.frame_A, frame_B=noise.frame_B)


def _unit_slips(problem: Problem, est: Estimate) -> list[str]:
    """The noise fields that, given in the wrong units (:data:`_UNIT_SLIPS`), explain residuals
    far below the stated noise: the fewest changes of the stated model (one block of one or
    both sides, then one rotation and one translation change) under which the estimate's
    rotation and translation block chi2 both lie within the central 0.998 interval of their
    distribution (each block: a slip elsewhere leaves a block far below, and the total of six
    rows, three of them near zero, is too close to its own lower quantile to tell)."""
    robot, sensor = ARGUMENTS[problem.setup]
    who = {"A": f"the robot's, {robot}", "B": f"the sensor's, {sensor}"}

    def words(block, sides):
        fields = " and ".join(f"{block}_{s} ({who[s]})" for s in sides)
        return f"{fields} {_UNIT_SLIPS[block][1]}"

    singles = [((block, sides),) for block in _UNIT_SLIPS for sides in ("AB", "A", "B")]
    pairs = [(("rot", r), ("trans", t)) for r in ("AB", "A", "B") for t in ("AB", "A", "B")]
    for candidates in (singles, pairs):
        found = []
        for changes in candidates:
            try:
                trial = problem.with_noise(_scaled_noise(problem.stated_noise, changes))
            except ValueError:  # e.g. a model left without noise on some block
                continue
            chi2_r, chi2_t, _, d = _block_chi2(trial, est)
            if _within(chi2_r, d) and _within(chi2_t, d):
                found.append(" with ".join(words(*c) for c in changes))
        if found:
            return found
    return []


def _far_below_message(problem: Problem, est: Estimate, pval: float) -> str:
    chi2, dof = float(est.chi2), int(est.dof)
    f = np.sqrt(chi2 / dof)
    blocks = _block_chi2(problem, est)
    causes = [] if blocks is None else _unit_slips(problem, est)
    cause = (
        " It fits with " + "; or with ".join(causes) + ": pass radians and metres."
        if causes
        else " The usual cause is noise given in the wrong units (degrees for radians: a factor "
        "near 57.3 on the rotation residuals; millimetres for metres: 1000 on the translation)."
    )
    return (
        f"hecal.calibrate: the whitened residuals are far below their chi-square distribution "
        f"(chi2 {chi2:.4g} for {dof} degrees of freedom, below its {P_LOW:g} quantile "
        f"{_quantile(dof, P_LOW):.4g}): the stated noise looks about {1 / f:.3g} times too large "
        f"on the standard deviations, and the reported uncertainty with it (the residuals are "
        f"sqrt(chi2/dof) = {f:.3g} times the stated noise{_factors_words(blocks)}).{cause}"
    )


def _quantile(dof: int, q: float) -> float:
    from scipy.special import chdtri

    return float(chdtri(dof, 1 - q))


def _check_choices(method, robust, solver, backend, on_degenerate, problem):
    from hecal.closed_form.solvers import AXXB_METHODS, AXZB_METHODS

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
        return screw.solve_poses(
            problem.A, problem.B, *problem.pose_covariances(), absolute=problem.absolute
        )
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

#: every compiled program of ``calibrate``'s path: the guard's scores, the closed forms, Z from X,
#: the refinement and its covariance (each compiled once per size bucket and static option)
PROGRAMS = GUARD_PROGRAMS + (_axzb_jit, _axxb_jit, _pairs_jit, _z_from_x_jit) + ml.PROGRAMS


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

    ``problem``: from ``hecal.eye_in_hand`` / ``eye_to_hand`` / ``robot_world`` /
    ``from_motions`` / ``from_streams``.
    ``method``: the closed-form start (``None``: :func:`default_method`).
    ``robust``: ``None``, ``"huber"``, ``"cauchy"`` (robust losses on whitened residual blocks)
    or ``"ransac"`` (consensus over minimal sets, Cauchy refinement on the consensus set,
    then plain ML on the chi-square inliers; needs a stated noise model).
    ``solver``, ``backend``: ``"lm"`` / ``"gn"`` with ``"optimistix"`` / ``"jaxopt"``.
    ``refine``: ``False`` returns the closed form alone (with its Laplace covariance).
    ``start``: ``X0`` or ``(X0, Z0)`` instead of a closed form (skips the convention check).
    ``on_degenerate``: ``"raise"`` (default) or ``"warn"`` (see the module docstring).
    ``check_conventions``: score the other readings of the data when the fit is poor.
    ``max_steps``: iteration limit of the solver.
    ``key``: PRNG key of ``robust="ransac"`` (default ``PRNGKey(0)``).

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
    diag = None
    if check_conventions and start is None:
        diag = diagnose_problem(problem)
        alt = diag.alternative()
        if (
            alt is not None
            and _far_off(diag.given(), max(6 * n - p, 1), noise_known)
            and not _degenerate_reading(problem, alt.name)
        ):
            raise InconsistentDataError(convention_message(diag, alt), alt.name, diag)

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
    from robocal.lie import check_poses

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
        from hecal.ml import losses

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
    if bool(est.identifiable) and not _finite_estimate(est):
        raise ValueError(
            "hecal.calibrate: the estimate is not finite although the data determine it (X, Z "
            "or their covariance holds NaN or infinity): the poses' values overflow the "
            "arithmetic. Check the inputs for corrupt values or wrong units."
        )
    if noise_known and robust is None and bool(est.identifiable):
        pval = float(est.chi2_pvalue())
        if pval < P_FAR:
            fits = []
            if check_conventions and start is None and problem.timing is None:
                fits = _other_fits(problem, est, method, kw, diag)
            warnings.warn(
                _far_above_message(est, pval, _block_chi2(problem, est), fits),
                ModelMismatchWarning,
                stacklevel=2,
            )
        else:
            from scipy.special import chdtr  # the chi-square distribution function

            plow = float(chdtr(int(est.dof), float(est.chi2)))
            if plow < P_LOW:
                warnings.warn(
                    _far_below_message(problem, est, plow),
                    NoiseOverstatedWarning,
                    stacklevel=2,
                )
    return est


def _finite_estimate(est: Estimate) -> bool:
    cov = None if est.covariance is None else np.asarray(est.covariance)
    return _finite(np.asarray(est.X), None if est.Z is None else np.asarray(est.Z)) and (
        cov is None or bool(np.all(np.isfinite(cov)))
    )


def _fits(est: Estimate) -> bool:
    """An identifiable fit within its chi-square distribution (upper-tail p-value >= P_FITS)."""
    from scipy.special import chdtrc

    return bool(est.identifiable) and float(chdtrc(int(est.dof), float(est.chi2))) >= P_FITS


def _frame_flipped(noise, which: str):
    """The stated noise with side ``which``'s covariance read in its other frame (the same
    numbers as a left perturbation instead of a right one, or back), or ``None`` when that side
    has no noise. Both sides as full covariances: one compiled program for either flip."""
    from hecal.ml.noise import FRAMES, NoiseModel

    levels = ("rot_A", "trans_A", "rot_B", "trans_B", "cov_A", "cov_B")
    if any(
        np.ndim(getattr(noise, k)) not in (0, 2) for k in levels if getattr(noise, k) is not None
    ):
        return None  # per-measurement noise: left as it is
    SA, SB = (np.asarray(noise.side_covariances(s, 1, np.float64))[0] for s in "AB")
    if not np.any(SA if which == "A" else SB):
        return None
    frames = {"A": noise.frame_A, "B": noise.frame_B}
    frames[which] = FRAMES[1 - FRAMES.index(frames[which])]
    return NoiseModel(cov_A=SA, cov_B=SB, frame_A=frames["A"], frame_B=frames["B"])


def _other_fits(problem: Problem, est: Estimate, method, kw, diag) -> list[str]:
    """The maximum-likelihood fits of the other explanations of data far above their
    distribution (module docstring, step 6): the two stacks swapped, and the noise of either
    stack stated in the other frame (``frame_A`` / ``frame_B``: the same data can fit a swap
    and a misplaced frame alike). Raises ``hecal.InconsistentDataError`` when the swap alone
    fits; returns the explanations that fit (words for the warning), else nothing."""
    robot, sensor = ARGUMENTS[problem.setup]
    quiet = dict(check_conventions=False, on_degenerate="warn", **kw)

    def fitted(build, **extra):
        """The estimate of the explanation when it fits its distribution, else ``None``."""
        try:  # an explanation that is not a problem of its own gives no verdict
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                alt = calibrate(build(), **quiet, **extra)
        except ValueError:
            return None
        return alt if _fits(alt) else None

    swapped = fitted(lambda: swapped_problem(problem), method=method)
    frames = []
    for which, name in (("A", robot), ("B", sensor)):
        flipped = _frame_flipped(problem.stated_noise, which)
        if flipped is None:
            continue
        # started at the estimate as given: the frame changes the weights, not the geometry
        if fitted(lambda f=flipped: problem.with_noise(f), start=(est.X, est.Z)) is not None:
            frame = getattr(flipped, f"frame_{which}")
            frames.append(f"the noise of {name} stated in frame_{which}='{frame}'")
    if swapped is not None and not frames:
        raise InconsistentDataError(
            "hecal.calibrate: "
            + swap_message(problem.setup, float(est.chi2), float(swapped.chi2), int(swapped.dof)),
            "robot and sensor swapped",
            diag,
        )
    return frames + (["the robot and sensor poses swapped"] if swapped is not None else [])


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
