"""Closed-form solvers of the hand-eye equation ``A_k X = X B_k`` from motion pairs, pure JAX.

Each ``A_k``, ``B_k`` is a *relative motion* (``A_k = T_r_h(i)^-1 T_r_h(j)`` and
``B_k = T_c_e(i)^-1 T_c_e(j)`` in the seed's frames, see ``hecal.relative_motions``). Splitting
``A X = X B`` into rotation and translation,

    R_A R_X = R_X R_B                      (rotation)
    (R_A - I) t_X = R_X t_B - t_A          (translation),

every method below estimates ``R_X`` from the rotations, then (except Andreff and Daniilidis,
which solve both at once) ``t_X`` from the stacked translation equations by least squares.

Methods (``METHODS``), with the parametrisation each uses:

* ``"tsai"``: Tsai & Lenz (1989), modified Rodrigues vectors ``P = 2 sin(theta/2) a`` and the
  linear system ``[P_A + P_B]_x P'_X = P_B - P_A`` for the Gibbs vector
  ``P'_X = tan(theta_X / 2) a_X``.
* ``"park"``: Park & Martin (1994), ``log R_A = R_X log R_B``, ``R_X`` by orthogonal Procrustes
  (the polar factor ``(M^T M)^{-1/2} M^T`` of ``M = sum log(R_B) log(R_A)^T``).
* ``"horaud"``: Horaud & Dornaika (1995), unit quaternions ``q_A q_X = q_X q_B``, i.e.
  ``(Q(q_A) - W(q_B)) q_X = 0``; ``q_X`` is the eigenvector of the smallest eigenvalue of
  ``sum (Q - W)^T (Q - W)``.
* ``"andreff"``: Andreff, Horaud & Espiau (1999/2001), the linear Kronecker form
  ``(I_9 - R_A (x) R_B) vec(R_X) = 0``, ``(I_3 (x) t_B^T) vec(R_X) + (I - R_A) t_X = t_A`` solved
  jointly for the 12 unknowns, then ``R_X`` orthonormalised (determinant scaled to +1, SVD).
* ``"daniilidis"``: Daniilidis (1999), dual quaternions; the two right singular vectors of the
  stacked ``6 x 8`` system and the quadratic unit-norm / orthogonality constraints.
* ``"chou"``: Chou & Kamel (1991), the three vector equations of ``q_A q_X = q_X q_B``,
  ``(a - b) w_X + [a + b]_x v_X = 0``, solved for the unit quaternion by its smallest singular
  vector (Horaud's system without the scalar row).

Design differences from OpenCV (``cv2.calibrateHandEye``, same algorithms otherwise):

* Cost is linear in the number of motions: every least-squares problem is accumulated as a small
  normal matrix (``3x3``, ``4x4``, ``8x8``, ``9x9``, ``12x12``) instead of a ``3K x 3`` SVD.
* Rotations near 180 degrees: a sign-free first estimate of ``R_X`` (the top eigenvector of
  ``sum R_A (x) R_B``, exact on noise-free data and insensitive to the sign of any quaternion)
  fixes the sign of each ``q_B`` relative to ``q_A`` (``hecal._quat.align_signs``), and the same
  sign choice puts both logarithms of a pair on the same branch for Park-Martin.
* Tsai's Gibbs vector ``tan(theta_X / 2) a_X`` is infinite when ``X`` itself turns by 180
  degrees. We solve Tsai's equations for ``X' = X R_0^T`` with ``R_0`` the sign-free estimate
  (``B' = R_0 B R_0^T``, ``A X' = X' B'``), whose Gibbs vector is close to zero; ``R_X = R_X' R_0``.
  On noise-free data this is Tsai's answer; on noisy data it differs from OpenCV's Tsai at the
  noise level (``tsai_plain`` is the unrotated form, kept to compare with OpenCV).
* Daniilidis' quadratic is solved as a 2x2 quadratic form (no division by its leading
  coefficient, which vanishes for some geometries).

All functions take one problem, ``(N, 4, 4)`` stacks, and are jit- and vmap-friendly with the
method static; they do no validation (``hecal.solve_axxb`` is the checked, batched entry point).
Quaternions are ``wxyz``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._quat import (
    align_signs,
    project_so3,
    quat_conj,
    quat_from_matrix,
    quat_left,
    quat_mul,
    quat_right,
    quat_rotvec,
    quat_to_matrix,
    skew,
)

__all__ = ["METHODS", "solve", "solve_rotation", "translation_lstsq", "kronecker_rotation"]

METHODS: tuple[str, ...] = ("tsai", "park", "horaud", "andreff", "daniilidis", "chou")


def _pose(R: Float[Array, "3 3"], t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    T = jnp.eye(4, dtype=R.dtype)
    return T.at[:3, :3].set(R).at[:3, 3].set(t)


def _smallest_eigvec(S: Float[Array, "n n"]) -> Float[Array, " n"]:
    _, V = jnp.linalg.eigh(S)
    return V[:, 0]


def kronecker_rotation(RA: Float[Array, "N 3 3"], RB: Float[Array, "N 3 3"]) -> Float[Array, "3 3"]:
    """Sign-free estimate of ``R_X`` from ``R_A R_X = R_X R_B`` (Kronecker / Andreff form).

    With row-major ``x = vec(R_X)``, ``(R_A (x) R_B) x = vec(R_A R_X R_B^T) = x``: ``x`` is the
    eigenvector of the largest eigenvalue (``2N`` without noise) of ``S + S^T``,
    ``S = sum_k R_A (x) R_B``, which is the smallest singular vector of the stacked
    ``I_9 - R_A (x) R_B``. It does not depend on the sign of any quaternion, so it is the anchor the
    quaternion methods use near 180 degrees. Scaled to ``det > 0`` and projected on SO(3).
    """
    S = jnp.einsum("kij,kab->iajb", RA, RB).reshape(9, 9)
    _, V = jnp.linalg.eigh(S + S.T)
    M = V[:, -1].reshape(3, 3)
    M = M * jnp.where(jnp.linalg.det(M) < 0, -1.0, 1.0).astype(M.dtype)
    return project_so3(M)


def translation_lstsq(
    RA: Float[Array, "N 3 3"],
    tA: Float[Array, "N 3"],
    RX: Float[Array, "3 3"],
    tB: Float[Array, "N 3"],
) -> Float[Array, "3"]:
    """Least-squares ``t_X`` of ``(R_A - I) t_X = R_X t_B - t_A`` (normal equations, 3x3)."""
    C = RA - jnp.eye(3, dtype=RA.dtype)
    d = jnp.einsum("ij,kj->ki", RX, tB) - tA
    return jnp.linalg.solve(jnp.einsum("kji,kjl->il", C, C), jnp.einsum("kji,kj->i", C, d))


# --- rotation parts (inputs: unit quaternions with the signs aligned) --------------------------


def _rot_park(qA, qB):
    alpha = quat_rotvec(qA)
    beta = quat_rotvec(qB)
    # argmax_R sum alpha_k . R beta_k: the polar factor of sum alpha beta^T, i.e. Park-Martin's
    # (M^T M)^{-1/2} M^T with M = sum beta alpha^T (SVD form, with a det = +1 guard).
    return project_so3(jnp.einsum("ki,kj->ij", alpha, beta))


def _rot_tsai(qA, qB, q0):
    # Tsai-Lenz in the frame pre-rotated by q0: B' = R0 B R0^T, X' = X R0^T.
    qB1 = quat_mul(quat_mul(q0, qB), quat_conj(q0))
    a = qA[:, 1:]  # P_A / 2
    b = qB1[:, 1:]  # P_B' / 2
    M = skew(a + b)
    r = b - a
    x = jnp.linalg.solve(jnp.einsum("kji,kjl->il", M, M), jnp.einsum("kji,kj->i", M, r))
    q1 = jnp.concatenate([jnp.ones_like(x[:1]), x]) / jnp.sqrt(1.0 + x @ x)
    return quat_to_matrix(quat_mul(q1, q0))


def _rot_horaud(qA, qB):
    M = quat_left(qA) - quat_right(qB)
    return quat_to_matrix(_smallest_eigvec(jnp.einsum("kji,kjl->il", M, M)))


def _rot_chou(qA, qB):
    a = qA[:, 1:]
    b = qB[:, 1:]
    M = jnp.concatenate([(a - b)[:, :, None], skew(a + b)], axis=-1)  # (N, 3, 4)
    return quat_to_matrix(_smallest_eigvec(jnp.einsum("kji,kjl->il", M, M)))


def _andreff(RA, tA, RB, tB):
    n = RA.shape[0]
    dt = RA.dtype
    I3 = jnp.eye(3, dtype=dt)
    K = jnp.eye(9, dtype=dt) - jnp.einsum("kij,kab->kiajb", RA, RB).reshape(n, 9, 9)
    top = jnp.concatenate([K, jnp.zeros((n, 9, 3), dt)], axis=-1)
    # (I_3 (x) t_B^T) vec_row(R_X) = R_X t_B
    kt = jnp.einsum("ij,kb->kijb", I3, tB).reshape(n, 3, 9)
    bottom = jnp.concatenate([kt, I3 - RA], axis=-1)
    J = jnp.concatenate([top, bottom], axis=-2)  # (N, 12, 12)
    rhs = jnp.concatenate([jnp.zeros((n, 9), dt), tA], axis=-1)
    y = jnp.linalg.solve(jnp.einsum("kji,kjl->il", J, J), jnp.einsum("kji,kj->i", J, rhs))
    M = y[:9].reshape(3, 3)
    M = M * jnp.where(jnp.linalg.det(M) < 0, -1.0, 1.0).astype(dt)
    return project_so3(M), y[9:]


def _dual(q, t):
    """Dual part ``q' = (0, t) q / 2`` of the unit dual quaternion of ``(q, t)``."""
    return 0.5 * quat_mul(jnp.concatenate([jnp.zeros_like(t[..., :1]), t], axis=-1), q)


def _daniilidis(qA, tA, qB, tB):
    n = qA.shape[0]
    dt = qA.dtype
    a, b = qA[:, 1:], qB[:, 1:]
    ap, bp = _dual(qA, tA)[:, 1:], _dual(qB, tB)[:, 1:]
    z31 = jnp.zeros((n, 3, 1), dt)
    z33 = jnp.zeros((n, 3, 3), dt)
    row1 = jnp.concatenate([(a - b)[:, :, None], skew(a + b), z31, z33], axis=-1)
    row2 = jnp.concatenate(
        [(ap - bp)[:, :, None], skew(ap + bp), (a - b)[:, :, None], skew(a + b)], axis=-1
    )
    T = jnp.concatenate([row1, row2], axis=-2)  # (N, 6, 8)
    _, V = jnp.linalg.eigh(jnp.einsum("kji,kjl->il", T, T))
    v1, v2 = V[:, 0], V[:, 1]  # basis of the (near) null space
    u = jnp.stack([v1[:4], v2[:4]])  # real parts
    w = jnp.stack([v1[4:], v2[4:]])  # dual parts
    # lambda = (l1, l2): q = lambda . u, q' = lambda . w; need q . q' = 0 and |q| = 1.
    Q = 0.5 * (u @ w.T + w @ u.T)
    P = u @ u.T
    mu, E = jnp.linalg.eigh(Q)
    s1 = jnp.sqrt(jnp.maximum(mu[1], 0.0))
    s2 = jnp.sqrt(jnp.maximum(-mu[0], 0.0))
    cands = jnp.stack([s1 * E[:, 0] + s2 * E[:, 1], s1 * E[:, 0] - s2 * E[:, 1]])
    cands = cands / jnp.linalg.norm(cands, axis=-1, keepdims=True)
    vals = jnp.einsum("ci,ij,cj->c", cands, P, cands)
    k = jnp.argmax(vals)
    lam = cands[k] / jnp.sqrt(vals[k])
    q = lam @ u
    qp = lam @ w
    t = 2.0 * quat_mul(qp, quat_conj(q))[1:]
    return quat_to_matrix(q), t


def _quats(A, B):
    """Unit quaternions of both sides, with the signs of ``q_B`` aligned to ``q_A``."""
    RA, RB = A[:, :3, :3], B[:, :3, :3]
    R0 = kronecker_rotation(RA, RB)
    q0 = quat_from_matrix(R0)
    qA = quat_from_matrix(RA)
    qB = align_signs(qA, quat_from_matrix(RB), q0)
    return qA, qB, q0


@partial(jax.jit, static_argnames="method")
def solve_rotation(
    A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"], method: str = "park"
) -> Float[Array, "3 3"]:
    """Rotation ``R_X`` of ``A_k X = X B_k`` by the rotation step of ``method``."""
    if method == "andreff":
        return _andreff(A[:, :3, :3], A[:, :3, 3], B[:, :3, :3], B[:, :3, 3])[0]
    if method == "daniilidis":
        qA, qB, _ = _quats(A, B)
        return _daniilidis(qA, A[:, :3, 3], qB, B[:, :3, 3])[0]
    qA, qB, q0 = _quats(A, B)
    if method == "park":
        return _rot_park(qA, qB)
    if method == "tsai":
        return _rot_tsai(qA, qB, q0)
    if method == "tsai_plain":
        return _rot_tsai(qA, qB, jnp.array([1.0, 0.0, 0.0, 0.0], dtype=qA.dtype))
    if method == "horaud":
        return _rot_horaud(qA, qB)
    if method == "chou":
        return _rot_chou(qA, qB)
    raise ValueError(f"unknown AX=XB method {method!r}; expected one of {METHODS}")


@partial(jax.jit, static_argnames="method")
def solve(
    A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"], method: str = "park"
) -> Float[Array, "4 4"]:
    """Closed-form ``X`` (4x4) of ``A_k X = X B_k`` from ``N`` motion pairs, no validation.

    Pure JAX core for use inside ``jit`` / ``vmap`` (``method`` is static; one of ``METHODS``, or
    ``"tsai_plain"``, Tsai-Lenz without the pre-rotation, as OpenCV computes it). ``A`` and ``B``
    are ``(N, 4, 4)`` relative motions with ``N >= 2`` and non-parallel rotation axes; nothing is
    checked here (degenerate input gives a meaningless or non-finite result), use
    ``hecal.solve_axxb`` at the boundary. Cost is linear in ``N``. See the module docstring for
    the math and the references.
    """
    if method == "andreff":
        R, t = _andreff(A[:, :3, :3], A[:, :3, 3], B[:, :3, :3], B[:, :3, 3])
        return _pose(R, t)
    if method == "daniilidis":
        qA, qB, _ = _quats(A, B)
        R, t = _daniilidis(qA, A[:, :3, 3], qB, B[:, :3, 3])
        return _pose(R, t)
    R = solve_rotation(A, B, method)
    t = translation_lstsq(A[:, :3, :3], A[:, :3, 3], R, B[:, :3, 3])
    return _pose(R, t)
