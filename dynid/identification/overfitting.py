"""Does an identification overfit its log? Blocked cross-validation beside the in-sample fit.

:func:`cross_validate` refits the estimator of :func:`dynid.identify` on ``K`` folds of the log
and compares what the folds predict of the samples they left out with the full fit's residuals;
the result, :class:`CrossValidation`, is ``Identification.cross_validation``.

**Folds.** Each log is cut into ``K`` (default 5) contiguous blocks of equal sample count,
``S_1 .. S_K`` (with several logs, block ``k`` of every log belongs to fold ``k``); fold ``k``
fits on the samples outside ``S_k`` and outside ``gap`` samples on either side of it
(:func:`dynid.identification.selection.segment_masks`, hv-block cross-validation: the zero-phase
filter of :func:`dynid.preprocess` spreads a torque sample's noise over its neighbours, which the
gap keeps out of the fit; :func:`dynid.identify` sets ``gap = 2 rate / cutoff`` samples for
preprocessed samples, the rule of :mod:`dynid.identification.selection`) and predicts ``S_k``.
Blocked rather than random folds because neighbouring samples of a log are correlated (Bergmeir &
Benitez 2012; Racine 2000). The fold fits are the main fit's estimator: OLS or Gautier's two-step
WLS, each fold's noise per joint re-estimated from its own rows
(:func:`dynid.identification.selection.fold_estimate` from the
per-joint normal equations; several logs: :func:`robocal.lsq.weighted_least_squares` with the
logs' own noise levels, the held-out rows zeroed). A ``"physical"`` identification is
cross-validated with WLS, the least-squares estimate it starts from (a refit of the interior
point per fold would cost ``K`` solves); :attr:`CrossValidation.estimator` says which.

**The fold law.** With ``A = S^-1/2 Phi`` the whitened regressor (rows of joint ``j`` scaled
by the fit's ``1 / sigma_j``; OLS: unscaled), ``e`` the whitened errors, ``B = A^T A`` and ``C``
the estimate's covariance (the identification's own: white or HAC, :mod:`robocal.hac`), the rows
fall into *atoms* ``a``: the rows of one held-out block with one membership of every fold's
training rows (the blocks' interiors and the strips within ``gap`` of a neighbour), with normal
matrices ``B_a`` and scores ``s_a = A_a^T e_a``. The noise model of ``C`` is
``C = B^-1 M B^-1``, ``M = sum_t A_t^T Omega A_t``, ``Omega (n, n)`` the long-run covariance of
the whitened errors (white: ``c I``; HAC: :mod:`robocal.hac`'s stationary ``Omega``); ``Omega``
is recovered from ``C`` by least squares of ``B C B`` on the ``N_kl = sum_t a_tk a_tl^T``
(exact for both; :mod:`robocal.hac`'s term for torques read at jittered instants is projected on
this form). The scores are then Gaussian with covariance ``M_a = sum_{t in a} A_t^T Omega
A_t``, independent across atoms where the errors decorrelate within the gap. Fold ``k`` fits
``beta_(-k) - beta_0 = B_(-k)^-1 s_(-k)`` (``B_(-k)``, ``s_(-k)`` the sums over its training
atoms; a fold's WLS noise levels, re-estimated from its rows, are taken as the full fit's), so
its held-out errors on block ``k`` are ``e^(k) = A_k B_(-k)^-1 s_(-k) - e_k`` and the full
fit's residuals there ``r_k = e_k - A_k B^-1 s``. Everything below is a function of the stacked
``s`` with the exact fold matrices: ``K`` solves of ``P x P`` systems, no approximation in
``P / M`` and none on how the blocks resemble each other.

**The generalisation gap.** ``SSE_in,k = |r_k|^2`` and ``SSE_cv,k = |e^(k)|^2`` (whitened); the
held-out noise ``|e_k|^2`` cancels from their difference,

    SSE_cv,k - SSE_in,k = s_(-k)^T B_(-k)^-1 B_k B_(-k)^-1 s_(-k) - 2 s_k^T B_(-k)^-1 s_(-k)
                          + 2 s_k^T B^-1 s - s^T B^-1 B_k B^-1 s,

so ``sum_k (SSE_cv,k - SSE_in,k) = s^T Q s``, a quadratic form in Gaussian scores: ``sum_i
lambda_i chi^2_1`` with ``lambda`` the eigenvalues of ``R^T Q R`` (``R R^T`` the block-diagonal
of the ``M_a``; weights of either sign). Its mean ``mu = sum_i lambda_i`` is the excess expected
without overfitting; for white OLS errors without a gap ``mu = sigma^2 sum_k (tr(B_k B_(-k)^-1)
+ tr(B_k B^-1))``, which is the familiar first-order ``tr(C B_k)(1 + 1 / f_k)`` (``f_k`` a
fold's share of the rows) only when each ``B_k`` is proportional to ``B``. Blocks of a single
trajectory period excite different directions, and a fold's covariance ``(A^T A - B_k)^-1`` is
then far larger than ``C / f_k`` (52 times the first-order excess on the CLI test's 4 s TX90 log
of one period, white or HAC): the held-out error of such folds is large, and expected. The
statistic is ``D = sum_k SSE_cv,k - SSE_in,k - mu``, zero in expectation; the gap is significant
when ``D`` exceeds the ``1 - alpha`` quantile of the law less ``mu`` (saddlepoint approximation,
:func:`weighted_chi2_quantile`; default ``alpha = 0.01``), i.e. when the MSE ratio exceeds
:attr:`CrossValidation.ratio_limit`. A positive ``D`` says the held-out error exceeds what the
noise model and the folds' own covariances explain: a model error (a missing term, a wrong
friction law), errors that are not stationary, or a covariance that understates the noise.
Reported beside it: :attr:`CrossValidation.mse_ratio` ``sum SSE_cv / sum SSE_in``,
:attr:`CrossValidation.expected_ratio` ``(sum SSE_in + mu) / sum SSE_in``, the per-joint RMS
errors in N m, unweighted (:attr:`in_sample_rms`, :attr:`cv_rms`). The law takes ``C`` as known;
a HAC covariance estimated from the residuals carries some 5-20 % error of its own
(:mod:`robocal.hac`).

**Parameter stability.** Fold ``k``'s deviation ``d_k = beta_(-k) - beta = F_k s`` with
``F_k = B_(-k)^-1 E_(-k) - B^-1 E`` (``E``, ``E_(-k)`` the sums over all and over fold ``k``'s
training atoms): the stacked deviations are Gaussian with covariance ``F diag(M_a) F^T``
(white OLS without a gap: ``cov d_k = sigma^2 (B_(-k)^-1 - B^-1)``, positive semi-definite, and
correlated across folds, which share rows). For parameter ``i`` the ``K`` deviations
``d_i`` have the ``K x K`` covariance ``V_i`` (that block), and
``d_i^T V_i^+ d_i ~ chi^2_(r_i)`` (``r_i`` the rank of ``V_i``, ``K`` in practice), exactly
for Gaussian errors and known ``C``, the folds' correlation included. Its p-value ``p_i`` as a
normal deviate, :attr:`CrossValidation.stability` ``z_i = Phi^-1(1 - p_i)`` (``N(0, 1)``
without overfitting), flags parameter ``i`` above ``Phi^-1(1 - alpha / P)``, Bonferroni over
the ``P`` dependent statistics (a fit whose noise model is right flags none with probability
``>= 1 - alpha``; ``z > 3.58`` for ``P = 58``, ``alpha = 0.01``). A parameter flagged moves
across the folds by more than the noise explains: what some blocks determine, the others
contradict (a model error again, or a covariance that is too small). This replaces the
delete-a-block jackknife variance (Shao & Wu 1989; Kunsch 1989), whose law assumes blocks
that resemble each other and which flagged 36 of 58 parameters of a correct fit on one period.

**Fitted share.** Neither test sees a correct model with too many parameters for its rows: its
large held-out error is what its folds' covariances predict. That is overfitting in the plain
sense, the fit absorbs the noise. Since ``C = B^-1 A^T Sigma A B^-1`` (``Sigma`` the errors'
covariance), ``tr(B C) = tr(H Sigma)`` with ``H`` the hat matrix, exactly: the residuals keep
``E|r|^2 = E|e|^2 - tr(B C)`` and predicting a repeat of the log (same states, fresh noise)
costs ``E|e|^2 + tr(B C)``. :attr:`CrossValidation.fitted_share`
``phi = tr(B C) / (|r|^2 + tr(B C))`` estimates the share of the noise the fit absorbs
(``P / M`` for white OLS; larger for correlated errors, whose rows count less), and the
in-sample MSE understates that prediction MSE by ``(1 + phi) / (1 - phi)``. The fit overfits by
definition when this exceeds 2, ``phi > 1/3`` (:data:`MAX_FITTED_SHARE`; fewer than three
effective rows per parameter): a threshold of the definition, not a noise quantile.

**Verdict.** :attr:`CrossValidation.overfit` is true when the gap is significant, a parameter
is flagged or the fitted share is above :data:`MAX_FITTED_SHARE`; without overfitting the two
tests raise a false alarm with probability at most about ``2 alpha``. A fold whose rows leave a
parameter undetermined has no finite estimate: its held-out error and every parameter's ``z``
are infinite (flagged). So are all the figures, the fitted share included, of a fit whose
covariance is not positive semi-definite beyond rounding (a HAC covariance of a few samples
whose normal matrix is near singular).

Measured (``validation/dynid_overfitting_evidence.py``, TX90, random trajectories of the CLI
test's recipe, 0.05 N m white torque noise, :func:`dynid.preprocess` at 10 Hz, default WLS +
HAC, the true model; 95 % Wilson intervals): false alarms 1 of 40 on 4 s logs (one period) and
1 of 40 on 12 s logs, 2 of 80 = 2.5 % [0.7, 8.7] together; ``D / sd(D)`` had mean -0.05 and sd
1.00 on the 4 s logs, mean 0.00 and sd 0.69 on the 12 s ones (the law's spread is conservative
there, its mean right). The 20-sample fit with a superfluous Stribeck term (64 parameters,
120 rows) was judged overfit in 18 of 18 draws (15 by the fitted share, 4 by the gap, 7 by
unstable parameters).

References: C. Bergmeir, J. M. Benitez, "On the use of cross-validation for time series
predictor evaluation", Information Sciences 191 (2012); J. Racine, "Consistent cross-validatory
model-selection for dependent data: hv-block cross-validation", J. Econometrics 99 (2000); J.
Shao, C. F. J. Wu, "A general theory for jackknife variance estimation", Annals of Statistics 17
(1989); H. R. Kunsch, "The jackknife and the bootstrap for general stationary observations",
Annals of Statistics 17 (1989); D. Kuonen, "Saddlepoint approximations for distributions of
quadratic forms in normal variables", Biometrika 86 (1999); T. Hastie, R. Tibshirani, J.
Friedman, "The Elements of Statistical Learning", 2nd ed. (2009), sec. 7.4 (optimism of the
training error).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats
from jaxtyping import Bool, Float, Int

from dynid.identification.selection import fold_estimate, segment_masks
from robocal.lsq import least_squares, row_weights, weighted_least_squares

__all__ = [
    "N_FOLDS",
    "ALPHA",
    "MAX_FITTED_SHARE",
    "CrossValidation",
    "fold_masks",
    "fold_law",
    "FoldLaw",
    "weighted_chi2_quantile",
    "cross_validate",
]

#: default number of contiguous blocks (folds)
N_FOLDS = 5
#: default significance level of the verdict's two tests
ALPHA = 0.01
#: the share of the noise a fit may absorb before it overfits by definition: above it, the
#: expected prediction MSE on a repeat of the log exceeds twice the in-sample MSE
MAX_FITTED_SHARE = 1.0 / 3.0


@dataclasses.dataclass(frozen=True)
class CrossValidation:
    """Blocked cross-validation of an identification (module docstring).

    * ``n_folds`` ``K``, ``gap`` (samples dropped from a fold's fit on each side of its held-out
      block), ``estimator`` (``"ols"``/``"wls"``) the fits', ``alpha`` the tests' level.
    * ``in_sample_rms``, ``cv_rms`` ``(n,)`` (N m): per joint, the RMS of the full fit's
      residuals and of the held-out errors over all samples; :attr:`rms_ratio` their ratio.
    * ``mse_ratio``: ``sum SSE_cv / sum SSE_in`` (whitened); ``expected_ratio`` its value without
      overfitting (the exact fold law), ``ratio_limit`` its ``1 - alpha`` quantile then;
      ``excess`` ``D`` and ``excess_sd`` its standard deviation without overfitting (whitened
      squared errors; N m^2 for OLS).
    * ``names``, ``fold_parameters`` ``(K, P)``: the parameters and each fold's estimate;
      ``stability`` ``(P,)``: ``z_i``, the fold deviations' chi-square against their exact law
      as a normal deviate (``N(0, 1)`` without overfitting), ``stability_threshold`` the
      Bonferroni bound on it.
    * ``fitted_share``: ``phi``, the share of the noise the fit absorbs (above
      :data:`MAX_FITTED_SHARE`: overfit).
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
    fitted_share: float = 0.0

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
    def fits_noise(self) -> bool:
        """Whether the fit absorbs more than :data:`MAX_FITTED_SHARE` of the noise (too many
        parameters for what the log determines)."""
        return bool(not self.fitted_share <= MAX_FITTED_SHARE)

    @property
    def overfit(self) -> bool:
        """The verdict: a significant generalisation gap, an unstable parameter or a fit that
        absorbs too large a share of the noise."""
        return self.gap_significant or bool(self.unstable) or self.fits_noise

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
            f"covariance (z > {self.stability_threshold:.2f})"
        )
        if bad:
            shown = ", ".join(bad[:5]) + (", ..." if len(bad) > 5 else "")
            moved += f": {shown}"
        share = (
            f"the fit absorbs {100 * self.fitted_share:.3g} % of the noise (at most "
            f"{100 * MAX_FITTED_SHARE:.3g} %)"
        )
        verdict = "OVERFIT" if self.overfit else "no overfitting"
        return f"{verdict}: {head}; {moved}; {share}"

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
            fits_noise=self.fits_noise,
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
            fitted_share=f(d.get("fitted_share", 0.0)),
        )


def fold_masks(
    lengths: Sequence[int], n_folds: int = N_FOLDS, gap: int = 0
) -> tuple[Int[np.ndarray, " T"], Bool[np.ndarray, "K T"]]:
    """The held-out block of every sample and the training rows of every fold, for logs of
    ``lengths`` samples stacked in order: each log cut into ``n_folds`` contiguous blocks of
    equal count (block ``k`` of each log in fold ``k``), a fold's training rows the other
    blocks' farther than ``gap`` samples from its own
    (:func:`dynid.identification.selection.segment_masks` on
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


# One fold at a time, not vmapped over the folds: the per-fold program is the one the full fit
# already runs, and a vmapped solve is a batched LAPACK call, the form that deadlocks on the
# jaxlib releases the declared range leaves out (docs/known-issues.md).
_group_fold_fit_jit = jax.jit(_group_fold_fit, static_argnames=("n_groups", "method"))


def _fold_estimates(Phi, tau, train, method, groups, n_groups) -> np.ndarray:
    """``(K, P)``: each fold's estimate (rows of ``NaN`` where its rows do not determine it)."""
    K = train.shape[0]
    P = Phi.shape[-1]
    if groups is not None and n_groups > 1:
        Phi_j, tau_j, groups_j = jnp.asarray(Phi), jnp.asarray(tau), jnp.asarray(groups)
        betas = [
            _group_fold_fit_jit(Phi_j, tau_j, jnp.asarray(train[k]), groups_j, n_groups, method)
            for k in range(K)
        ]
        return np.asarray(jnp.stack(betas), np.float64)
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


def _long_run(A, B, C) -> np.ndarray:
    """``Omega (n, n)``: the long-run covariance of the whitened errors for which ``C`` is the
    sandwich ``B^-1 (sum_kl Omega_kl N_kl) B^-1`` (least squares of ``B C B`` on the ``N_kl``),
    symmetrised and clipped to positive semi-definite."""
    n, P = A.shape[1], A.shape[2]
    N = np.einsum("tkp,tlq->pqkl", A, A).reshape(P * P, n * n)
    om = np.linalg.lstsq(N, (B @ C @ B).reshape(-1), rcond=None)[0].reshape(n, n)
    lam, U = np.linalg.eigh(0.5 * (om + om.T))
    return (U * np.maximum(lam, 0.0)) @ U.T


def weighted_chi2_quantile(lam: np.ndarray, p: float) -> float:
    """The ``p`` (``> 1/2``) quantile of ``sum_i lam_i chi^2_1`` (independent, weights of either
    sign) by the Lugannani-Rice saddlepoint approximation of its tail (Kuonen 1999): with the
    cumulant generating function ``K(t) = -1/2 sum_i log(1 - 2 t lam_i)``, the point
    ``x = K'(t)`` has ``P(X > x) ~ 1 - Phi(w) + phi(w) (1 / u - 1 / w)``,
    ``w = sqrt(2 (t x - K(t)))``, ``u = t sqrt(K''(t))``; solved for ``t`` in
    ``(0, 1 / (2 max lam))``."""
    s = float(np.max(lam))
    if not s > 0:
        return 0.0
    lam = lam / s

    def tail(t):
        d = 1.0 - 2.0 * t * lam
        x = float(np.sum(lam / d))
        k = -0.5 * float(np.sum(np.log(d)))
        w = math.sqrt(max(2.0 * (t * x - k), 0.0))
        u = t * math.sqrt(2.0 * float(np.sum((lam / d) ** 2)))
        return x, scipy.stats.norm.sf(w) + scipy.stats.norm.pdf(w) * (1.0 / u - 1.0 / w)

    t_hi = 0.5 * (1.0 - 1e-12)
    t = scipy.optimize.brentq(lambda t: tail(t)[1] - (1.0 - p), 1e-3 * t_hi, t_hi, xtol=1e-14)
    return s * tail(t)[0]


class FoldLaw(NamedTuple):
    """:func:`fold_law`'s result: ``weights`` of the excess ``sum_k SSE_cv,k - SSE_in,k`` as
    ``sum_i weights_i chi^2_1``, ``deviations (K P, K P)`` the covariance of the stacked
    ``beta_(-k) - beta`` and ``ok (K,)`` the folds whose training rows determine the
    parameters."""

    weights: np.ndarray
    deviations: np.ndarray
    ok: np.ndarray


def fold_law(
    A: Float[np.ndarray, "T n P"],
    C: Float[np.ndarray, "P P"],
    labels: Int[np.ndarray, " T"],
    train: Bool[np.ndarray, "K T"],
) -> FoldLaw:
    """The law of the folds' statistics under the noise model of ``C`` (module docstring) for
    the whitened regressor ``A`` and the folds ``labels``, ``train`` of :func:`fold_masks`:
    atom ``a`` the rows of one held-out block with one membership of every fold's training
    rows, ``B_a`` its normal matrix, ``s_a = A_a^T e_a`` its score with covariance
    ``M_a = sum_t A_t^T Omega A_t``; fold ``k``'s ``beta_(-k) - beta = F_k s`` and the excess
    ``s^T Q s``."""
    T, n, P = A.shape
    K = train.shape[0]
    sig = np.concatenate([labels[None, :], train.astype(np.int64)]).T
    atoms, inv = np.unique(sig, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    nA = atoms.shape[0]
    B = np.einsum("tjp,tjq->pq", A, A)
    lam, U = np.linalg.eigh(_long_run(A, B, C))
    Aw = np.einsum("ij,tjp->tip", (U * np.sqrt(lam)).T, A)  # Omega^1/2 A_t
    Ba = np.stack([np.einsum("tjp,tjq->pq", A[inv == a], A[inv == a]) for a in range(nA)])
    Ma = np.stack([np.einsum("tjp,tjq->pq", Aw[inv == a], Aw[inv == a]) for a in range(nA)])
    ev, V = np.linalg.eigh(Ma)
    Ra = V * np.sqrt(np.maximum(ev, 0.0))[:, None, :]  # M_a = Ra Ra^T
    held, tr = atoms[:, 0], atoms[:, 1:].astype(bool)  # (nA,), (nA, K)
    Binv = np.linalg.inv(B)
    Q = np.zeros((nA, P, nA, P))
    F = np.zeros((K, P, nA, P))
    ok = np.ones(K, bool)
    one = np.ones(nA)
    for k in range(K):
        t, h = tr[:, k].astype(np.float64), (held == k).astype(np.float64)
        Bk = np.einsum("a,apq->pq", h, Ba)
        try:
            Btri = np.linalg.inv(np.einsum("a,apq->pq", t, Ba))
        except np.linalg.LinAlgError:
            ok[k] = False
            continue
        if not np.all(np.isfinite(Btri)):
            ok[k] = False
            continue
        # D_k = s_-k^T Bt^-1 B_k Bt^-1 s_-k - 2 s_k^T Bt^-1 s_-k + 2 s_k^T B^-1 s
        #       - s^T B^-1 B_k B^-1 s   (the held-out noise |e_k|^2 cancels)
        X, Y = Btri @ Bk @ Btri, Binv @ Bk @ Binv
        Q += np.einsum("a,b,pq->apbq", t, t, X) - np.einsum("a,b,pq->apbq", one, one, Y)
        S = np.einsum("a,b,pq->apbq", h, t, Btri) - np.einsum("a,b,pq->apbq", h, one, Binv)
        Q -= S + S.transpose(2, 3, 0, 1)
        F[k] = np.einsum("a,pq->paq", t, Btri) - np.einsum("a,pq->paq", one, Binv)
    Rb = np.zeros((nA, P, nA, P))
    for a in range(nA):
        Rb[a, :, a, :] = Ra[a]
    Rb = Rb.reshape(nA * P, nA * P)
    W = Rb.T @ Q.reshape(nA * P, nA * P) @ Rb
    G = F.reshape(K * P, nA * P) @ Rb
    return FoldLaw(_eigvalsh(0.5 * (W + W.T)), G @ G.T, ok)


def _eigvalsh(W: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.eigvalsh(W)
    except np.linalg.LinAlgError:  # LAPACK's divide and conquer failing: bisection instead
        return scipy.linalg.eigh(W, eigvals_only=True, driver="evx")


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
    A = Phi * w[..., None]
    r_in = tau - Phi @ beta
    with np.errstate(invalid="ignore", over="ignore"):
        pred = np.einsum("tjp,kp->ktj", Phi, np.nan_to_num(betas, nan=0.0))
    held = labels[None, :] == np.arange(K)[:, None]  # (K, T)
    # a covariance that is not positive semi-definite beyond its float32 rounding (a fit too
    # poorly determined for its own covariance) has no law: every figure infinite, overfit
    C = 0.5 * (C + C.T)
    ev = np.linalg.eigvalsh(C) if np.all(np.isfinite(C)) else np.full(P, np.nan)
    psd = bool(np.all(np.isfinite(ev)) and ev[0] >= -P * 1.2e-7 * np.max(np.abs(ev)))
    # the law in parameters scaled to unit diagonal of B (the statistics do not depend on it)
    d = 1.0 / np.sqrt(np.maximum(np.einsum("tjp,tjp->p", A, A), 1e-300))
    law = fold_law(A * d, C / np.outer(d, d), labels, train) if psd else None
    bad_fold = ~np.all(np.isfinite(betas), axis=1) | (~law.ok if psd else True)
    r_cv = np.zeros((T, n))
    for k in range(K):
        r_cv[held[k]] = np.inf if bad_fold[k] else (pred[k] - tau)[held[k]]
    sse_in = np.array([np.sum((w * r_in)[held[k]] ** 2) for k in range(K)])
    sse_cv = np.array([np.sum((w * r_cv)[held[k]] ** 2) for k in range(K)])
    lam = law.weights if psd else np.zeros(1)
    mu, var = float(lam.sum()), float(2.0 * np.sum(lam * lam))
    with np.errstate(invalid="ignore"):
        D = float(np.sum(sse_cv - sse_in)) - mu
    d_max = weighted_chi2_quantile(lam, 1.0 - alpha) - mu if var > 0 else 0.0
    total_in = max(float(sse_in.sum()), 1e-300)
    # each parameter's fold deviations against their joint law: chi2 of rank r_i
    dev = (betas - beta[None, :]) / d  # in the scaled parameters
    z = np.full(P, np.inf)
    if not np.any(bad_fold):
        for i in range(P):
            idx = np.arange(K) * P + i
            ev, U = np.linalg.eigh(law.deviations[np.ix_(idx, idx)])
            keep = ev > 1e-9 * max(float(ev.max()), 1e-300)
            x = U[:, keep].T @ dev[:, i]
            stat = float(np.sum(x * x / ev[keep]))
            z[i] = float(scipy.stats.norm.isf(scipy.stats.chi2.sf(stat, int(keep.sum()))))
    z_max = float(scipy.stats.norm.isf(alpha / P))
    Bfull = np.einsum("tjp,tjq->pq", A, A)
    fitted = float(np.trace(Bfull @ C))
    share = fitted / max(float(np.sum((w * r_in) ** 2)) + fitted, 1e-300) if psd else math.inf
    counted = labels >= 0
    return CrossValidation(
        n_folds=K,
        gap=int(gap),
        estimator=method,
        alpha=float(alpha),
        in_sample_rms=tuple(float(x) for x in np.sqrt(np.mean(r_in[counted] ** 2, axis=0))),
        cv_rms=tuple(float(x) for x in np.sqrt(np.mean(r_cv[counted] ** 2, axis=0))),
        mse_ratio=float(sse_cv.sum() / total_in),
        expected_ratio=float((sse_in.sum() + mu) / total_in),
        ratio_limit=float((sse_in.sum() + mu + d_max) / total_in),
        excess=D if math.isfinite(D) else math.inf,
        excess_sd=math.sqrt(var),
        names=tuple(names),
        fold_parameters=tuple(tuple(float(x) for x in row) for row in betas),
        stability=tuple(float(x) for x in z),
        stability_threshold=z_max,
        fitted_share=share,
    )
