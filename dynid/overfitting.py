"""Does an identification overfit its log? Blocked cross-validation beside the in-sample fit.

:func:`cross_validate` refits the estimator of :func:`dynid.identify` on ``K`` folds of the log
and compares what the folds predict of the samples they left out with the full fit's residuals;
the result, :class:`CrossValidation`, is ``Identification.cross_validation``.

**Folds.** Each log is cut into ``K`` (default 5) contiguous blocks of equal sample count,
``S_1 .. S_K`` (with several logs, block ``k`` of every log belongs to fold ``k``); fold ``k``
fits on the samples outside ``S_k`` and outside ``gap`` samples on either side of it
(:func:`dynid.selection.segment_masks`, hv-block cross-validation: the zero-phase filter of
:func:`dynid.preprocess` spreads a torque sample's noise over its neighbours, which the gap keeps
out of the fit; :func:`dynid.identify` sets ``gap = 2 rate / cutoff`` samples for preprocessed
samples, the rule of :mod:`dynid.selection`) and predicts ``S_k``. Blocked rather than random
folds because neighbouring samples of a log are correlated (Bergmeir & Benitez 2012; Racine
2000). The fold fits are the main fit's estimator: OLS or Gautier's two-step WLS, each fold's
noise per joint re-estimated from its own rows (:func:`dynid.selection.fold_estimate` from the
per-joint normal equations; several logs: :func:`dynid.lsq.weighted_least_squares` with the
logs' own noise levels, the held-out rows zeroed). A ``"physical"`` identification is
cross-validated with WLS, the least-squares estimate it starts from (a refit of the interior
point per fold would cost ``K`` solves); :attr:`CrossValidation.estimator` says which.

**The generalisation gap.** With ``A = S^-1/2 Phi`` the whitened regressor (rows of joint ``j``
scaled by the fit's ``1 / sigma_j``; OLS: unscaled), ``C`` the estimate's covariance (the
identification's own: white or HAC, :mod:`dynid.hac`), ``r`` the full fit's residuals and
``e^(k)`` the held-out errors of fold ``k`` on ``S_k``:

    SSE_in,k = |S^-1/2 r_{S_k}|^2,    SSE_cv,k = |S^-1/2 e^(k)|^2.

For a model that does not overfit (P small against the rows, the fit's noise model right, blocks
that resemble each other), to first order in ``P / M``: the fit absorbs ``E[e^T H e] =
tr(C B)`` of the noise (``B = A^T A``; ``P sigma^2`` for white noise, more for noise correlated
in time), block ``k`` its leverage ``h_k = tr(C B_k)``, and a fold fitted on a fraction ``f_k``
of the rows has covariance ``C / f_k``, so

    E[SSE_cv,k] = E[SSE_in,k] + h_k (1 + 1 / f_k).

(For OLS with white noise, ``sum_k`` gives the familiar in-sample ``sigma^2 (M - P)`` against
held-out ``sigma^2 (M + P K / (K - 1))``.) The statistic is the paired excess
``D = sum_k SSE_cv,k - SSE_in,k - h_k (1 + 1 / f_k)``, zero in expectation. Its law comes from
the noise: for OLS, ``e^(k) = (I - H_kk)^-1 r_k`` (the held-out errors of a linear smoother), so
``SSE_cv,k - SSE_in,k = r_k^T ((I - H_kk)^-2 - I) r_k``, a quadratic form in Gaussian noise whose
weights, for blocks that resemble each other, are ``(1 + 1 / f_k)`` times the eigenvalues of
``C B_k``: ``D + mu ~ sum_k (1 + 1 / f_k) sum_i lambda_ki chi^2_1`` with mean
``mu = sum_k (1 + 1 / f_k) tr(C B_k)`` and variance ``V = 2 sum_k (1 + 1 / f_k)^2 tr((C B_k)^2)``.
Satterthwaite's scaled chi-square ``g chi^2_nu`` (``g = V / 2 mu``, ``nu = 2 mu^2 / V``) keeps its
skew; the gap is significant when ``D > g chi^2_nu(1 - alpha) - mu`` (default ``alpha = 0.01``),
i.e. when the MSE ratio exceeds :attr:`CrossValidation.ratio_limit`. The spread of the folds'
own excesses would not do: one block that the others predict badly (the typical overfit) makes
that spread as large as the excess itself. Beyond first order, a model with many parameters for
its rows (held-out variance growing as ``1 / (M_train - P)``, not ``1 / M_train``) or
parameters that only some blocks determine (a held-out block far from the others' states) shows
up as a positive ``D``:
the held-out error exceeds what the noise and ``P / M`` explain. Reported beside it:
:attr:`CrossValidation.mse_ratio` ``sum SSE_cv / sum SSE_in`` and
:attr:`CrossValidation.expected_ratio`, the same ratio expected without overfitting, and the
per-joint RMS errors in N m, unweighted (:attr:`in_sample_rms`, :attr:`cv_rms`). The law
takes the covariance ``C`` as known; a HAC covariance estimated from the residuals
(:mod:`dynid.hac`) carries some 5-20 % error of its own, which widens the true spread of ``D``.

**Parameter stability.** The fold estimates ``beta_(-k)`` give the delete-a-block jackknife
variance (Shao & Wu 1989, delete-``d`` form; Kunsch 1989 for blocks of a time series)

    v_i = (1 / K) sum_k f_k / (1 - f_k) (beta_(-k),i - mean_k beta_(-k),i)^2,

``(K - 1) / K sum_k (...)^2`` without a gap: an estimate of the variance of ``beta_i`` from the
data's spread alone, with ``K - 1`` degrees of freedom. Where ``C`` is right,
``z_i^2 = v_i / C_ii ~ chi^2_{K-1} / (K - 1)``; parameter ``i`` moves across the folds by more
than its standard deviation accounts for when ``z_i^2`` exceeds the ``1 - alpha / P`` quantile
of that law (Bonferroni over the ``P`` parameters: a fit whose covariance is right flags none
with probability ``>= 1 - alpha``; for ``K = 5``, ``P = 58``, ``alpha = 0.01``: ``z_i > 2.36``).
:attr:`CrossValidation.stability` holds ``z_i`` (``1``: as stable as its covariance claims).

**Verdict.** :attr:`CrossValidation.overfit` is true when the gap is significant or any
parameter is flagged. A fold whose rows leave a parameter undetermined has no finite estimate:
its held-out error and those parameters' ``z`` are infinite (flagged).

References: C. Bergmeir, J. M. Benitez, "On the use of cross-validation for time series predictor
evaluation", Information Sciences 191 (2012); J. Racine, "Consistent cross-validatory
model-selection for dependent data: hv-block cross-validation", J. Econometrics 99 (2000);
J. Shao, C. F. J. Wu, "A general theory for jackknife variance estimation", Annals of
Statistics 17 (1989); H. R. Kunsch, "The jackknife and the bootstrap for general stationary
observations", Annals of Statistics 17 (1989); T. Hastie, R. Tibshirani, J. Friedman, "The
Elements of Statistical Learning", 2nd ed. (2009), sec. 7.4 (optimism of the training error).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from jaxtyping import Bool, Float, Int

from dynid.lsq import least_squares, row_weights, weighted_least_squares
from dynid.selection import fold_estimate, segment_masks

__all__ = ["N_FOLDS", "ALPHA", "CrossValidation", "fold_masks", "cross_validate"]

#: default number of contiguous blocks (folds)
N_FOLDS = 5
#: default significance level of the verdict's two tests
ALPHA = 0.01


@dataclasses.dataclass(frozen=True)
class CrossValidation:
    """Blocked cross-validation of an identification (module docstring).

    * ``n_folds`` ``K``, ``gap`` (samples dropped from a fold's fit on each side of its held-out
      block), ``estimator`` (``"ols"``/``"wls"``) the fits', ``alpha`` the tests' level.
    * ``in_sample_rms``, ``cv_rms`` ``(n,)`` (N m): per joint, the RMS of the full fit's
      residuals and of the held-out errors over all samples; :attr:`rms_ratio` their ratio.
    * ``mse_ratio``: ``sum SSE_cv / sum SSE_in`` (whitened); ``expected_ratio`` its value without
      overfitting (first order in ``P / M``), ``ratio_limit`` its ``1 - alpha`` quantile then;
      ``excess`` ``D`` and ``excess_sd`` its standard deviation without overfitting (whitened
      squared errors; N m^2 for OLS).
    * ``names``, ``fold_parameters`` ``(K, P)``: the parameters and each fold's estimate;
      ``stability`` ``(P,)``: ``z_i`` the jackknife standard deviation over the reported one,
      ``stability_threshold`` the Bonferroni bound on it.
    """

    n_folds: int
    gap: int
    estimator: str
    alpha: float
    in_sample_rms: tuple[float, ...]
    cv_rms: tuple[float, ...]
    mse_ratio: float
    expected_ratio: float
    ratio_limit: float
    excess: float
    excess_sd: float
    names: tuple[str, ...]
    fold_parameters: tuple[tuple[float, ...], ...]
    stability: tuple[float, ...]
    stability_threshold: float

    @property
    def rms_ratio(self) -> np.ndarray:
        """Per joint, held-out RMS error over in-sample RMS error."""
        return np.asarray(self.cv_rms) / np.maximum(np.asarray(self.in_sample_rms), 1e-300)

    @property
    def gap_significant(self) -> bool:
        """Whether the held-out error exceeds the in-sample one by more than the noise and
        ``P / M`` explain (the MSE ratio above :attr:`ratio_limit`; a non-finite one counts)."""
        return bool(not self.mse_ratio <= self.ratio_limit)

    @property
    def unstable(self) -> tuple[str, ...]:
        """Names of the parameters whose fold estimates spread beyond their standard deviation
        (``z_i`` above :attr:`stability_threshold`)."""
        z = np.asarray(self.stability)
        return tuple(
            nm for nm, s in zip(self.names, z, strict=True) if not s <= self.stability_threshold
        )

    @property
    def overfit(self) -> bool:
        """The verdict: a significant generalisation gap or an unstable parameter."""
        return self.gap_significant or bool(self.unstable)

    def summary(self) -> str:
        """One line: the verdict with its figures (pooled RMS over the joints, N m)."""
        pool = lambda x: float(np.sqrt(np.mean(np.asarray(x) ** 2)))  # noqa: E731
        head = (
            f"cross-validation ({self.n_folds} blocks, {self.estimator}): held-out RMS "
            f"{pool(self.cv_rms):.4g} N m vs in-sample {pool(self.in_sample_rms):.4g} N m, MSE "
            f"ratio {self.mse_ratio:.4g} (without overfitting {self.expected_ratio:.4g}, at most "
            f"{self.ratio_limit:.4g} at {100 * (1 - self.alpha):g} %)"
        )
        bad = self.unstable
        moved = (
            f"{len(bad)} of {len(self.names)} parameters move across folds beyond their "
            f"standard deviation (jackknife > {self.stability_threshold:.2f} sd)"
        )
        if bad:
            shown = ", ".join(bad[:5]) + (", ..." if len(bad) > 5 else "")
            moved += f": {shown}"
        verdict = "OVERFIT" if self.overfit else "no overfitting"
        return f"{verdict}: {head}; {moved}"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d = {k: list(map(list, v)) if k == "fold_parameters" else v for k, v in d.items()}
        for k in ("in_sample_rms", "cv_rms", "names", "stability"):
            d[k] = list(d[k])
        # non-finite figures (a fold that leaves a parameter undetermined) as null: strict JSON
        clean = lambda x: x if not isinstance(x, float) or math.isfinite(x) else None  # noqa: E731
        d = {
            k: clean(v)
            if not isinstance(v, list)
            else [[clean(y) for y in x] if isinstance(x, list) else clean(x) for x in v]
            for k, v in d.items()
        }
        d.update(
            overfit=self.overfit,
            gap_significant=self.gap_significant,
            unstable=list(self.unstable),
            rms_ratio=[clean(float(x)) for x in self.rms_ratio],
        )
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CrossValidation:
        f = lambda x: math.inf if x is None else float(x)  # noqa: E731
        return cls(
            n_folds=int(d["n_folds"]),
            gap=int(d["gap"]),
            estimator=str(d["estimator"]),
            alpha=float(d["alpha"]),
            in_sample_rms=tuple(f(x) for x in d["in_sample_rms"]),
            cv_rms=tuple(f(x) for x in d["cv_rms"]),
            mse_ratio=f(d["mse_ratio"]),
            expected_ratio=f(d["expected_ratio"]),
            ratio_limit=f(d["ratio_limit"]),
            excess=f(d["excess"]),
            excess_sd=f(d["excess_sd"]),
            names=tuple(d["names"]),
            fold_parameters=tuple(tuple(f(x) for x in row) for row in d["fold_parameters"]),
            stability=tuple(f(x) for x in d["stability"]),
            stability_threshold=float(d["stability_threshold"]),
        )


def fold_masks(
    lengths: Sequence[int], n_folds: int = N_FOLDS, gap: int = 0
) -> tuple[Int[np.ndarray, " T"], Bool[np.ndarray, "K T"]]:
    """The held-out block of every sample and the training rows of every fold, for logs of
    ``lengths`` samples stacked in order: each log cut into ``n_folds`` contiguous blocks of
    equal count (block ``k`` of each log in fold ``k``), a fold's training rows the other
    blocks' farther than ``gap`` samples from its own (:func:`dynid.selection.segment_masks` on
    the sample index). Returns ``labels (T,)`` and ``train (K, T)``."""
    labels, train = [], []
    for T_l in lengths:
        # half-integer edges: no sample on a boundary, blocks of equal count to one sample
        edges = np.linspace(-0.5, T_l - 0.5, n_folds + 1)
        lab, tr = segment_masks(np.arange(T_l, dtype=np.float64), edges, float(gap))
        labels.append(lab)
        train.append(tr)
    return np.concatenate(labels), np.concatenate(train, axis=1)


def _group_fold_fit(Phi, tau, mask, groups, n_groups: int, method: str):
    # the held-out rows zeroed (they add nothing to the sums) and, for WLS, put in a group of
    # their own so that they count towards no log's noise level
    m = mask.astype(Phi.dtype)
    A, y = Phi * m[:, None, None], tau * m[:, None]
    if method == "ols":
        return least_squares(A, y, n_samples=jnp.sum(m)).beta
    g = jnp.where(mask, groups, n_groups)
    return weighted_least_squares(A, y, groups=g, n_groups=n_groups + 1).wls.beta


_group_fold_fits = jax.jit(
    jax.vmap(_group_fold_fit, in_axes=(None, None, 0, None, None, None)),
    static_argnames=("n_groups", "method"),
)


def _fold_estimates(Phi, tau, train, method, groups, n_groups) -> np.ndarray:
    """``(K, P)``: each fold's estimate (rows of ``NaN`` where its rows do not determine it)."""
    K = train.shape[0]
    P = Phi.shape[-1]
    if groups is not None and n_groups > 1:
        betas = _group_fold_fits(
            jnp.asarray(Phi), jnp.asarray(tau), jnp.asarray(train), jnp.asarray(groups),
            n_groups, method,
        )  # fmt: skip
        return np.asarray(betas, np.float64)
    out = np.full((K, P), np.nan)
    for k in range(K):
        A, y = Phi[train[k]], tau[train[k]]
        At = np.ascontiguousarray(A.transpose(1, 2, 0))  # (n, P, T_k): per-joint sums
        G = At @ np.ascontiguousarray(A.transpose(1, 0, 2))
        b = np.einsum("jpt,tj->jp", At, y)
        yy = np.sum(y * y, axis=0)
        if A.shape[0] * A.shape[1] <= P:
            continue  # fewer equations than parameters: undetermined
        try:
            out[k] = fold_estimate(G, b, yy, int(A.shape[0]), method)
        except np.linalg.LinAlgError:
            pass
    return out


def cross_validate(
    Phi: Float[np.ndarray, "T n P"],
    tau: Float[np.ndarray, "T n"],
    beta: Float[np.ndarray, " P"],
    covariance: Float[np.ndarray, "P P"],
    names: Sequence[str],
    method: str,
    weights=None,
    groups=None,
    n_groups: int = 1,
    n_folds: int = N_FOLDS,
    gap: int = 0,
    alpha: float = ALPHA,
) -> CrossValidation:
    """Blocked cross-validation of the fit ``beta`` (covariance ``covariance``) of
    ``tau = Phi beta`` by ``method`` (``"ols"``/``"wls"``), module docstring.

    ``Phi (T, n, P)`` the regressor of the samples (N m per parameter unit), ``tau (T, n)`` (N m);
    ``weights`` the fit's ``1 / sigma_j`` per joint ``(n,)`` or per row ``(T, n)`` (1 / N m;
    ``None``: unweighted, OLS) that whiten the errors of the gap test; ``groups (T,)`` the log
    (``0 .. n_groups - 1``, stacked in order) of each sample, for several logs; ``gap``
    (samples) dropped from each fold's fit on either side of its block; ``alpha`` the level of
    both tests. Raises ``ValueError`` when a log has fewer samples than folds."""
    if not (isinstance(n_folds, int) and n_folds >= 2):
        raise ValueError(f"the cross-validation needs an integer >= 2 folds, got {n_folds!r}")
    Phi = np.asarray(Phi, np.float64)
    tau = np.asarray(tau, np.float64)
    beta = np.asarray(beta, np.float64)
    C = np.asarray(covariance, np.float64)
    T, n, P = Phi.shape
    K = n_folds
    lengths = [T] if groups is None else np.bincount(np.asarray(groups), minlength=n_groups)
    if min(lengths) < K:
        raise ValueError(f"a log of {min(lengths)} samples is too short for {K} folds")
    labels, train = fold_masks(lengths, K, gap)
    betas = _fold_estimates(Phi, tau, train, method, groups, n_groups)

    w = row_weights(np.ones(n) if weights is None else np.asarray(weights, np.float64))
    w = np.broadcast_to(w, (T, n))
    r_in = tau - Phi @ beta
    with np.errstate(invalid="ignore", over="ignore"):
        pred = np.einsum("tjp,kp->ktj", Phi, np.nan_to_num(betas, nan=0.0))
    bad_fold = ~np.all(np.isfinite(betas), axis=1)
    held = labels[None, :] == np.arange(K)[:, None]  # (K, T)
    r_cv = np.zeros((T, n))
    for k in range(K):
        r_cv[held[k]] = np.inf if bad_fold[k] else (pred[k] - tau)[held[k]]
    sse_in = np.array([np.sum((w * r_in)[held[k]] ** 2) for k in range(K)])
    sse_cv = np.array([np.sum((w * r_cv)[held[k]] ** 2) for k in range(K)])
    # per block C B_k: the noise its rows lend the full fit (trace) and the weights of the
    # excess's quadratic form (eigenvalues); f_k each fold's share of the rows
    Aw = Phi * w[..., None]
    CB = []
    for k in range(K):
        Ak = Aw[held[k]].reshape(-1, P)
        CB.append(C @ (Ak.T @ Ak))
    h = np.array([np.trace(m) for m in CB])
    h2 = np.array([np.sum(m * m.T) for m in CB])
    f = train.sum(axis=1) / T
    c = 1.0 + 1.0 / f
    expected = sse_in + c * h
    mu, var = float(np.sum(c * h)), float(2.0 * np.sum(c * c * h2))
    with np.errstate(invalid="ignore"):
        D = float(np.sum(sse_cv - expected))
    if mu > 0 and var > 0:  # Satterthwaite: D + mu ~ g chi2(nu)
        g, nu = var / (2.0 * mu), 2.0 * mu * mu / var
        d_max = g * float(scipy.stats.chi2.ppf(1.0 - alpha, nu)) - mu
    else:
        d_max = 0.0
    total_in = max(float(sse_in.sum()), 1e-300)
    # delete-a-block jackknife variance of each parameter against the reported one
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        dev = betas - betas.mean(axis=0)
        v = np.mean((f / (1.0 - f))[:, None] * dev * dev, axis=0)
        z = np.sqrt(v / np.diag(C))
    z = np.where(np.isfinite(z), z, np.inf)
    z_max = math.sqrt(scipy.stats.chi2.ppf(1.0 - alpha / P, K - 1) / (K - 1))
    counted = labels >= 0
    return CrossValidation(
        n_folds=K,
        gap=int(gap),
        estimator=method,
        alpha=float(alpha),
        in_sample_rms=tuple(float(x) for x in np.sqrt(np.mean(r_in[counted] ** 2, axis=0))),
        cv_rms=tuple(float(x) for x in np.sqrt(np.mean(r_cv[counted] ** 2, axis=0))),
        mse_ratio=float(sse_cv.sum() / total_in),
        expected_ratio=float(expected.sum() / total_in),
        ratio_limit=float((expected.sum() + d_max) / total_in),
        excess=D if math.isfinite(D) else math.inf,
        excess_sd=math.sqrt(var),
        names=tuple(names),
        fold_parameters=tuple(tuple(float(x) for x in row) for row in betas),
        stability=tuple(float(x) for x in z),
        stability_threshold=z_max,
    )
