r"""Cramer-Rao bound and Laplace covariance on the tangent space of X (and Z).

Layout (the same for ``crlb``, ``laplace_covariance`` and ``hecal.Estimate.covariance``): the
covariance of ``delta`` in ``T_true = T_estimate @ exp(delta)``, 6x6 for X alone or 12x12 for
``(X, Z)``, X first, each 6-block in jaxlie order (translation, rotation).

Fisher information
------------------
Measurements ``A_k = A_k* exp(a_k)``, ``B_k = B_k* exp(b_k)`` with Gaussian ``a_k``, ``b_k``
(``hecal.ml.noise``). The constraint ``c_k(theta, a_k, b_k)`` (``log((Z B_k)^-1 A_k X)`` for
``A X = Z B``, ``log((A_k X)^-1 X B_k)`` for ``A X = X B``), linearised at the truth, is
``c_k ~ J_theta theta + J_a a_k + J_b b_k`` with every Jacobian taken by ``jax.jacfwd`` of the
measurement model itself (not of ``hecal.ml.losses``' closed-form adjoints). With the true poses
as nuisance parameters, the information on ``theta`` (Gauss-Helmert / Schur complement) is

    F = sum_k J_theta,k^T (J_a,k Sigma_A,k J_a,k^T + J_b,k Sigma_B,k J_b,k^T)^-1 J_theta,k,

and ``crlb = F^-1`` bounds the covariance of any unbiased estimator of ``theta`` (to first order in
the noise). Reference: e.g. Kay, *Fundamentals of Statistical Signal Processing I*, ch. 3;
for the hand-eye case, Strobl & Hirzinger 2006.

Time parameters
---------------
For a problem paired by a time model (``hecal.data.timing``) the pairs move with the time parameters
``phi``: ``A_k(phi + d) = A_k exp(G_A,k d)``, ``B_k(phi + d) = B_k exp(G_B,k d)`` with ``G`` the
body velocities times the derivatives of the paired instants
(``hecal.data.timing.TimeModel.rates``).
They enter the constraint as the perturbations ``a_k``, ``b_k`` do, so their columns of the
Jacobian are ``J_a,k G_A,k + J_b,k G_B,k`` and ``theta`` extends to ``(X, Z, phi)``: the bound on
the offset and drift, and their correlation with X and Z, in the same Fisher matrix.

Singular information
--------------------
Data that do not determine a direction (planar motion, pure translation, too few poses) give an
information matrix with a (numerically) zero eigenvalue. We never invert it silently: the
eigen-directions with ``lambda <= rtol * lambda_max`` are reported as unobservable, and the
covariance is the pseudo-inverse on the observable subspace plus ``+inf`` along each
unobservable direction (entries with a component along it are ``+-inf``; the diagonal is
``+inf``). ``rank`` and ``null_space`` come with it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float, Int

from hecal.ml.noise import NoiseModel
from robocal.lie import check_pose_pairs, check_poses

__all__ = [
    "Covariance",
    "covariance_from_information",
    "fisher_information",
    "information_factors",
    "crlb",
    "crlb_arrays",
    "laplace_covariance",
    "default_rtol",
]


class Covariance(NamedTuple):
    """A covariance with ``rank`` and unit ``null_space`` columns (zero-padded)."""

    covariance: Float[Array, "p p"]
    rank: Int[Array, ""]
    null_space: Float[Array, "p p"]
    identifiable: Bool[Array, ""]


# by name, so that robocal.programs can keep programs that return it (no pickle on disk)
jax.export.register_namedtuple_serialization(
    Covariance, serialized_name="hecal.ml.bound.Covariance"
)


def default_rtol(dtype, p: int) -> float:
    return float(100 * p * jnp.finfo(dtype).eps)


def covariance_from_information(H: Float[Array, "p p"], rtol: float | None = None) -> Covariance:
    """Invert an information matrix, with ``+inf`` variance along its null directions."""
    H = 0.5 * (H + H.T)
    p = H.shape[0]
    rtol = default_rtol(H.dtype, p) if rtol is None else rtol
    lam, V = jnp.linalg.eigh(H)
    lam_max = jnp.maximum(jnp.max(lam), jnp.finfo(H.dtype).tiny)
    null = lam <= rtol * lam_max
    inv = jnp.where(null, 0.0, 1.0 / jnp.where(null, 1.0, lam))
    cov = (V * inv) @ V.T
    Vn = V * null  # columns of V that are unobservable, others zeroed
    proj = Vn @ Vn.T
    # A component below this along a null direction is rounding, not coupling.
    touched = jnp.abs(proj) > 1e-6
    cov = jnp.where(touched, jnp.sign(proj) * jnp.inf, cov)
    rank = p - jnp.sum(null)
    # Sort so the null directions come first in null_space, padded with zero columns.
    order = jnp.argsort(~null, stable=True)
    return Covariance(
        covariance=cov,
        rank=rank,
        null_space=Vn[:, order],
        identifiable=rank == p,
    )


def _constraint(theta, a, b, X, Z, Ak, Bk):
    """Constraint of one measurement with right perturbations theta (of X, Z), a, b."""
    Xs = jaxlie.SE3.from_matrix(X) @ jaxlie.SE3.exp(theta[:6])
    As = jaxlie.SE3.from_matrix(Ak) @ jaxlie.SE3.exp(a)
    Bs = jaxlie.SE3.from_matrix(Bk) @ jaxlie.SE3.exp(b)
    if Z is None:
        return ((As @ Xs).inverse() @ (Xs @ Bs)).log()
    Zs = jaxlie.SE3.from_matrix(Z) @ jaxlie.SE3.exp(theta[6:12])
    return ((Zs @ Bs).inverse() @ (As @ Xs)).log()


def information_factors(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"] | None,
    noise: NoiseModel,
    rates=None,
) -> Float[Array, "N 6 p"]:
    """Whitened constraint Jacobians ``W_k = L_k^-1 J_theta,k`` of each measurement, with
    ``S_k = L_k L_k^T``, so that measurement ``k`` adds the rank-6 term ``W_k^T W_k`` to the
    Fisher information (pure JAX; A, B the true poses). See the module docstring; ``rates``
    ``(G_A, G_B)``, ``(N, 6, q)`` each, appends the ``q`` time parameters' columns."""
    p = 6 if Z is None else 12
    n = A.shape[0]
    dtype = A.dtype
    SA, SB = noise.covariances(n, dtype)
    zeros6 = jnp.zeros(6, dtype)
    zt = jnp.zeros(p, dtype)

    def one(Ak, Bk, SAk, SBk, GAk, GBk):
        f = lambda t, a, b: _constraint(t, a, b, X, Z, Ak, Bk)  # noqa: E731
        Jt, Ja, Jb = jax.jacfwd(f, argnums=(0, 1, 2))(zt, zeros6, zeros6)
        if GAk is not None:
            Jt = jnp.concatenate([Jt, Ja @ GAk + Jb @ GBk], -1)
        S = Ja @ SAk @ Ja.T + Jb @ SBk @ Jb.T
        L = jnp.linalg.cholesky(S)
        return jax.scipy.linalg.solve_triangular(L, Jt, lower=True)

    GA, GB = (None, None) if rates is None else rates
    return jax.vmap(one)(A, B, SA, SB, GA, GB)


def fisher_information(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"] | None,
    noise: NoiseModel,
    rates=None,
) -> Float[Array, "p p"]:
    """Fisher information of ``theta`` (pure JAX; A, B the true poses; ``rates`` as in
    :func:`information_factors`). See the module docstring."""
    W = information_factors(A, B, X, Z, noise, rates)
    return jnp.einsum("nki,nkj->ij", W, W)


def crlb_arrays(A, B, X, Z, noise, rtol=None, rates=None) -> Covariance:
    """Pure-array CRLB (jit / vmap friendly): inverse Fisher information with null handling."""
    return covariance_from_information(fisher_information(A, B, X, Z, noise, rates), rtol)


_crlb_jit = jax.jit(crlb_arrays, static_argnames=("rtol",))


def crlb(
    A, B, X, Z=None, noise: NoiseModel | None = None, timing=None, setup: str | None = None
) -> Float[Array, "p p"]:
    """Cramer-Rao bound on the tangent perturbation of X (6x6) or (X, Z) (12x12), checked.

    ``A``, ``B``: the true (noise-free) poses, shape ``(N, 4, 4)``; motion pairs when ``Z`` is
    None (``A_k X = X B_k``), absolute poses otherwise (``A_k X = Z B_k``). ``noise``: the
    ``NoiseModel`` of the measurements; it must be specified (not all zero). ``timing``, with the
    problem's ``setup``: a time model (``hecal.data.timing.TimeModel``) at its ``start``, for the
    joint bound of ``(X, Z, time_offset [s], clock_drift)``, 13x13 or 14x14.

    Returns the bound in the layout of ``Estimate.covariance``, with ``+inf`` along directions the
    data do not determine (see the module docstring); use ``crlb_arrays`` for rank and null space.
    ``hecal.crlb`` takes a ``hecal.Problem`` instead (:mod:`hecal.uncertainty`).
    """
    if noise is None:
        raise ValueError("crlb needs the noise model: pass noise=hecal.NoiseModel(...).")
    A, B = check_pose_pairs(A, B, min_count=1)
    if A.ndim != 3:
        raise ValueError(f"crlb takes one problem, A of shape (N, 4, 4); got {A.shape}.")
    X = check_poses(X, "X")
    Z = None if Z is None else check_poses(Z, "Z")
    noise.check(A.shape[0])
    if bool(noise.is_unspecified):
        raise ValueError(
            "crlb: the noise model is all zero, so the bound is zero / undefined. Give the "
            "standard deviations (rad, m) of the robot and tracker poses."
        )
    if timing is None:
        return _crlb_jit(A, B, X, Z, noise).covariance
    # on phi = (tau, delta D), whose entries share one scale (hecal.data.timing), then in (s, 1)
    rates = timing.rates(setup, timing.params(*timing.start))
    return timing.covariance_in_seconds(_crlb_jit(A, B, X, Z, noise, rates=rates).covariance)


def laplace_covariance(J: Float[Array, "M p"], sigma2=1.0, rtol=None) -> Covariance:
    """Laplace (Gauss-Newton) covariance ``sigma2 (J^T J)^-1`` of whitened residual Jacobian J."""
    c = covariance_from_information(J.T @ J, rtol)
    # Scale the finite part only: inf * 0 (a perfect fit with unknown noise) must stay inf.
    cov = jnp.where(jnp.isinf(c.covariance), c.covariance, c.covariance * sigma2)
    return c._replace(covariance=cov)
