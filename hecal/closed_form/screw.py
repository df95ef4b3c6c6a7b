r"""Hand-eye calibration on the screw axes of the motions (Chen 1991; Fassi & Legnani 2005).

Every rigid motion is a *screw*: a rotation by ``theta`` about a line in space, the screw axis,
and a translation ``d`` along it (Chasles). In Plücker coordinates the axis is
``(u, m)``, ``|u| = 1``, ``m = p x u`` for any point ``p`` of it (m). The SE(3) logarithm of the
motion (``robocal.se3.log``, jaxlie order) is the same screw scaled by its angle,

    xi = (rho, omega) = (theta m + d u,  theta u),     d = u . rho,   pitch h = d / theta,

and ``A_ij X = X B_ij`` says that ``A_ij`` and ``B_ij`` are the *same* screw seen from two frames
(Chen 1991): the same angle and the same ``d`` (two invariants that do not involve ``X``), and
``X`` carries the axis of ``B_ij`` onto that of ``A_ij``,

    u_A = R_X u_B,      m_A = R_X m_B + t_X x u_A,      i.e.   xi_A = Ad_X xi_B,

the adjoint action on lines (``robocal.se3.adjoint``). ``X`` is the rigid transform that registers
the two sets of lines.

**Weights.** With a right perturbation ``T exp(delta)``, ``delta ~ N(0, Sigma)``, of a motion
(``hecal.ml.noise``), ``xi`` has the first-order covariance ``J Sigma J^T`` with
``J = d log(T exp(delta)) / d delta`` at ``delta = 0`` (the inverse right Jacobian of SE(3),
obtained here by forward differentiation of ``robocal.se3.log``). It stays finite for every angle:
registering twists registers the lines with weights ``theta^2 / sigma^2``, so a motion's axis
loses its weight as its angle shrinks, smoothly, instead of its covariance blowing up as
``1 / theta^2`` (the axis of a 2 deg motion is worth a hundredth of that of a 20 deg one, which
the classic closed forms ignore). :func:`decompose` returns both views (the screw and its
covariance, and the axis' information ``theta^2 (P Sigma_omega P)^+``).

**Solver** (``method="screw"``, :func:`solve`), a fixed sequence of linear solves, no loop:

1. a sign-free first rotation, the top eigenvector of ``sym(sum_k R_A (x) R_B)`` (9x9; the rows
   of Andreff's rotation system) projected on SO(3), only to put both logarithms of a motion of
   nearly 180 deg on the same branch (the twist of the other branch is
   ``((1 - 2 pi / theta) omega``, same line reversed));
2. ``R_X`` from the axis directions: the weighted orthogonal Procrustes problem
   ``max sum_k w_k omega_A . R omega_B``, ``w_k = 3 / tr(Sigma_omega_A + Sigma_omega_B)``
   (Davenport's q-method, a 4x4 eigenproblem);
3. ``t_X`` from the moments: ``rho_A - R_X rho_B = -[a_k]_x t_X``, ``a_k = (omega_A +
   R_X omega_B) / 2``, weighted least squares with the inverse covariance of the left side
   (3x3 normal equations);
4. ``steps`` (default 1) Gauss-Newton corrections of the full line registration
   ``min sum_k r_k^T C_k^-1 r_k``, ``r_k = xi_A - Ad_X xi_B``,
   ``C_k = Sigma_xi_A + Ad_X Sigma_xi_B Ad_X^T`` (6x6 normal equations). The moments of small
   motions are long (``|m| ~ |t| / theta``) and their directions turn with ``R_X``: this step
   is what lets the translations of the motions inform the rotation of ``X``, the information
   every classic closed form (estimate ``R_X`` first, then ``t_X``) discards, and which
   dominates the Cramér-Rao bound at small rotations. From the consistent estimate of steps
   2-3, one such step has the first-order efficiency of the minimiser of the weighted
   registration (Le Cam's one-step estimator); it is a fixed linear solve, not an iteration to
   convergence.

**Pairs of poses** (:func:`solve_axzb`, and ``hecal.calibrate`` on absolute poses): every pair
``i < j``. In the linearised model ``y_i = F x_i + c + e_i`` with the nuisance ``c`` (here ``Z``),
least squares on all pairwise differences is least squares after centring
(``sum_{i<j} (a_i - a_j)(b_i - b_j)^T = n sum_i (a_i - abar)(b_i - bbar)^T``), i.e. the
estimator with ``Z`` profiled out, which weights every pose alike; consecutive motions and a
star ``(0, k)`` do not (the star puts pose 0's noise into every motion). The motions of all
pairs share poses; their weights treat them as independent (the overcount is the same for every
pose, ``n - 1``, and does not move the estimate). ``Z`` is then the chordal mean of
``A_i X B_i^-1`` (rotation) and the mean of their translations. Above ``MAX_ALL_PAIRS`` poses,
consecutive pairs keep the cost linear.

**Consistency of the data** (``hecal.screw_consistency``, in :mod:`hecal.checks.consistency`):
the angle and ``d`` of ``A_ij`` and ``B_ij`` must agree whatever ``X`` is. Their differences
against the first-order spread predicted by the noise model flag outliers, mis-paired samples
and timing offsets before any solver runs ("pose 14: the robot turned 4.1 deg, the tracker saw
1.2 deg").

How this differs from the classic closed forms (``hecal.closed_form.axxb``, OpenCV): Chen's and
Fassi & Legnani's screw-axis derivations are unweighted and, like Tsai, Park or Daniilidis, fit
``R_X`` to the rotations alone; here every line carries its inverse covariance from the noise
model, and the last step registers directions and moments jointly.

References: H. H. Chen, "A screw motion approach to uniqueness analysis of head-eye geometry",
CVPR 1991. I. Fassi, G. Legnani, "Hand to sensor calibration: a geometrical interpretation of the
matrix equation AX = XB", J. Robotic Systems 22(9), 2005. L. Le Cam, "On the asymptotic theory
of estimation and testing hypotheses", Proc. 3rd Berkeley Symp., 1956 (one-step estimators).

Pure JAX: :func:`solve` and :func:`solve_axzb` take one problem (``(N, 4, 4)`` stacks), are jit-
and vmap-friendly and validate nothing; :func:`solve_poses` chooses between them. Nothing here
knows a ``hecal.Problem``: the stages unpack it.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from hecal.data.pairs import pair_indices
from robocal import se3
from robocal.quat import det3, project_so3, skew, spd_solve

__all__ = [
    "METHOD",
    "METHOD_AXZB",
    "MAX_ALL_PAIRS",
    "Screw",
    "twist_jacobian",
    "decompose",
    "pair_motions",
    "solve",
    "solve_axzb",
    "solve_poses",
    "motions",
]

#: the name of the AX = XB solver in ``hecal.batch.AXXB_METHODS``
METHOD = "screw"
#: the name of the AX = ZB form (all pairs of poses, then Z) in ``hecal.batch.AXZB_METHODS``
METHOD_AXZB = "screw_axzb"
#: above this many absolute poses, consecutive pairs instead of all pairs (cost linear in N)
MAX_ALL_PAIRS = 64


# --------------------------------------------------------------------------------------------
# Screw decomposition and its first-order covariance
# --------------------------------------------------------------------------------------------


def _offset(dtype) -> Float[Array, "6"]:
    # log's skew-part norm has an infinite derivative at exactly 0 and 180 deg; the Jacobian is
    # taken a rounding-level rotation away (sqrt(eps), a generic direction), which changes the
    # weights by that relative amount and nothing else.
    eps = float(np.sqrt(np.finfo(np.dtype(dtype)).eps))
    return jnp.asarray([0.0, 0.0, 0.0, 0.36 * eps, 0.48 * eps, 0.8 * eps], dtype)


def _log_of_perturbed(T: Float[Array, "4 4"], delta: Float[Array, "6"]) -> Float[Array, "6"]:
    return se3.log_rt(*se3.compose(*se3.split(T), *se3.exp_rt(delta)))


def twist_jacobian(T: Float[Array, "*batch 4 4"]) -> Float[Array, "*batch 6 6"]:
    """``d log(T exp(delta)) / d delta`` at ``delta = 0`` (jaxlie order): the first-order map from
    a right perturbation of ``T`` to its twist (SE(3)'s inverse right Jacobian), by forward
    differentiation of ``robocal.se3.log``. Any batch shape."""
    shape = T.shape[:-2]
    Tf = T.reshape((-1, 4, 4))
    d0 = _offset(T.dtype)
    J = jax.vmap(lambda t: jax.jacfwd(_log_of_perturbed, argnums=1)(t, d0))(Tf)
    return J.reshape(shape + (6, 6))


class Screw(NamedTuple):
    """Screw decomposition of motions (shapes for a stack of ``K``), SI units.

    Attributes:
        angle: ``(K,)`` rotation angle ``theta`` in ``[0, pi]`` (rad).
        displacement: ``(K,)`` translation ``d`` along the axis (m), ``d = u . t``.
        pitch: ``(K,)`` ``d / theta`` (m/rad; ``inf`` for a pure translation).
        direction: ``(K, 3)`` unit axis direction ``u`` (any unit vector when ``theta = 0``).
        moment: ``(K, 3)`` Plücker moment ``m = p x u`` of the axis (m).
        twist: ``(K, 6)`` ``xi = log T = (theta m + d u, theta u)`` (jaxlie order: m, rad).
        twist_covariance: ``(K, 6, 6)`` first-order covariance of ``xi`` (finite at any angle).
        invariant_covariance: ``(K, 2, 2)`` first-order covariance of ``(angle, displacement)``
            (rad, m): ``d theta = u . d omega``, ``d d = u . d rho + m . d omega``.
        axis_information: ``(K, 3, 3)`` information on ``u``, ``theta^2 (P Sigma_omega P)^+``
            with ``P = I - u u^T`` (rad^-2): goes to zero with the angle.
    """

    angle: Float[Array, " K"]
    displacement: Float[Array, " K"]
    pitch: Float[Array, " K"]
    direction: Float[Array, "K 3"]
    moment: Float[Array, "K 3"]
    twist: Float[Array, "K 6"]
    twist_covariance: Float[Array, "K 6 6"]
    invariant_covariance: Float[Array, "K 2 2"]
    axis_information: Float[Array, "K 3 3"]


def _screw_parts(xi):
    rho, w = xi[..., :3], xi[..., 3:]
    theta = jnp.sqrt(jnp.sum(w * w, -1))
    pos = theta > 0
    th = jnp.where(pos, theta, 1.0)
    u = jnp.where(pos[..., None], w / th[..., None], jnp.array([0.0, 0.0, 1.0], xi.dtype))
    d = jnp.sum(u * rho, -1)
    m = jnp.where(pos[..., None], (rho - d[..., None] * u) / th[..., None], 0.0)
    return theta, d, u, m


def decompose(T: Float[Array, "K 4 4"], cov: Float[Array, "K 6 6"] | None = None) -> Screw:
    """Screw decomposition of the motions ``T`` with first-order covariances (module docstring).

    ``T``: ``(K, 4, 4)`` motions.
    ``cov``: ``(K, 6, 6)`` or ``(6, 6)`` covariance of the right perturbation of each motion
    (jaxlie order: m, rad); ``None``: the identity (rad and m alike).
    """
    K = T.shape[0]
    dt = T.dtype
    cov = jnp.broadcast_to(jnp.eye(6, dtype=dt) if cov is None else jnp.asarray(cov, dt), (K, 6, 6))
    xi = se3.log(T)
    J = twist_jacobian(T)
    S = J @ cov @ jnp.swapaxes(J, -1, -2)
    theta, d, u, m = _screw_parts(xi)
    G = jnp.concatenate(
        [
            jnp.concatenate([jnp.zeros_like(u), u], -1)[:, None, :],
            jnp.concatenate([u, m], -1)[:, None, :],
        ],
        axis=1,
    )  # (K, 2, 6)
    inv_cov = G @ S @ jnp.swapaxes(G, -1, -2)
    P = jnp.eye(3, dtype=dt) - u[:, :, None] * u[:, None, :]
    uu = u[:, :, None] * u[:, None, :]
    Sw = P @ S[:, 3:, 3:] @ P + uu
    info = (theta**2)[:, None, None] * (jnp.linalg.inv(Sw) - uu)
    pitch = jnp.where(theta > 0, d / jnp.where(theta > 0, theta, 1.0), jnp.inf)
    return Screw(theta, d, pitch, u, m, xi, S, inv_cov, info)


# --------------------------------------------------------------------------------------------
# Pairs of poses
# --------------------------------------------------------------------------------------------


def pair_motions(
    T: Float[Array, "N 4 4"],
    cov: Float[Array, "N 6 6"],
    i: Int[Array, " K"],
    j: Int[Array, " K"],
) -> tuple[Float[Array, "K 4 4"], Float[Array, "K 6 6"]]:
    """Motions ``T_ij = T_i^-1 T_j`` and the covariance of their right perturbation.

    ``(T_i exp(a_i))^-1 T_j exp(a_j) = T_ij exp(-Ad_{T_ij^-1} a_i) exp(a_j)``, so to first order
    ``Sigma_ij = Ad_{T_ij^-1} Sigma_i Ad_{T_ij^-1}^T + Sigma_j`` (``cov`` of shape ``(N, 6, 6)``).
    """
    Ri, ti = se3.split(T[i])
    Rj, tj = se3.split(T[j])
    Tij = se3.pose(*se3.compose(*se3.inverse_rt(Ri, ti), Rj, tj))
    Ad = se3.adjoint(se3.inverse(Tij))
    # broadcast sums, not batched matmuls (which run one tiny item at a time on CPU)
    S = se3.mm(se3.mm(Ad, cov[i]), jnp.swapaxes(Ad, -1, -2)) + cov[j]
    return Tij, 0.5 * (S + jnp.swapaxes(S, -1, -2))


# --------------------------------------------------------------------------------------------
# The registration
# --------------------------------------------------------------------------------------------


def _anchor(RA, RB):
    """Sign-free first ``R_X``: top eigenvector of ``sym(sum R_A (x) R_B)`` (row-major vec:
    ``(R_A (x) R_B) vec(M) = vec(R_A M R_B^T)``, whose fixed point is ``R_X``)."""
    S = jnp.einsum("kij,kab->iajb", RA, RB).reshape(9, 9)
    _, V = jnp.linalg.eigh(0.5 * (S + S.T))
    M = V[:, -1].reshape(3, 3)
    return project_so3(M * jnp.where(det3(M) < 0, -1.0, 1.0).astype(M.dtype))


def _other_branch(xi, flip):
    """The twist of the same motion on the other branch of the logarithm where ``flip``:
    ``theta' = theta - 2 pi`` about the same line, ``omega' = s omega``, ``rho' = d u + s theta m``
    with ``s = 1 - 2 pi / theta``."""
    theta, d, u, _ = _screw_parts(xi)
    s = 1.0 - 2.0 * jnp.pi / jnp.where(theta > 0, theta, 1.0)
    rho, w = xi[..., :3], xi[..., 3:]
    par = d[..., None] * u
    flipped = jnp.concatenate([par + s[..., None] * (rho - par), s[..., None] * w], -1)
    return jnp.where(flip[..., None], flipped, xi)


def _twists(T, cov, flip):
    """Twists (on the branch ``flip`` says) and their first-order covariances."""
    d0 = _offset(T.dtype)

    def one(t, c, f):
        g = lambda delta: _other_branch(_log_of_perturbed(t, delta), f)  # noqa: E731
        J = jax.jacfwd(g)(d0)
        xi = _other_branch(se3.log(t), f)
        return xi, se3.mm(se3.mm(J, c), J.T)

    return jax.vmap(one)(T, cov, flip)


def _chol_inv(C):
    L = jnp.linalg.cholesky(C)
    eye = jnp.broadcast_to(jnp.eye(C.shape[-1], dtype=C.dtype), C.shape)
    Li = jax.scipy.linalg.solve_triangular(L, eye, lower=True)
    return jnp.swapaxes(Li, -1, -2) @ Li


def _residual(xiA, xiB, X, delta):
    Xd = se3.pose(*se3.compose(*se3.split(X), *se3.exp_rt(delta)))
    return xiA - jnp.einsum("ij,kj->ki", se3.adjoint(Xd), xiB)


def _gauss_newton(xiA, SA, xiB, SB, X):
    """One Gauss-Newton step of ``min sum r_k^T C_k^-1 r_k`` about ``X`` (``X exp(delta)``)."""
    Ad = se3.adjoint(X)
    C = SA + Ad @ SB @ Ad.T
    W = _chol_inv(C)
    z = jnp.zeros(6, X.dtype)
    r = _residual(xiA, xiB, X, z)
    # r(delta) is r(0) + J delta to first order; J per motion by forward differentiation
    J = jax.jacfwd(lambda d: _residual(xiA, xiB, X, d))(z)  # (K, 6, 6)
    H = jnp.einsum("kai,kab,kbj->ij", J, W, J)
    g = jnp.einsum("kai,kab,kb->i", J, W, r)
    delta = -spd_solve(0.5 * (H + H.T), g)
    return se3.pose(*se3.compose(*se3.split(X), *se3.exp_rt(delta)))


@partial(jax.jit, static_argnames="steps")
def solve(
    A: Float[Array, "K 4 4"],
    B: Float[Array, "K 4 4"],
    cov_A: Float[Array, "K 6 6"] | None = None,
    cov_B: Float[Array, "K 6 6"] | None = None,
    steps: int = 1,
) -> Float[Array, "4 4"]:
    """``X`` of ``A_k X = X B_k`` by the weighted registration of the motions' screw axes.

    ``A``, ``B``: ``(K, 4, 4)`` motions, ``K >= 2`` about non-parallel axes (not checked).
    ``cov_A``, ``cov_B``: ``(K, 6, 6)`` or ``(6, 6)`` covariances of the right perturbations of the
    motions (jaxlie order, m and rad); ``None``: the identity (unknown noise, rad and m
    weighted alike, the convention of ``hecal.NoiseModel()``).
    ``steps``: Gauss-Newton corrections of the joint registration (static; 0 gives steps 1-3
    of the module docstring alone).

    Pure JAX, no validation, a fixed number of linear solves (jit / vmap friendly).
    """
    K = A.shape[0]
    dt = A.dtype
    eye6 = jnp.eye(6, dtype=dt)
    cA = jnp.broadcast_to(eye6 if cov_A is None else jnp.asarray(cov_A, dt), (K, 6, 6))
    cB = jnp.broadcast_to(eye6 if cov_B is None else jnp.asarray(cov_B, dt), (K, 6, 6))
    RA, RB = A[:, :3, :3], B[:, :3, :3]
    R0 = _anchor(RA, RB)
    xiA0, xiB0 = se3.log(A), se3.log(B)
    thB = jnp.sqrt(jnp.sum(xiB0[:, 3:] ** 2, -1))
    dot = jnp.einsum("ki,ij,kj->k", xiA0[:, 3:], R0, xiB0[:, 3:])
    flip = (dot < 0) & (thB > 0.5 * jnp.pi)
    xiA, SA = _twists(A, cA, jnp.zeros(K, bool))
    xiB, SB = _twists(B, cB, flip)
    wA, wB = xiA[:, 3:], xiB[:, 3:]
    # 2. rotation from the axis directions (weighted orthogonal Procrustes)
    w = 3.0 / (
        jnp.trace(SA[:, 3:, 3:], axis1=-2, axis2=-1) + jnp.trace(SB[:, 3:, 3:], axis1=-2, axis2=-1)
    )
    R = project_so3(jnp.einsum("k,ki,kj->ij", w, wA, wB))
    # 3. translation from the moments: rho_A - R rho_B = t x a = -[a]_x t
    a = 0.5 * (wA + wB @ R.T)
    e = xiA[:, :3] - xiB[:, :3] @ R.T
    Ce = SA[:, :3, :3] + jnp.einsum("ij,kjl,ml->kim", R, SB[:, :3, :3], R)
    We = _chol_inv(Ce)
    Cm = -skew(a)
    H = jnp.einsum("kai,kab,kbj->ij", Cm, We, Cm)
    g = jnp.einsum("kai,kab,kb->i", Cm, We, e)
    X = se3.pose(R, spd_solve(0.5 * (H + H.T), g))
    # 4. joint registration of directions and moments
    for _ in range(steps):
        X = _gauss_newton(xiA, SA, xiB, SB, X)
    return X


def _z_from_x(A, B, X):
    """``Z`` of ``A_i X = Z B_i`` given ``X``: chordal mean of ``A_i X B_i^-1`` and the mean
    of their translations."""
    RX, tX = se3.split(X)
    RA, tA = se3.split(A)
    RB, tB = se3.split(B)
    RAX, tAX = se3.compose(RA, tA, RX, tX)
    RZk, tZk = se3.compose(RAX, tAX, *se3.inverse_rt(RB, tB))
    return se3.pose(project_so3(RZk.sum(0)), tZk.mean(0))


def _pairs_for(n: int) -> str:
    return "all" if n <= MAX_ALL_PAIRS else "consecutive"


@partial(jax.jit, static_argnames="steps")
def solve_axzb(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    cov_A: Float[Array, "N 6 6"] | None = None,
    cov_B: Float[Array, "N 6 6"] | None = None,
    steps: int = 1,
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"]]:
    """``(X, Z)`` of ``A_i X = Z B_i`` from absolute poses: :func:`solve` on the motions of all
    pairs of poses (consecutive ones above ``MAX_ALL_PAIRS``), then ``Z`` (module docstring).

    ``cov_A``, ``cov_B``: ``(N, 6, 6)`` or ``(6, 6)`` covariances of the right perturbations of
    the poses (``None``: the identity). Pure JAX, no validation.
    """
    n = A.shape[0]
    dt = A.dtype
    eye6 = jnp.eye(6, dtype=dt)
    cA = jnp.broadcast_to(eye6 if cov_A is None else jnp.asarray(cov_A, dt), (n, 6, 6))
    cB = jnp.broadcast_to(eye6 if cov_B is None else jnp.asarray(cov_B, dt), (n, 6, 6))
    i, j = pair_indices(n, _pairs_for(n))
    Am, SA = pair_motions(A, cA, i, j)
    Bm, SB = pair_motions(B, cB, i, j)
    X = solve(Am, Bm, SA, SB, steps=steps)
    return X, _z_from_x(A, B, X)


def motions(A, B, cov_A=None, cov_B=None, absolute: bool = True, pairs: str | None = None):
    """The motions of a problem's poses and the covariances of their right perturbations:
    ``(A, B, cov_A, cov_B, i, j)`` (``i``, ``j`` the poses of each motion; for motions,
    ``absolute=False``, ``i = j = k``). ``pairs``: ``None`` (all pairs up to ``MAX_ALL_PAIRS``
    poses) or a scheme of :func:`pair_indices`. ``cov_A``, ``cov_B`` ``(N, 6, 6)``; ``None``
    (unknown noise) gives identity covariances."""
    n, dt = A.shape[0], A.dtype
    eye = jnp.broadcast_to(jnp.eye(6, dtype=dt), (n, 6, 6))
    cA = eye if cov_A is None else cov_A
    cB = eye if cov_B is None else cov_B
    if not absolute:
        k = np.arange(n)
        return A, B, cA, cB, k, k
    i, j = pair_indices(n, _pairs_for(n) if pairs is None else pairs)
    Am, SA = pair_motions(A, cA, jnp.asarray(i), jnp.asarray(j))
    Bm, SB = pair_motions(B, cB, jnp.asarray(i), jnp.asarray(j))
    return Am, Bm, SA, SB, i, j


def solve_poses(A, B, cov_A=None, cov_B=None, absolute: bool = True, steps: int = 1):
    """``(X, Z)`` (``Z`` is ``None`` for motions, ``absolute=False``) by the screw registration,
    weighted by the covariances of the poses' right perturbations (``None``: identity weights).
    ``hecal.calibrate(problem, method="screw")`` starts from it."""
    if not absolute:
        return solve(A, B, cov_A, cov_B, steps=steps), None
    return solve_axzb(A, B, cov_A, cov_B, steps=steps)
