r"""Robust estimation: Huber / Cauchy losses on whitened residual blocks, and consensus sampling.

Robust losses
-------------
Each measurement contributes a 6-vector of whitened residuals ``r_k`` (``hecal.ml.losses``), so
``s_k = |r_k|^2 ~ chi^2_6`` for an inlier. A robust loss replaces ``s_k`` by ``rho(s_k)``:

* Huber:  ``rho(s) = s`` for ``s <= c^2``, else ``2 c sqrt(s) - c^2``
* Cauchy: ``rho(s) = c^2 log(1 + s / c^2)``

and is fed to the least-squares solver as the transformed residual ``sqrt(rho(s_k) / s_k) r_k``
(whose squared norm is ``rho(s_k)``), the square-root form of iteratively re-weighted least
squares (Triggs et al., "Bundle adjustment - a modern synthesis", 2000, sec. 3.3). The default
``c^2`` is the 95 % quantile of ``chi^2_6`` (12.59): inliers are almost untouched.

Consensus sampling
------------------
``consensus`` draws ``n_hypotheses`` minimal sets (3 poses for ``A X = Z B``, 3 motion pairs for
``A X = X B``), solves each with a closed form (``hecal.closed_form.axzb.solve`` /
``hecal.closed_form.axxb.solve``, vmapped
over hypotheses), scores every hypothesis by the truncated chi-square cost
``sum_k min(s_k, t)`` (MSAC, Torr & Zisserman 2000) with ``t`` a chi-square quantile of the noise
model's whitened residual, and returns the best hypothesis and its inlier mask. Minimal-set
hypotheses are noisier than the final estimate, so the scoring threshold is inflated by
``hypothesis_inflation``; the final inlier set is re-derived after refinement at the plain
quantile (see ``hecal.calibrate(problem, robust="ransac")``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from hecal.ml import losses
from hecal.ml.noise import NoiseModel

__all__ = [
    "ROBUST_LOSSES",
    "CHI2_6",
    "chi2_6_quantile",
    "robust_residuals",
    "irls_weights",
    "Consensus",
    "consensus",
]

ROBUST_LOSSES = ("huber", "cauchy")


def chi2_6_quantile(q: float) -> float:
    """Quantile of the chi-square distribution with 6 degrees of freedom (scipy, host side)."""
    from scipy.stats import chi2

    return float(chi2.ppf(q, 6))


CHI2_6 = {0.95: 12.591587243743977, 0.99: 16.811893829770927, 0.999: 22.457744484825323}


def _rho(s, kind: str, c2):
    if kind == "huber":
        c = jnp.sqrt(c2)
        return jnp.where(s <= c2, s, 2.0 * c * jnp.sqrt(jnp.maximum(s, c2)) - c2)
    if kind == "cauchy":
        return c2 * jnp.log1p(s / c2)
    raise ValueError(f"unknown robust loss {kind!r}; use one of {ROBUST_LOSSES}.")


def robust_residuals(r: Float[Array, "N 6"], kind: str, c2=CHI2_6[0.95]) -> Float[Array, "N 6"]:
    """Square-root robust transform ``sqrt(rho(s_k) / s_k) r_k`` of whitened residual blocks."""
    s = jnp.sum(r**2, axis=-1)
    tiny = jnp.finfo(r.dtype).tiny
    safe = jnp.where(s > tiny, s, 1.0)
    factor = jnp.where(s > tiny, jnp.sqrt(_rho(safe, kind, c2) / safe), 1.0)
    return r * factor[:, None]


def irls_weights(r: Float[Array, "N 6"], kind: str, c2=CHI2_6[0.95]) -> Float[Array, " N"]:
    """IRLS weights ``rho'(s_k)`` of each measurement (1 for an inlier under Huber)."""
    s = jnp.sum(r**2, axis=-1)
    return jax.vmap(jax.grad(lambda x: _rho(x, kind, c2)))(s)


class Consensus(NamedTuple):
    """Best hypothesis of consensus sampling (arrays only)."""

    X: Float[Array, "4 4"]
    Z: Float[Array, "4 4"] | None
    inliers: Bool[Array, " N"]
    num_inliers: Int[Array, ""]
    score: Float[Array, ""]


def _draw_subsets(key: PRNGKeyArray, n: int, n_hypotheses: int, size: int) -> Int[Array, "H k"]:
    """``n_hypotheses`` random subsets of ``size`` distinct indices out of ``n``."""
    keys = jax.random.split(key, n_hypotheses)
    return jax.vmap(lambda k: jax.random.permutation(k, n)[:size])(keys)


@partial(jax.jit, static_argnames=("absolute", "n_hypotheses", "method"))
def consensus(
    key: PRNGKeyArray,
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    noise: NoiseModel,
    absolute: bool,
    n_hypotheses: int = 128,
    method: str | None = None,
    threshold: float = CHI2_6[0.999],
    hypothesis_inflation: float = 25.0,
) -> Consensus:
    """MSAC over minimal pose sets, vmapped over hypotheses (pure JAX; ``absolute`` static).

    ``absolute=True``: ``A_k X = Z B_k`` on absolute poses (closed form
    ``hecal.closed_form.axzb.solve``);
    ``False``: ``A_k X = X B_k`` on motion pairs (``hecal.closed_form.axxb.solve``). The inlier
    mask uses ``s_k <= threshold`` at the best hypothesis; ``score`` is its truncated cost with the
    threshold inflated by ``hypothesis_inflation`` (minimal sets are noisy).
    """
    from hecal.closed_form import axxb, axzb  # the minimal-set solvers

    A = jnp.asarray(A)
    B = jnp.asarray(B)
    n = A.shape[0]
    idx = _draw_subsets(key, n, n_hypotheses, 3)
    t_score = threshold * hypothesis_inflation

    def hypothesis(ix):
        a, b = A[ix], B[ix]
        if absolute:
            X, Z = axzb.solve(a, b, method or "shah")
        else:
            X, Z = axxb.solve(a, b, method or "park"), None
        delta = jnp.zeros(6 if Z is None else 12, A.dtype)
        r = losses.whitened_residuals(delta, X, Z, A, B, noise).reshape(n, 6)
        s = jnp.sum(r**2, axis=-1)
        s = jnp.where(jnp.isfinite(s), s, jnp.inf)
        return X, Z, s

    Xs, Zs, s = jax.vmap(hypothesis)(idx)
    score = jnp.sum(jnp.minimum(s, t_score), axis=-1)
    best = jnp.argmin(score)
    inliers = s[best] <= t_score
    return Consensus(
        X=Xs[best],
        Z=None if Zs is None else Zs[best],
        inliers=inliers,
        num_inliers=jnp.sum(inliers),
        score=score[best],
    )


def check_kind(robust) -> None:
    if robust is not None and robust not in (*ROBUST_LOSSES, "ransac"):
        raise ValueError(
            f"robust={robust!r} is not supported; use None, 'huber', 'cauchy' or 'ransac'."
        )
