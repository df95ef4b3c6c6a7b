"""A high-order neural residual beside the rigid-body model (gray-box identification).

The joint torques are the rigid-body model of :mod:`dynid.identification.setup` plus a residual
that is linear in its weights,

    tau_j = Phi_j(q, qd, qdd) beta + r_j(q, qd) + e_j,    r_j(q, qd) = w_j^T z_j(q, qd),

where ``z_j`` are the high-order terms of Kosmatopoulos et al. ("High-order neural network
structures for identification of dynamical systems", IEEE Trans. Neural Networks 6(2), 1995):
products, of total degree ``1..order``, of fixed sigmoids of the state,

    z_k = prod_i S(x_i)^{d_i(k)},   S(x) = 1 / (1 + exp(-b (x - c))) - 1/2,

(the paper's ``S(x) = a / (1 + exp(-b x)) - g`` with ``a = 1``, ``g = 1/2``, here with a centre
``c``). The sigmoid parameters ``b, c`` are fixed before the fit (from the identification
samples' range: ``n_sigmoids`` centres at the quantiles of each input, slopes spreading them over
its 5-95 % range), so ``r`` is linear in ``w``. Inputs ``x``: the joint's own ``(q_j, qd_j)``
(``inputs="joint"``, the default: friction, cable and transmission effects are mostly local) or
the whole state ``(q, qd)`` (``inputs="state"``, the paper's fully coupled network). No constant
term: the friction offset is in ``Phi``.

**Joint fit.** Rows of joint ``j`` are whitened by ``1 / sigma_j`` (Gautier's WLS weights), the
residual columns standardised (unit RMS whitened), and ``theta = [beta, u]`` estimated by

    min_theta |y - Phi beta - Z u|^2 + lambda |u|^2,

the maximum a-posteriori estimate under a flat prior on ``beta`` and ``u ~ N(0, s^2 / lambda)``,
noise ``N(0, s^2)``. ``beta`` is not penalised, so the residual only takes what the rigid body
cannot explain: with ``P = Phi (Phi^T Phi)^-1 Phi^T``, ``u`` is the ridge fit of
``(I - P) y`` on ``(I - P) Z`` and ``beta = beta_rigid - Phi^+ Z u`` (the part of the residual the
rigid-body fit had absorbed is given back). The prior ``lambda`` is chosen on the identification
samples alone, by the marginal likelihood (``prior="evidence"``, MacKay 1992, restricted to the
complement of ``Phi``, ``s^2`` profiled out)

    -2 log p(y | lambda) = (M - P) log Q(lambda) + sum_i log(1 + d_i / lambda) + const,
    Q(lambda) = |y_perp|^2 - sum_i g_i^2 / (d_i + lambda),

(``d_i, v_i`` the eigenpairs of ``Z_perp^T Z_perp``, ``g = V^T Z_perp^T y``, ``M`` rows, ``P``
base parameters) or by generalised cross-validation (``prior="gcv"``, Golub, Heath & Wahba 1979),
``M RSS / (M - P - df)^2`` with ``df = sum d_i / (d_i + lambda)``. All of it comes from the
normal equations of the stacked ``[Phi, Z]`` (:func:`robocal.lsq.normal_equations`). Gautier's
second step follows: the per-joint noise is re-estimated from the joint fit's residuals and the
fit repeated with the new weights.

**Posterior.** ``theta ~ N(theta_hat, s^2 (A^T A + diag(0, lambda))^-1)`` (whitened ``A``), with
``s^2 = Q / (M - P)``. The predictive variance of a *measured* torque of joint ``j`` at a new
state is ``a^T C a + sigma_j^2`` (``a`` its row of ``[Phi, Z]``, ``sigma_j = s / w_j`` the noise).

**Guard.** The held-in improvement ``1 - RSS_joint / RSS_rigid`` and a blocked cross-validation
estimate of the held-out one (``n_folds`` contiguous blocks of samples; each is predicted from
the others, ``lambda`` re-chosen on those; sums of whitened squared errors, read off the blocks'
normal equations). Unless the held-out improvement exceeds ``min_improvement``, the residual does
not help: :func:`dynid.identify` warns (:class:`ResidualNotHelpfulWarning`), sets
``ResidualFit.helps = False`` and keeps the rigid-body estimate unchanged. Each held-out block
is predicted from states the other blocks visited: on data from about one period of a single
trajectory, a few long blocks each leave a stretch of the path unseen and the guard refuses a
residual that does help on the next period (Panda log, 5 blocks); shorter blocks (``n_folds`` of
a few tens, each still longer than the filter's memory) measure interpolation along the path.
Neither tells how the residual does off the identified path: a flexible function of the state
fitted on one path is unconstrained elsewhere.

**Online law.** :func:`online_step`, jit-compiled, consumes one sample: Kosmatopoulos's
Lyapunov-based law ``dW/dt = -gamma z e^T`` (with ``e`` the prediction error, ``V = |W - W*|^2 /
2 gamma``, ``dV/dt = -|e|^2 <= 0`` without modelling error) in discrete, normalised form with
the sigma-modification that keeps the weights bounded under modelling error (Ioannou & Kokotovic;
the paper's robust variant):

    u_j <- u_j - gamma e_j psi_j / (1 + gamma |psi|^2) - gamma sigma (u_j - u0_j),

``psi_j`` the standardised features, ``e_j`` the whitened a-priori error. Without modelling error
and noise, ``|u - u*|`` does not grow for ``0 < gamma``; the base parameters stay at the batch
estimate.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.optimize
from jaxtyping import Array, Float

from dynid.identification.setup import (
    IdentificationSetup,
    base_selection,
    check_sample_states,
    full_regressor_rows,
    identification_regressor,
)
from robocal.lsq import NormalEquations, normal_equations

__all__ = [
    "HighOrderResidual",
    "ResidualFit",
    "ResidualNotHelpfulWarning",
    "OnlineResidual",
    "online_residual",
    "online_step",
    "high_order_terms",
    "sigmoid_bank",
    "fit_residual",
    "warn_not_helpful",
]

_INPUTS = ("joint", "state")
_PRIORS = ("evidence", "gcv")
_MAX_WEIGHTS = 4000


class ResidualNotHelpfulWarning(UserWarning):
    """The residual does not lower the blocked cross-validation error: the rigid-body estimate is
    kept (``Identification.residual.helps`` is ``False``)."""


def high_order_terms(n_inputs: int, order: int) -> np.ndarray:
    """Index table ``(K, order)`` of the products of degree ``1..order`` of ``n_inputs`` sigmoids:
    row ``k`` lists the factors of term ``k``, ``n_inputs`` standing for the factor 1 (powers are
    repeated indices). ``K = C(n_inputs + order, order) - 1``."""
    rows = [
        c
        for c in itertools.combinations_with_replacement(range(n_inputs + 1), order)
        if any(i < n_inputs for i in c)
    ]
    return np.asarray(rows, dtype=np.int32).reshape(-1, order)


@dataclasses.dataclass(frozen=True)
class HighOrderResidual:
    """A high-order neural residual (module docstring), the configuration of the fit.

    * ``order``: the highest degree of the products of sigmoids (1: a sum of sigmoids).
    * ``n_sigmoids``: sigmoids per input (centres at its quantiles; the paper uses 1).
    * ``inputs``: ``"joint"`` (joint ``j``'s residual sees ``q_j, qd_j``) or ``"state"`` (all of
      ``q, qd``).
    * ``prior``: how ``lambda`` is chosen, ``"evidence"`` (marginal likelihood) or ``"gcv"``.
    * ``n_folds``: blocks of the cross-validation guard; ``min_improvement``: the fraction by
      which the held-out squared error must drop for the residual to be kept.
    * ``reweight``: re-estimate the per-joint noise from the joint fit (Gautier's second step).

    The object is the extension point of :func:`dynid.identify`'s ``residual=``: another residual
    model provides the same ``fit(setup, Phi, tau, q, qd, weights, reweight)`` returning a
    :class:`ResidualFit`-like result.
    """

    order: int = 2
    n_sigmoids: int = 4
    inputs: str = "joint"
    prior: str = "evidence"
    n_folds: int = 5
    min_improvement: float = 0.01
    reweight: bool = True

    def __post_init__(self):
        if not (isinstance(self.order, int) and 1 <= self.order <= 4):
            raise ValueError(f"order must be an integer in 1..4, got {self.order!r}")
        if not (isinstance(self.n_sigmoids, int) and self.n_sigmoids >= 1):
            raise ValueError(f"n_sigmoids must be a positive integer, got {self.n_sigmoids!r}")
        if self.inputs not in _INPUTS:
            raise ValueError(f"inputs must be one of {_INPUTS}, got {self.inputs!r}")
        if self.prior not in _PRIORS:
            raise ValueError(
                f"prior must be 'evidence' (marginal likelihood) or 'gcv', got {self.prior!r}"
            )
        if not (isinstance(self.n_folds, int) and self.n_folds >= 2):
            raise ValueError(f"n_folds must be an integer >= 2, got {self.n_folds!r}")

    def n_inputs(self, n_joints: int) -> int:
        """Sigmoids feeding each joint's products."""
        per = 2 * self.n_sigmoids
        return per if self.inputs == "joint" else per * n_joints

    def n_terms(self, n_joints: int) -> int:
        """High-order terms per joint, ``K``."""
        return math.comb(self.n_inputs(n_joints) + self.order, self.order) - 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> HighOrderResidual:
        return cls(**d)

    def fit(self, setup, Phi, tau, q, qd, weights, reweight=None) -> ResidualFit:
        """The joint fit of the rigid-body regressor ``Phi (T, n, P)`` (base columns of
        ``setup``) and the residual, on torques ``tau (T, n)`` at states ``q, qd``; ``weights``
        ``1 / sigma_j`` of the rigid-body WLS (ones for OLS); ``reweight`` overrides the
        configuration's."""
        return fit_residual(self, setup, Phi, tau, q, qd, weights, reweight)


# --------------------------------------------------------------------------------------------
# Features


def sigmoid_bank(model: HighOrderResidual, q, qd) -> tuple[np.ndarray, np.ndarray]:
    """Centres and slopes ``(2 n, n_sigmoids)`` of the sigmoids of the inputs ``[q, qd]`` from the
    identification states: centres at the quantiles ``(k + 1/2) / m`` of each input, slopes
    ``4 m / (x_95 - x_5)`` (the sigmoids overlap and bend within the data)."""
    x = np.concatenate([np.asarray(q, np.float64), np.asarray(qd, np.float64)], axis=1)
    m = model.n_sigmoids
    lo, hi = np.percentile(x, 5, axis=0), np.percentile(x, 95, axis=0)
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)  # an input that does not move: any slope
    centres = np.quantile(x, (np.arange(m) + 0.5) / m, axis=0).T
    slopes = np.repeat((4.0 * m / span)[:, None], m, axis=1)
    return centres, slopes


def _features(centres, slopes, terms, inputs: str, q, qd) -> Float[Array, "T n K"]:
    x = jnp.concatenate([q, qd], axis=-1)  # (T, 2n)
    s = jax.nn.sigmoid(slopes * (x[..., None] - centres)) - 0.5  # (T, 2n, m)
    n = q.shape[-1]
    T = x.shape[0]
    if inputs == "joint":
        s = jnp.stack([s[:, :n], s[:, n:]], axis=2).reshape(T, n, -1)  # (T, n, 2m)
    else:
        s = jnp.broadcast_to(s.reshape(T, 1, -1), (T, n, s.shape[1] * s.shape[2]))
    s1 = jnp.concatenate([s, jnp.ones_like(s[..., :1])], axis=-1)
    return jnp.prod(s1[..., jnp.asarray(terms)], axis=-1)


_features_jit = jax.jit(_features, static_argnames=("inputs",))


def _block_diagonal(Z: Float[Array, "T n K"]) -> Float[Array, "T n nK"]:
    """``out[t, j, k K + i] = Z[t, j, i]`` if ``k == j``: each joint's weights act on its row."""
    T, n, K = Z.shape
    eye = jnp.eye(n, dtype=Z.dtype)
    return (eye[None, :, :, None] * Z[:, :, None, :]).reshape(T, n, n * K)


# --------------------------------------------------------------------------------------------
# The fitted residual


class ResidualFit(eqx.Module):
    """A fitted residual and its Gaussian posterior jointly with the base parameters.

    * ``model``: the :class:`HighOrderResidual`; ``centres``, ``slopes`` ``(2 n, m)``: its fixed
      sigmoids; ``weights`` ``(n, K)``: ``r_j = z_j . weights[j]`` (N m per unit of term).
    * ``beta`` ``(P,)``: the base parameters of the joint fit; ``covariance`` ``(P + n K)^2``: the
      posterior covariance of ``[beta, weights.ravel()]``.
    * ``noise_std`` ``(n,)`` (N m): the noise per joint after the joint fit; ``joint_weights``
      the row weights of the final fit; ``column_scale`` ``(n, K)`` the standardisation of the
      terms (weights = ``column_scale * u``, ``u`` the whitened, standardised weights).
    * ``ridge``: ``lambda``; ``log_bayes_factor``: log evidence of the joint model minus that of
      the rigid body alone (same weights); ``gcv``: the GCV score at ``lambda``; ``dof``: the
      effective number of residual weights.
    * ``held_in_improvement``, ``cv_improvement``: ``1 - SSE_joint / SSE_rigid`` on the
      identification samples and over the blocked cross-validation's held-out blocks (whitened
      squared errors); ``helps``: ``cv_improvement > model.min_improvement``.
    * ``rigid_beta``: the rigid-body estimate with the final weights, for comparison.
    """

    model: HighOrderResidual = eqx.field(static=True)
    centres: Array
    slopes: Array
    column_scale: Array
    weights: Array
    beta: Array
    covariance: Array
    noise_std: Array
    joint_weights: Array
    rigid_beta: Array
    ridge: float = eqx.field(static=True)
    log_bayes_factor: float = eqx.field(static=True)
    gcv: float = eqx.field(static=True)
    dof: float = eqx.field(static=True)
    held_in_improvement: float = eqx.field(static=True)
    cv_improvement: float = eqx.field(static=True)
    helps: bool = eqx.field(static=True)

    @property
    def terms(self) -> np.ndarray:
        """The index table of the high-order terms (:func:`high_order_terms`)."""
        return high_order_terms(self.model.n_inputs(self.centres.shape[0] // 2), self.model.order)

    @property
    def base_covariance(self) -> Array:
        """Marginal posterior covariance of the base parameters (weights integrated out)."""
        P = self.beta.shape[0]
        return self.covariance[:P, :P]

    def features(self, q, qd) -> Float[Array, "T n K"]:
        """The high-order terms ``z_j(q, qd)`` of every joint at states ``(T, n)``."""
        q, qd = jnp.asarray(q), jnp.asarray(qd)
        dt = self.centres.dtype
        return _features_jit(
            self.centres, self.slopes, self.terms, self.model.inputs, q.astype(dt), qd.astype(dt)
        )

    def torque(self, q, qd) -> Float[Array, "T n"]:
        """The residual torque ``r(q, qd)`` (N m) at states ``(T, n)``."""
        return jnp.einsum("tjk,jk->tj", self.features(q, qd), self.weights)

    def predictive_variance(self, Phi, Z) -> Float[Array, "T n"]:
        """Variance of a measured torque: ``a^T C a + noise_std^2`` per sample and joint, ``a``
        the row ``[Phi_j, z_j in block j]`` (block structure used: no ``(P + n K)`` rows)."""
        return _predictive_variance(self.covariance, Phi, Z, self.noise_std)

    def to_dict(self) -> dict[str, Any]:
        f = lambda x: np.asarray(x, dtype=np.float64).tolist()  # noqa: E731
        return {
            "model": {"kind": "HighOrderResidual", **self.model.to_dict()},
            **{
                k: f(getattr(self, k))
                for k in (
                    "centres",
                    "slopes",
                    "column_scale",
                    "weights",
                    "beta",
                    "covariance",
                    "noise_std",
                    "joint_weights",
                    "rigid_beta",
                )  # fmt: skip
            },
            **{
                k: float(getattr(self, k))
                for k in (
                    "ridge",
                    "log_bayes_factor",
                    "gcv",
                    "dof",
                    "held_in_improvement",
                    "cv_improvement",
                )  # fmt: skip
            },
            "helps": bool(self.helps),
        }

    @classmethod
    def from_dict(cls, d: dict, dtype=jnp.float64) -> ResidualFit:
        m = dict(d["model"])
        kind = m.pop("kind", "HighOrderResidual")
        if kind != "HighOrderResidual":
            raise ValueError(f"unknown residual model {kind!r} in the JSON")
        a = lambda k: jnp.asarray(np.asarray(d[k], dtype=np.float64), dtype)  # noqa: E731
        return cls(
            model=HighOrderResidual.from_dict(m),
            centres=a("centres"),
            slopes=a("slopes"),
            column_scale=a("column_scale"),
            weights=a("weights"),
            beta=a("beta"),
            covariance=a("covariance"),
            noise_std=a("noise_std"),
            joint_weights=a("joint_weights"),
            rigid_beta=a("rigid_beta"),
            ridge=float(d["ridge"]),
            log_bayes_factor=float(d["log_bayes_factor"]),
            gcv=float(d["gcv"]),
            dof=float(d["dof"]),
            held_in_improvement=float(d["held_in_improvement"]),
            cv_improvement=float(d["cv_improvement"]),
            helps=bool(d["helps"]),
        )


@jax.jit
def _predictive_variance(C, Phi, Z, noise_std):
    T, n, P = Phi.shape
    K = Z.shape[-1]
    Cpp = C[:P, :P]
    Cpw = C[:P, P:].reshape(P, n, K)
    Cww = C[P:, P:].reshape(n, K, n, K)
    Cww_diag = jnp.einsum("jkjl->jkl", Cww)  # each joint's own block
    v = jnp.einsum("tjp,pq,tjq->tj", Phi, Cpp, Phi)
    v = v + 2.0 * jnp.einsum("tjp,pjk,tjk->tj", Phi, Cpw, Z)
    v = v + jnp.einsum("tjk,jkl,tjl->tj", Z, Cww_diag, Z)
    return v + noise_std**2


# --------------------------------------------------------------------------------------------
# The joint fit from normal equations


def _spd_solve(G, B):
    """``G^-1 B`` for a symmetric positive definite ``G``, Cholesky of the diagonally scaled
    ``G`` (its columns carry very different units)."""
    d = np.sqrt(np.maximum(np.diag(G), np.finfo(np.float64).tiny))
    c = scipy.linalg.cho_factor(G / np.outer(d, d))
    Bs = B / (d if B.ndim == 1 else d[:, None])
    X = scipy.linalg.cho_solve(c, Bs)
    return X / (d if B.ndim == 1 else d[:, None])


class _Reduced:
    """The residual's problem on the complement of the rigid-body columns (module docstring):
    eigenpairs of ``Z_perp^T Z_perp``, projections, and the criteria as functions of
    ``lambda``."""

    def __init__(self, ne: NormalEquations, P: int):
        G, b = np.asarray(ne.WtW, np.float64), np.asarray(ne.Wty, np.float64)
        G = 0.5 * (G + G.T)
        self.P, self.M = P, float(ne.n_rows)
        self.G, self.b, self.yty = G, b, float(ne.yty)
        Gpp, Gpw = G[:P, :P], G[:P, P:]
        X = _spd_solve(Gpp, np.concatenate([Gpw, b[:P, None]], axis=1))
        self.X, self.beta_rigid = X[:, :-1], X[:, -1]
        self.rss_rigid = max(self.yty - b[:P] @ self.beta_rigid, 0.0)
        Gs = G[P:, P:] - Gpw.T @ self.X
        bs = b[P:] - self.X.T @ b[:P]
        d, V = np.linalg.eigh(0.5 * (Gs + Gs.T))
        self.d = np.clip(d, 0.0, None)
        self.V, self.g = V, V.T @ bs
        self.dof_rest = self.M - P

    def q(self, lam):  # y_perp^T (I + Z Z^T / lambda)^-1 y_perp
        return max(self.rss_rigid - np.sum(self.g**2 / (self.d + lam)), 1e-300)

    def neg2_log_evidence(self, lam):
        return self.dof_rest * math.log(self.q(lam)) + np.sum(np.log1p(self.d / lam))

    def rss(self, lam):
        return max(self.rss_rigid - np.sum(self.g**2 * (self.d + 2 * lam) / (self.d + lam) ** 2), 0)

    def df(self, lam):
        return float(np.sum(self.d / (self.d + lam)))

    def gcv(self, lam):
        return self.M * self.rss(lam) / max(self.M - self.P - self.df(lam), 1.0) ** 2

    def choose(self, prior: str) -> float:
        crit = self.neg2_log_evidence if prior == "evidence" else self.gcv
        top = max(float(self.d.max()), 1e-300)
        grid = top * 10.0 ** np.linspace(-10, 6, 81)
        vals = [crit(lam) for lam in grid]
        k = int(np.argmin(vals))
        lo, hi = np.log(grid[max(k - 1, 0)]), np.log(grid[min(k + 1, len(grid) - 1)])
        if hi > lo:
            r = scipy.optimize.minimize_scalar(
                lambda t: crit(math.exp(t)), bounds=(lo, hi), method="bounded"
            )
            if r.fun <= vals[k]:
                return float(math.exp(r.x))
        return float(grid[k])

    def solve(self, lam):
        """``beta`` and ``u`` (whitened, standardised weights) of the regularised fit."""
        u = self.V @ (self.g / (self.d + lam))
        beta = self.beta_rigid - self.X @ u
        return beta, u


def _sse(ne: NormalEquations, theta) -> float:
    """Sum of squared (whitened) errors of ``theta`` on the rows of ``ne``."""
    G, b = np.asarray(ne.WtW), np.asarray(ne.Wty)
    return float(max(ne.yty - 2.0 * theta @ b + theta @ G @ theta, 0.0))


def _block_normal_equations(Phi, Zb, tau, w, n_folds):
    T = Phi.shape[0]
    edges = np.linspace(0, T, n_folds + 1).round().astype(int)
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        A = jnp.concatenate([Phi[a:b], Zb[a:b]], axis=-1)
        out.append(normal_equations(A, jnp.asarray(tau[a:b]), w))
    return out


def _sum(nes):
    return NormalEquations(*(sum(x) for x in zip(*nes, strict=True)))


def _minus(a: NormalEquations, b: NormalEquations) -> NormalEquations:
    return NormalEquations(*(x - y for x, y in zip(a, b, strict=True)))


def fit_residual(
    model: HighOrderResidual,
    setup: IdentificationSetup,
    Phi: Float[Array, "T n P"],
    tau: Float[Array, "T n"],
    q,
    qd,
    weights,
    reweight: bool | None = None,
) -> ResidualFit:
    """The joint fit of :class:`HighOrderResidual` (module docstring); see its ``fit``."""
    T, n, P = Phi.shape
    if Phi.shape[-1] != setup.n_base:
        raise ValueError(f"Phi has {Phi.shape[-1]} columns, the setup {setup.n_base} base ones")
    reweight = model.reweight if reweight is None else reweight
    if T < 2 * model.n_folds:
        raise ValueError(f"{T} samples are too few for {model.n_folds} cross-validation blocks")
    dtype = Phi.dtype
    q, qd = jnp.asarray(q, dtype), jnp.asarray(qd, dtype)
    centres, slopes = sigmoid_bank(model, q, qd)
    terms = high_order_terms(model.n_inputs(n), model.order)
    K = terms.shape[0]
    if n * K > _MAX_WEIGHTS:
        raise ValueError(
            f"{n} joints x {K} high-order terms = {n * K} residual weights exceed "
            f"{_MAX_WEIGHTS} (the joint fit's normal equations grow with their square): use a "
            "smaller residual (lower order, fewer sigmoids, inputs='joint')"
        )
    if T * n <= P + n * K:
        raise ValueError(
            f"{T * n} equations for {P} base parameters and {n * K} residual weights: use more "
            "samples or a smaller residual (lower order, fewer sigmoids, inputs='joint')"
        )
    Z = _features_jit(jnp.asarray(centres, dtype), jnp.asarray(slopes, dtype), terms,
                      model.inputs, q, qd)  # fmt: skip
    rms = np.sqrt(np.mean(np.asarray(Z, np.float64) ** 2, axis=0))  # (n, K)
    tau_np = np.asarray(tau, np.float64)
    w = np.asarray(weights, np.float64)

    def one_pass(w):
        # standardised whitened columns: the prior on u is the same for every term and joint
        scale = np.where(rms > 1e-12, 1.0 / (w[:, None] * np.maximum(rms, 1e-300)), 0.0)
        Zb = _block_diagonal(Z * jnp.asarray(scale, dtype))
        blocks = _block_normal_equations(Phi, Zb, tau_np, jnp.asarray(w, dtype), model.n_folds)
        total = _sum(blocks)
        red = _Reduced(total, P)
        lam = red.choose(model.prior)
        beta, u = red.solve(lam)
        return scale, Zb, blocks, total, red, lam, beta, u

    scale, Zb, blocks, total, red, lam, beta, u = one_pass(w)
    if reweight:
        r = tau_np - np.asarray(jnp.einsum("tjp,p->tj", Phi, beta) + Zb @ jnp.asarray(u))
        dof = P + red.df(lam)
        sig = np.sqrt(np.sum(r * r, axis=0) / max(T - dof / n, 1.0))
        w = 1.0 / np.maximum(sig, np.finfo(np.float64).tiny)
        scale, Zb, blocks, total, red, lam, beta, u = one_pass(w)

    # posterior: s^2 (A^T A + diag(0, lambda))^-1 in [beta, u]; s^2 = Q / (M - P)
    s2 = red.q(lam) / red.dof_rest
    H = red.G.copy()
    H[P:, P:] += lam * np.eye(n * K)
    C_u = s2 * _spd_solve(H, np.eye(P + n * K))
    J = np.concatenate([np.ones(P), scale.reshape(-1)])  # weights = scale * u
    C = J[:, None] * C_u * J[None, :]

    # guard: held-in and blocked cross-validated improvement (whitened squared errors)
    theta = np.concatenate([beta, u])
    rigid = np.concatenate([red.beta_rigid, np.zeros(n * K)])
    held_in = 1.0 - _sse(total, theta) / max(_sse(total, rigid), 1e-300)
    sse_joint = sse_rigid = 0.0
    for blk in blocks:
        fold = _Reduced(_minus(total, blk), P)
        b_f, u_f = fold.solve(fold.choose(model.prior))
        sse_joint += _sse(blk, np.concatenate([b_f, u_f]))
        sse_rigid += _sse(blk, np.concatenate([fold.beta_rigid, np.zeros(n * K)]))
    cv = 1.0 - sse_joint / max(sse_rigid, 1e-300)
    log_bf = -0.5 * (
        red.neg2_log_evidence(lam) - red.dof_rest * math.log(max(red.rss_rigid, 1e-300))
    )
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return ResidualFit(
        model=model,
        centres=a(centres),
        slopes=a(slopes),
        column_scale=a(scale),
        weights=a(scale * u.reshape(n, K)),
        beta=a(beta),
        covariance=a(0.5 * (C + C.T)),
        noise_std=a(math.sqrt(s2) / w),
        joint_weights=a(w),
        rigid_beta=a(red.beta_rigid),
        ridge=float(lam),
        log_bayes_factor=float(log_bf),
        gcv=float(red.gcv(lam)),
        dof=red.df(lam),
        held_in_improvement=float(held_in),
        cv_improvement=float(cv),
        helps=bool(cv > model.min_improvement),
    )


def warn_not_helpful(fit: ResidualFit) -> None:
    """Issue :class:`ResidualNotHelpfulWarning` for a fit whose residual does not help."""
    warnings.warn(
        ResidualNotHelpfulWarning(
            f"the residual lowers the squared error by {100 * fit.held_in_improvement:.2f} % on "
            f"the identification samples but by {100 * fit.cv_improvement:.2f} % on held-out "
            f"blocks ({fit.model.n_folds}-fold blocked cross-validation; needed: "
            f"{100 * fit.model.min_improvement:.2f} %): the rigid-body estimate is kept and "
            "predictions leave the residual out (identify without residual=, or try a smaller "
            "or different residual)"
        ),
        stacklevel=4,
    )


# --------------------------------------------------------------------------------------------
# The online law


class OnlineResidual(eqx.Module):
    """State of the online law (:func:`online_step`): the identification model, the base
    parameters (fixed), the residual's sigmoids and standardisation, the whitened standardised
    weights ``u`` ``(n, K)`` and their anchor ``u0``, the gain ``gamma`` and the leakage
    ``sigma`` (arrays, so that changing them does not recompile)."""

    setup: IdentificationSetup
    inputs: str = eqx.field(static=True)
    terms: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    beta: Array
    centres: Array
    slopes: Array
    column_scale: Array
    joint_weights: Array
    u: Array
    u0: Array
    gain: Array
    leakage: Array

    @property
    def weights(self) -> Array:
        """The residual weights in N m per unit of term (as :attr:`ResidualFit.weights`)."""
        return self.column_scale * self.u

    def predict(self, q, qd, qdd) -> Float[Array, "T n"]:
        """Torques of the current model at states ``(T, n)``."""
        q, qd, qdd = check_sample_states(self.setup.robot, q=q, qd=qd, qdd=qdd)
        Phi = identification_regressor(self.setup, q, qd, qdd)
        Z = _features_jit(self.centres, self.slopes, np.asarray(self.terms), self.inputs, q, qd)
        return jnp.einsum("tjp,p->tj", Phi, self.beta) + jnp.einsum("tjk,jk->tj", Z, self.weights)


def online_residual(est, gain: float = 0.5, leakage: float = 0.0, start: str = "zero"):
    """The initial state of the online law for an identification ``est`` made with
    ``residual=HighOrderResidual(...)``: its base parameters and sigmoids, the weights at zero
    (``start="zero"``) or at the batch estimate (``"estimate"``, also the leakage's anchor).
    ``gain``: ``gamma > 0`` (dimensionless: features standardised, errors whitened); ``leakage``
    ``sigma >= 0``."""
    fit = getattr(est, "residual", None)
    if fit is None:
        raise ValueError(
            "the identification has no residual: identify with "
            "residual=dynid.HighOrderResidual() first (its sigmoids set the online features)"
        )
    if not gain > 0 or not leakage >= 0:
        raise ValueError(f"need gain > 0 and leakage >= 0, got {gain}, {leakage}")
    if start not in ("zero", "estimate"):
        raise ValueError(f"start must be 'zero' or 'estimate', got {start!r}")
    dt = fit.centres.dtype
    scale = fit.column_scale
    u_est = jnp.where(scale != 0, fit.weights / jnp.where(scale != 0, scale, 1.0), 0.0)
    u = jnp.zeros_like(u_est) if start == "zero" else u_est
    return OnlineResidual(
        setup=est.setup,
        inputs=fit.model.inputs,
        terms=tuple(map(tuple, fit.terms.tolist())),
        beta=jnp.asarray(est.base_parameters, dt),
        centres=fit.centres,
        slopes=fit.slopes,
        column_scale=scale,
        joint_weights=jnp.asarray(est.joint_weights, dt),
        u=u,
        u0=u,
        gain=jnp.asarray(gain, dt),
        leakage=jnp.asarray(leakage, dt),
    )


@jax.jit
def online_step(state: OnlineResidual, q, qd, qdd, tau) -> tuple[OnlineResidual, Array]:
    """One step of the online law (module docstring) on one sample ``q, qd, qdd, tau`` ``(n,)``.
    Returns the new state and the a-priori prediction error ``tau_hat - tau`` (N m)."""
    s = state.setup
    Phi = full_regressor_rows(s.robot, q[None], qd[None], qdd[None], s.friction)
    Phi = Phi[0][:, jnp.asarray(base_selection(s))]
    Z = _features(state.centres, state.slopes, np.asarray(state.terms), state.inputs,
                  q[None], qd[None])[0]  # fmt: skip
    err = Phi @ state.beta + jnp.sum(Z * state.weights, axis=-1) - tau
    # standardised features psi = w_j z_j scale_j, whitened error w_j e_j
    psi = Z * state.column_scale * state.joint_weights[:, None]
    e = err * state.joint_weights
    g = state.gain
    u = state.u - g * e[:, None] * psi / (1.0 + g * jnp.sum(psi * psi))
    u = u - g * state.leakage * (state.u - state.u0)
    return eqx.tree_at(lambda t: t.u, state, u), err
