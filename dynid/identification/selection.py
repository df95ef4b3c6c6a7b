"""Defaults chosen from the identification data alone: the low-pass cutoff of preprocessing, the
Coulomb smoothing (``tanh(qd / eps)`` or plain ``sign(qd)``) and the friction model, by blocked
cross-validation on contiguous segments of the identification log.

**Candidates.** Every cutoff ``f_c`` of ``cutoffs`` (Hz), every friction model of ``frictions``
(:mod:`dynid.model.friction`; default ``"none"``, ``"viscous"``, ``"viscous+coulomb"`` and
``"viscous+coulomb+stribeck"``, each with a torque offset per joint) and, for the models with a
Coulomb term, every smoothing of ``eps`` (rad/s; ``0`` is ``sign(qd)``; default ``0``, ``1e-3``
... ``0.3`` in half decades, up to the widths of Gaz et al.'s published Panda sigmoids,
``2 / phi2 = 0.1 .. 0.4`` rad/s). For each cutoff the log is preprocessed once
(:func:`dynid.preprocess`: states and parallel-filtered torques ``tau^f``; the same trim,
``1 / min(cutoffs)``, for every cutoff, so that all candidates cover the same span) together
with its *unfiltered* torques ``tau^raw`` at the same instants (``filter_torque=False``), and the
rigid-body base regressor ``W_b`` is computed once; each friction model appends its columns,
``Phi = [W_b, F(qd)]`` (the layout of :func:`dynid.identification.setup.full_regressor_rows`).

**Blocked cross-validation** (Bergmeir & Benitez 2012; Bergmeir, Hyndman & Koo 2018). The
samples' time span is cut into ``K = n_segments`` (default 5) contiguous segments
``S_1 .. S_K`` of equal duration. For each ``k`` the estimator of :func:`dynid.identify`
(Gautier's two-step WLS, or OLS for ``method="ols"``; the physical estimate is selected with
WLS) is fitted on the samples outside ``S_k`` and outside a gap ``g`` on either side of it, and
predicts the torques of ``S_k``. The gap (hv-block cross-validation, Racine 2000; Burman, Chow &
Nolan 1994) keeps the held-out segment's torques out of the fit: the zero-phase filter spreads
each torque sample over about ``1 / f_c`` seconds of its neighbours, so the filtered training
torques next to ``S_k`` would carry its noise; the default ``g = 2 / min(cutoffs)`` covers the
longest filter memory of the grid, the same for every candidate. The score of a candidate is
the relative RMS torque error of the held-out segments,

    E = sqrt( sum_k SSE_k / sum_k SST_k ),   SSE_k = sum_{s in S_k} |Phi_s beta_(-k) - tau^raw_s|^2,
    SST_k = sum_{s in S_k} |tau^raw_s|^2,

against the unfiltered torque: its noise is independent of every prediction, so
``E[|pred - tau^raw|^2] = E[|pred - tau|^2] + sigma^2`` ranks the candidates as the error to the
true torque does, whereas a target filtered at each candidate's own cutoff would reward a low
cutoff for smoothing the target and hide the torque content it cuts off.

**Choice.** The candidate of smallest ``E``; then the one-standard-error rule (Breiman et al.
1984; Hastie, Tibshirani & Friedman 2009, sec. 7.10) on the friction terms: at the chosen cutoff,
the model with the fewest terms (``none < viscous < viscous+coulomb < viscous+coulomb+stribeck``)
whose relative MSE ``E^2`` exceeds the best's by at most one standard error of the paired
difference, ``SE = sqrt(K / (K - 1) sum_k (d_k - mean(d))^2)`` with
``d_k = SSE_k^a / SST^a - SSE_k^b / SST^b`` the segments' shares of the difference (a friction
term that the data do not need is left out rather than fitted to noise). The cutoff and ``eps``
are taken at the minimum.

Cost: one rigid-body regressor per cutoff, all cutoffs' states padded to one length
(:func:`robocal.lsq.padded_samples`) so that it compiles once; the friction columns compiled once
per friction model. The folds' fits need only ``P x P`` sums: the per-joint normal equations of
each run of samples with one segment and one fold membership (the rigid-body block shared by all
friction models), summed per fold, and :func:`fold_estimate` solves them (the estimator of
:mod:`robocal.lsq`, checked against it in the tests). On the Panda's 14.7 s identification part,
8 cutoffs x 13 friction models x 5 folds take about 4 s after compilation.

References: C. Bergmeir, J. M. Benitez, "On the use of cross-validation for time series
predictor evaluation", Information Sciences 191 (2012) 192-213; C. Bergmeir, R. J. Hyndman,
B. Koo, "A note on the validity of cross-validation for evaluating autoregressive time series
prediction", Computational Statistics & Data Analysis 120 (2018) 70-83; J. Racine, "Consistent
cross-validatory model-selection for dependent data: hv-block cross-validation", Journal of
Econometrics 99 (2000) 39-61; P. Burman, E. Chow, D. Nolan, "A cross-validatory method for
dependent data", Biometrika 81 (1994) 351-358; L. Breiman, J. Friedman, R. Olshen, C. Stone,
"Classification and Regression Trees" (1984); T. Hastie, R. Tibshirani, J. Friedman, "The
Elements of Statistical Learning", 2nd ed. (2009); M. Gautier, "Dynamic identification of robots
with power model", ICRA 1997 (parallel filtering).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np
from jaxtyping import Bool, Float, Int

from dynid.data.log import JointLog
from dynid.data.samples import Samples, preprocess
from dynid.identification.setup import identification_regressor, identification_setup
from dynid.model.friction import FrictionModel, friction_model, friction_regressor
from dynid.model.robot import Robot
from robocal.lsq import padded_samples

__all__ = [
    "CUTOFFS",
    "FRICTIONS",
    "EPS",
    "Candidate",
    "Selection",
    "select_defaults",
    "segment_masks",
    "paired_standard_error",
    "fold_estimate",
]

#: default candidate cutoffs (Hz)
CUTOFFS: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0)
#: default candidate friction models (each with a torque offset per joint)
FRICTIONS: tuple[str, ...] = ("none", "viscous", "viscous+coulomb", "viscous+coulomb+stribeck")
#: default candidate Coulomb smoothings (rad/s); 0 is ``sign(qd)``
EPS: tuple[float, ...] = (0.0, 0.001, 0.003, 0.01, 0.03, 0.1, 0.3)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate of the cross-validation: its ``cutoff`` (Hz) and ``friction`` model, its
    ``score`` (relative RMS torque error of the held-out segments, module docstring), and per
    segment the share ``sse_share[k] = SSE_k / sum_k SST_k`` of its relative MSE (``score**2 =
    sum(sse_share)``) and its own relative RMS error ``segment_scores[k]``."""

    cutoff: float
    friction: FrictionModel
    score: float
    sse_share: tuple[float, ...]
    segment_scores: tuple[float, ...]

    @property
    def label(self) -> str:
        """``"8 Hz, viscous+coulomb (eps 0.001)"``-style name."""
        terms = "+".join(self.friction.terms) or "none"
        if "coulomb" in self.friction.terms:
            e = self.friction.eps
            terms += " (sign)" if e == 0 else f" (eps {e:g})"
        return f"{self.cutoff:g} Hz, {terms}"

    def to_dict(self) -> dict:
        return {
            "cutoff": self.cutoff,
            "friction": self.friction.to_dict(),
            "score": self.score,
            "sse_share": list(self.sse_share),
            "segment_scores": list(self.segment_scores),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Candidate:
        return cls(
            float(d["cutoff"]),
            FrictionModel.from_dict(d["friction"]),
            float(d["score"]),
            tuple(float(x) for x in d["sse_share"]),
            tuple(float(x) for x in d["segment_scores"]),
        )


@dataclasses.dataclass(frozen=True)
class Selection:
    """The defaults chosen by blocked cross-validation (:func:`select_defaults`).

    * ``cutoff`` (Hz), ``friction`` (:class:`dynid.FrictionModel`, its ``eps`` the Coulomb
      smoothing, ``0`` for ``sign``): the choice.
    * ``candidates``: every candidate with its score, in grid order; ``best``: the one of
      smallest score (the choice differs from it only by the one-standard-error rule on the
      friction terms, ``one_se``).
    * ``segments``: the ``(start, end)`` times (s) of the ``K`` contiguous held-out segments,
      ``gap`` (s) the samples dropped from the fit on each side of a held-out segment, ``trim``
      (s) the trim of the samples during the cross-validation, ``method`` the estimator scored.
    * ``preprocess_kwargs``: the other :func:`dynid.preprocess` options, as ``(name, value)``
      pairs; :meth:`preprocess` applies them with the chosen cutoff.
    """

    cutoff: float
    friction: FrictionModel
    candidates: tuple[Candidate, ...]
    segments: tuple[tuple[float, float], ...]
    gap: float
    trim: float
    method: str
    one_se: bool = True
    preprocess_kwargs: tuple[tuple[str, Any], ...] = ()

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    @property
    def best(self) -> Candidate:
        """The candidate of smallest cross-validated score."""
        return min(self.candidates, key=lambda c: c.score)

    @property
    def chosen(self) -> Candidate:
        """The chosen candidate (its scores)."""
        return next(
            c for c in self.candidates if c.cutoff == self.cutoff and c.friction == self.friction
        )

    @property
    def eps(self) -> float:
        """The chosen Coulomb smoothing (rad/s; ``0``: ``sign(qd)``)."""
        return self.friction.eps

    def preprocess(self, log: JointLog) -> Samples:
        """``dynid.preprocess(log)`` with the chosen cutoff and the selection's other options."""
        return preprocess(log, cutoff=self.cutoff, **dict(self.preprocess_kwargs))

    def summary(self, top: int | None = 10) -> str:
        """The choice and the candidates' scores (best first; ``top`` rows, ``None``: all)."""
        ranked = sorted(self.candidates, key=lambda c: c.score)
        lines = [
            f"blocked cross-validation ({self.n_segments} contiguous segments of "
            f"{self.segments[0][1] - self.segments[0][0]:.2f} s, gap {self.gap:.2f} s, "
            f"{self.method}): chose {self.chosen.label}, held-out relative RMS error "
            f"{100 * self.chosen.score:.3f} % (best {self.best.label}, "
            f"{100 * self.best.score:.3f} %)"
        ]
        for c in ranked if top is None else ranked[:top]:
            mark = "*" if c is self.chosen else " "
            lines.append(f" {mark} {c.label:40s} {100 * c.score:7.3f} %")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "cutoff": self.cutoff,
            "friction": self.friction.to_dict(),
            "candidates": [c.to_dict() for c in self.candidates],
            "segments": [list(s) for s in self.segments],
            "gap": self.gap,
            "trim": self.trim,
            "method": self.method,
            "one_se": self.one_se,
            "preprocess_kwargs": dict(self.preprocess_kwargs),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Selection:
        return cls(
            float(d["cutoff"]),
            FrictionModel.from_dict(d["friction"]),
            tuple(Candidate.from_dict(c) for c in d["candidates"]),
            tuple((float(a), float(b)) for a, b in d["segments"]),
            float(d["gap"]),
            float(d["trim"]),
            str(d["method"]),
            bool(d["one_se"]),
            tuple(sorted(d["preprocess_kwargs"].items())),
        )


def segment_masks(
    t: Float[np.ndarray, " T"], edges: Float[np.ndarray, " K1"], gap: float
) -> tuple[Int[np.ndarray, " T"], Bool[np.ndarray, "K T"]]:
    """The segment of every sample and the training rows of every fold.

    ``t (T,)`` sample times, ``edges (K + 1,)`` increasing segment boundaries (segment ``k`` is
    ``edges[k] <= t < edges[k + 1]``, the last one closed). Returns ``labels (T,)`` (``-1`` for a
    sample outside every segment) and ``train (K, T)`` booleans: fold ``k`` fits on the samples
    of the other segments farther than ``gap`` from segment ``k``."""
    t = np.asarray(t, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.float64)
    K = edges.shape[0] - 1
    labels = np.searchsorted(edges, t, side="right") - 1
    labels[t == edges[-1]] = K - 1
    labels[(t < edges[0]) | (t > edges[-1])] = -1
    lo, hi = edges[:-1, None] - gap, edges[1:, None] + gap
    near = (t[None, :] >= lo) & (t[None, :] <= hi)
    train = (labels[None, :] >= 0) & ~near
    return labels, train


def _cross(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Per joint ``j`` the products ``A_j^T B_j`` of rows ``A (T, n, p)``, ``B (T, n, q)``:
    ``(n, p, q)``."""
    return np.ascontiguousarray(A.transpose(1, 2, 0)) @ np.ascontiguousarray(B.transpose(1, 0, 2))


def _runs(labels: np.ndarray, train: np.ndarray) -> np.ndarray:
    """Start indices of the runs of consecutive samples with the same segment and the same
    membership in every fold's training set (each fold's sums are sums over whole runs)."""
    change = (labels[1:] != labels[:-1]) | np.any(train[:, 1:] != train[:, :-1], axis=0)
    return np.concatenate([[0], np.nonzero(change)[0] + 1])


def _solve_scaled(G: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.diag(G))
    d = np.where(d > 0, d, 1.0)
    return np.linalg.solve(G / d[:, None] / d[None, :], b / d) / d


def fold_estimate(
    G: Float[np.ndarray, "n P P"],
    b: Float[np.ndarray, "n P"],
    yy: Float[np.ndarray, " n"],
    n_samples: int,
    method: str,
) -> Float[np.ndarray, " P"]:
    """The estimate of :func:`robocal.lsq.least_squares` (``"ols"``) or of Gautier's two-step
    :func:`robocal.lsq.weighted_least_squares` (``"wls"``) from the per-joint normal equations of
    the fit's rows (:class:`robocal.lsq.NormalEquations`' algebra, joint by joint): OLS solves
    ``(sum_j G_j) beta = sum_j b_j``; the residual sum of joint ``j`` is
    ``yy_j - 2 beta.b_j + beta.G_j beta``, its noise ``sigma_j^2 = RSS_j / (T - P / n)``
    (``least_squares``' ``residual_std``), and WLS solves the same system with joint ``j``'s
    terms weighted by ``1 / sigma_j^2``. ``G (n, P, P)``, ``b (n, P)``, ``yy (n,)``,
    ``n_samples`` the ``T`` samples of the rows. Equal to the QR solutions to rounding for a
    well-conditioned regressor (squared condition number far below ``1 / eps``); the
    cross-validation's folds need only these ``P x P`` sums."""
    n, P = b.shape
    beta = _solve_scaled(G.sum(axis=0), b.sum(axis=0))
    if method == "ols":
        return beta
    rss = yy - 2.0 * (b @ beta) + np.einsum("p,jpq,q->j", beta, G, beta)
    sigma2 = np.maximum(rss, 0.0) / (n_samples - P / n)
    w2 = 1.0 / np.maximum(sigma2, np.finfo(np.float64).tiny)
    w2 = w2 / w2.max()  # the solution is scale-free; a noise-free joint's 1 / tiny overflows
    return _solve_scaled(np.einsum("j,jpq->pq", w2, G), w2 @ b)


#: the friction columns, compiled once per friction model for the padded sample count
friction_jit = jax.jit(friction_regressor, static_argnames=("model",))


def _as_tuple(x, kind=float):
    if isinstance(x, str | FrictionModel) or np.isscalar(x):
        return (x if kind is None else kind(x),)
    return tuple(v if kind is None else kind(v) for v in x)


def _friction_candidates(frictions, eps, offsets) -> list[FrictionModel]:
    out: list[FrictionModel] = []
    for spec in _as_tuple(frictions, None):
        if isinstance(spec, FrictionModel):
            models = [spec]
        else:
            base = friction_model(spec, offset=offsets)
            if "coulomb" in base.terms:
                models = [
                    friction_model(spec, eps=e, offset=offsets)
                    for e in _as_tuple(eps)
                    if not (e == 0 and "stribeck" in base.terms)
                ]
            else:
                models = [base._replace(eps=0.0)]
        out += [m for m in models if m not in out]
    if not out:
        raise ValueError("no friction candidates: pass frictions= and eps= with some values")
    return out


def select_defaults(
    robot: Robot,
    log: JointLog,
    *,
    method: str = "wls",
    cutoffs=CUTOFFS,
    frictions=FRICTIONS,
    eps=EPS,
    offsets: bool = True,
    n_segments: int = 5,
    gap: float | None = None,
    one_se: bool = True,
    base=None,
    **preprocess_kwargs,
) -> Selection:
    """Choose the cutoff, the Coulomb smoothing and the friction model of ``robot``'s
    identification from the raw identification ``log`` alone (module docstring).

    ``method``: the estimator to score (``"ols"``; ``"wls"`` and ``"physical"`` score WLS).
    ``cutoffs`` (Hz), ``frictions`` (names or :class:`dynid.FrictionModel`), ``eps`` (rad/s,
    ``0``: ``sign``): the grid, each a value or a sequence (a single value fixes that choice);
    cutoffs at or above a quarter of the log's rate are left out. ``offsets``: a torque offset
    per joint in every model. ``n_segments``: ``K`` contiguous held-out segments; ``gap`` (s):
    samples dropped from the fit on each side of the held-out one (default ``2 / min(cutoffs)``).
    ``one_se``: the one-standard-error rule on the friction terms. ``base``: a precomputed
    ``dynid.base_parameters(robot, include=("inertial", "armature"))``. Other keyword arguments
    go to :func:`dynid.preprocess` (e.g. ``torque_delay``, ``velocity``). Returns a
    :class:`Selection`; ``dynid.identify(robot, log)`` runs this and records it as
    ``Identification.selection``.
    """
    if not isinstance(log, JointLog):
        raise TypeError(f"select_defaults expects a raw dynid.JointLog, got {type(log).__name__}")
    if method not in ("ols", "wls", "physical"):
        raise ValueError(f"method must be 'ols', 'wls' or 'physical', got {method!r}")
    if not (isinstance(n_segments, int) and n_segments >= 2):
        raise ValueError(f"n_segments must be an integer >= 2, got {n_segments!r}")
    for k in ("cutoff", "trim", "filter_torque", "decimate"):
        if k in preprocess_kwargs:
            raise ValueError(
                f"{k}= is set by the cross-validation (cutoff: pass cutoffs=; trim, decimate "
                "and torque filtering follow the cutoff)"
            )
    t_log = np.asarray(log.t, dtype=np.float64)
    dt = np.diff(t_log)
    rate = preprocess_kwargs.get("rate") or float(np.round(1.0 / np.median(dt[dt > 0])))
    grid = sorted({float(c) for c in _as_tuple(cutoffs) if 0 < float(c) < rate / 4})
    if not grid:
        raise ValueError(f"no candidate cutoff below a quarter of the log's rate ({rate} Hz)")
    models = _friction_candidates(frictions, eps, offsets)
    trim = 1.0 / grid[0]
    gap = 2.0 / grid[0] if gap is None else float(gap)
    fit_method = "ols" if method == "ols" else "wls"
    setup_rb = identification_setup(robot, "none", offsets=False, base=base)

    prepared = []
    for c in grid:
        kw = dict(preprocess_kwargs, cutoff=c, trim=trim)
        s = preprocess(log, **kw)
        raw = preprocess(log, filter_torque=False, **kw)
        prepared.append((c, s, np.asarray(raw.tau, np.float64)))
    t_lo = min(float(s.t[0]) for _, s, _ in prepared)
    t_hi = max(float(s.t[-1]) for _, s, _ in prepared)
    edges = np.linspace(t_lo, t_hi, n_segments + 1)
    # one padded length for every cutoff: the regressor compiles once
    T_pad = padded_samples(max(len(s) for _, s, _ in prepared))

    candidates: list[Candidate] = []
    for c, s, tau_raw in prepared:
        labels, train = segment_masks(np.asarray(s.t), edges, gap)
        counts = np.bincount(labels[labels >= 0], minlength=n_segments)
        if np.any(train.sum(axis=1) == 0) or np.any(counts == 0):
            raise ValueError(
                f"the log ({log.duration:.2f} s) is too short for {n_segments} segments with a "
                f"{gap:.2f} s gap: lower n_segments or gap"
            )
        T = len(s)
        states = [np.asarray(x) for x in (s.q, s.qd, s.qdd)]
        states = [np.concatenate([x, np.repeat(x[-1:], T_pad - T, 0)]) for x in states]
        W_b = np.asarray(identification_regressor(setup_rb, *states), np.float64)[:T]
        qd_pad = states[1]
        tau_f = np.asarray(s.tau, np.float64)
        sst_k = np.array([np.sum(tau_raw[labels == k] ** 2) for k in range(n_segments)])
        sst = sst_k.sum()
        # per run of samples (a stretch inside one segment with one fold membership): the
        # per-joint normal equations of the rigid-body columns, shared by all friction models
        starts = _runs(labels, train)
        bounds = list(zip(starts, np.append(starts[1:], T), strict=True))
        in_fold = train[:, starts].astype(np.float64)  # (K, runs)
        n_fit = train.sum(axis=1)
        G_ww = np.stack([_cross(W_b[i:j], W_b[i:j]) for i, j in bounds])
        y = tau_f[..., None]
        b_w = np.stack([_cross(W_b[i:j], y[i:j])[..., 0] for i, j in bounds])
        yy = np.stack([np.sum(tau_f[i:j] ** 2, axis=0) for i, j in bounds])
        yy_k = in_fold @ yy
        for model in models:
            F = np.asarray(friction_jit(qd_pad, model, robot.transmission), np.float64)[:T]
            Phi = np.concatenate([W_b, F], axis=-1)
            G_pf = np.stack([_cross(Phi[i:j], F[i:j]) for i, j in bounds])  # (runs, n, P, k)
            b_f = np.stack([_cross(F[i:j], y[i:j])[..., 0] for i, j in bounds])
            Pw = W_b.shape[-1]
            top = np.concatenate([G_ww, G_pf[:, :, :Pw]], axis=-1)
            G = np.concatenate([top, G_pf.transpose(0, 1, 3, 2)], axis=-2)
            b = np.concatenate([b_w, b_f], axis=-1)
            G_k = np.tensordot(in_fold, G, axes=1)  # (K, n, P, P)
            b_k = np.tensordot(in_fold, b, axes=1)
            sse_k = np.empty(n_segments)
            for k in range(n_segments):
                beta = fold_estimate(G_k[k], b_k[k], yy_k[k], int(n_fit[k]), fit_method)
                held = labels == k
                sse_k[k] = np.sum((Phi[held] @ beta - tau_raw[held]) ** 2)
            candidates.append(
                Candidate(
                    c,
                    model,
                    float(np.sqrt(sse_k.sum() / sst)),
                    tuple(float(x) for x in sse_k / sst),
                    tuple(float(x) for x in np.sqrt(sse_k / sst_k)),
                )
            )
    chosen = _choose(candidates, one_se)
    return Selection(
        cutoff=chosen.cutoff,
        friction=chosen.friction,
        candidates=tuple(candidates),
        segments=tuple((float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)),
        gap=gap,
        trim=trim,
        method=fit_method,
        one_se=one_se,
        preprocess_kwargs=tuple(sorted(preprocess_kwargs.items())),
    )


#: friction terms in the order of the one-standard-error rule's simplicity
_TERM_RANK = {
    (): 0,
    ("viscous",): 1,
    ("viscous", "coulomb"): 2,
    ("viscous", "coulomb", "stribeck"): 3,
}


def _rank(model: FrictionModel) -> int:
    return _TERM_RANK.get(model.terms, len(model.terms))


def paired_standard_error(a: Candidate, b: Candidate) -> float:
    """Standard error of ``a.score**2 - b.score**2`` from the segments' paired shares
    (module docstring): ``sqrt(K / (K - 1) sum_k (d_k - mean(d))^2)``."""
    d = np.asarray(a.sse_share) - np.asarray(b.sse_share)
    K = d.shape[0]
    return float(np.sqrt(K / (K - 1) * np.sum((d - d.mean()) ** 2)))


def _choose(candidates: list[Candidate], one_se: bool) -> Candidate:
    best = min(candidates, key=lambda c: c.score)
    if not one_se:
        return best
    simpler = [
        c
        for c in candidates
        if c.cutoff == best.cutoff
        and _rank(c.friction) < _rank(best.friction)
        and c.score**2 - best.score**2 <= paired_standard_error(c, best)
    ]
    if not simpler:
        return best
    r = min(_rank(c.friction) for c in simpler)
    return min((c for c in simpler if _rank(c.friction) == r), key=lambda c: c.score)
