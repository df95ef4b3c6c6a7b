"""Closed-form solvers of the hand-eye equation ``A_k X = X B_k`` from motion pairs, pure JAX.

Each ``A_k``, ``B_k`` is a *relative motion* (``A_k = T_r_h(i)^-1 T_r_h(j)`` and
``B_k = T_c_e(i)^-1 T_c_e(j)`` in the seed's frames, see ``hecal.batch.relative_motions``).
Splitting ``A X = X B`` into rotation and translation,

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
* ``"screw"``: Chen (1991), Fassi & Legnani (2005), the registration of the motions' screw axes
  (Plücker lines, ``log A = Ad_X log B``) weighted by their covariances, directions and moments
  jointly (``hecal.closed_form.screw``; unit weights here, the noise model's through
  ``hecal.calibrate``).

Design differences from OpenCV (``cv2.calibrateHandEye``, same algorithms otherwise):

* Cost is linear in the number of motions: every least-squares problem is accumulated as a small
  normal matrix (``3x3``, ``4x4``, ``8x8``, ``12x12``) instead of an SVD of the stacked rows,
  and for Horaud, Chou, Tsai, Daniilidis and Andreff the normal matrix is summed in closed form
  from small moments of the data (``hecal.closed_form.axxb._horaud_matrix``, ``_sum_PtP``), which
  is what makes the batched kernel fast on CPU. The price is some cancellation for tiny rotations
  (noise-free errors ~1e-13 at 3 degrees for Horaud and Andreff instead of 1e-15), far below any
  measurement noise. The rotation projections use the q-method (a 4x4 eigenproblem) instead of
  a 3x3 SVD; the result is the same rotation.
* Rotations near 180 degrees: the quaternion methods need ``q_A`` and ``q_B`` of each pair with
  the same sign, and ``w >= 0`` on both sides fails when a pair turns by nearly 180 degrees
  (``w ~ 0``; the cause of OpenCV's failures before 4.10). A first estimate ``q_0`` (Horaud's
  system weighted by ``w_A w_B``, which gives such pairs no weight) fixes the sign of each
  ``q_B`` (``robocal.quat.align_signs``); the same choice puts both logarithms of a pair on the
  same branch for Park-Martin.
* Tsai's Gibbs vector ``tan(theta_X / 2) a_X`` is infinite when ``X`` itself turns by 180
  degrees. We solve Tsai's equations for ``X' = X R_0^T`` with ``R_0 = R(q_0)``
  (``B' = R_0 B R_0^T``, ``A X' = X' B'``), whose Gibbs vector is close to zero;
  ``R_X = R_X' R_0``. On noise-free data this is Tsai's answer; on noisy data it differs from
  OpenCV's Tsai at the noise level (``"tsai_plain"`` is the unrotated form, kept to compare with
  OpenCV). OpenCV >= 4.10 also drops every pair turning by less than 17.2 or more than 116.4
  degrees (``|2 sin(theta/2)|`` outside ``[0.3, 1.7]``) and, with fewer than two left, logs an
  error and returns the identity: with small rotations (the default study) its Tsai fails.
* Daniilidis' quadratic is solved as a 2x2 quadratic form (no division by its leading
  coefficient, which vanishes for some geometries).

All functions take one problem, ``(N, 4, 4)`` stacks, and are jit- and vmap-friendly with the
method static; they do no validation (``hecal.batch.solve_axxb`` is the checked, batched entry
point). Quaternions are ``wxyz``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from hecal.closed_form import screw as screw_mod
from hecal.data.pairs import PAIR_SCHEMES, pair_indices
from robocal.quat import (
    align_signs,
    det3,
    project_so3,
    quat_conj,
    quat_from_matrix,
    quat_left,
    quat_mul,
    quat_right,
    quat_rotvec,
    quat_to_matrix,
    spd_solve,
)
from robocal.se3 import mm, mv

__all__ = [
    "METHODS",
    "PAIR_SCHEMES",
    "pair_indices",
    "solve",
    "solve_pairs",
    "solve_on_pairs",
    "solve_indexed",
    "solve_rotation",
    "translation_lstsq",
]

METHODS: tuple[str, ...] = ("tsai", "park", "horaud", "andreff", "daniilidis", "chou", "screw")


def _pose(R: Float[Array, "3 3"], t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    T = jnp.eye(4, dtype=R.dtype)
    return T.at[:3, :3].set(R).at[:3, 3].set(t)


def _smallest_eigvec(S: Float[Array, "n n"]) -> Float[Array, " n"]:
    _, V = jnp.linalg.eigh(S)
    return V[:, 0]


def translation_lstsq(
    RA: Float[Array, "N 3 3"],
    tA: Float[Array, "N 3"],
    RX: Float[Array, "3 3"],
    tB: Float[Array, "N 3"],
) -> Float[Array, "3"]:
    """Least-squares ``t_X`` of ``(R_A - I) t_X = R_X t_B - t_A`` (normal equations, 3x3).

    ``C = R_A - I`` is formed before its Gram matrix: with small rotations its entries are of
    order ``theta``, and ``sum (2 I - R_A - R_A^T)`` would lose ``eps / theta^2`` to cancellation.
    """
    C = RA - jnp.eye(3, dtype=RA.dtype)
    d = tB @ RX.T - tA
    return spd_solve(jnp.einsum("kji,kjl->il", C, C), jnp.einsum("kji,kj->i", C, d))


# --- rotation parts (inputs: unit quaternions with the signs aligned) --------------------------


def _rot_park(qA, qB):
    alpha = quat_rotvec(qA)
    beta = quat_rotvec(qB)
    # argmax_R sum alpha_k . R beta_k: the polar factor of sum alpha beta^T, i.e. Park-Martin's
    # (M^T M)^{-1/2} M^T with M = sum beta alpha^T (SVD form, with a det = +1 guard).
    return project_so3(jnp.einsum("ki,kj->ij", alpha, beta))


def _sum_PtP(u1, s1, u2, s2):
    """``sum_k P_1k^T P_2k`` (4x4) for ``P = [u, [s]_x]`` (3x4), from sums of small products.

    Forming the per-motion matrices and contracting them compiles to slow code on CPU; the
    closed form uses ``[s]_x^T u = u x s`` and ``[s1]_x^T [s2]_x = (s1 . s2) I - s2 s1^T``.
    """
    dt = u1.dtype
    top = jnp.concatenate([jnp.sum(u1 * u2)[None], jnp.cross(u1, s2).sum(0)])
    left = jnp.cross(u2, s1).sum(0)
    block = jnp.sum(s1 * s2) * jnp.eye(3, dtype=dt) - s2.T @ s1
    return jnp.concatenate([top[None], jnp.concatenate([left[:, None], block], axis=1)], axis=0)


def _rot_tsai(qA, qB, q0):
    # Tsai-Lenz in the frame pre-rotated by q0: B' = R0 B R0^T, X' = X R0^T. The system is
    # [a + b]_x x = b - a (a, b = P_A / 2, P_B' / 2); normal matrix sum |s|^2 I - s s^T and
    # right-hand side sum [s]_x^T r = sum r x s, with s = a + b, r = b - a.
    qB1 = quat_mul(quat_mul(q0, qB), quat_conj(q0))
    a = qA[:, 1:]
    b = qB1[:, 1:]
    sv, r = a + b, b - a
    M = jnp.sum(sv * sv) * jnp.eye(3, dtype=a.dtype) - sv.T @ sv
    x = spd_solve(M, jnp.cross(r, sv).sum(0))
    q1 = jnp.concatenate([jnp.ones_like(x[:1]), x]) / jnp.sqrt(1.0 + x @ x)
    return quat_to_matrix(quat_mul(q1, q0))


def _E() -> np.ndarray:
    """``E[i, j] = Q(e_i)^T W(e_j)``: ``Q(a)^T W(b) = sum_ij a_i b_j E[i, j]`` (bilinear)."""
    e = np.eye(4)
    L, R = quat_left(e), quat_right(e)
    return np.einsum("iab,jac->ijbc", L, R)


_E_QW = _E()


def _horaud_matrix(qA, qB, weight=None):
    """``sum_k w_k (Q(q_A) - W(q_B))^T (Q(q_A) - W(q_B)) = 2 sum w I - (T + T^T)``.

    For unit quaternions ``Q^T Q = W^T W = I``, and ``T = sum_k w_k Q(q_A)^T W(q_B)`` is linear in
    the 4x4 cross-moment ``sum_k w_k q_A q_B^T``: no per-motion 4x4 products.
    """
    if weight is None:
        weight = jnp.ones_like(qA[:, 0])
    C = (qA * weight[:, None]).T @ qB
    T = jnp.einsum("ij,ijbc->bc", C, _E_QW.astype(qA.dtype))
    return 2.0 * jnp.sum(weight) * jnp.eye(4, dtype=qA.dtype) - T - T.T


def _rot_horaud(qA, qB):
    return quat_to_matrix(_smallest_eigvec(_horaud_matrix(qA, qB)))


def _rot_chou(qA, qB):
    a = qA[:, 1:]
    b = qB[:, 1:]
    return quat_to_matrix(_smallest_eigvec(_sum_PtP(a - b, a + b, a - b, a + b)))


def _andreff(RA, tA, RB, tB):
    # Normal equations of the 12-unknown system, accumulated block by block in O(N) (the stacked
    # rows are [I_9 - R_A (x) R_B, 0; I_3 (x) t_B^T, I_3 - R_A], right-hand side [0; t_A]), using
    # (R_A (x) R_B)^T (R_A (x) R_B) = I_9: 81 products per motion instead of 12^3. The price is a
    # cancellation of order eps / theta^2 (4e-14 at 3 degrees), far below any noise.
    n = RA.shape[0]
    dt = RA.dtype
    I3 = jnp.eye(3, dtype=dt)
    S = jnp.einsum("kij,kab->iajb", RA, RB).reshape(9, 9)  # sum R_A (x) R_B
    G = tB.T @ tB
    C = I3 - RA
    SA = RA.sum(0)
    top_left = 2.0 * n * jnp.eye(9, dtype=dt) - S - S.T + jnp.kron(I3, G)
    top_right = jnp.einsum("kb,kij->ibj", tB, C).reshape(9, 3)
    bottom_right = 2.0 * n * I3 - SA - SA.T
    M = jnp.block([[top_left, top_right], [top_right.T, bottom_right]])
    rhs = jnp.concatenate(
        [jnp.einsum("ki,kb->ib", tA, tB).reshape(9), tA.sum(0) - jnp.einsum("kji,kj->i", RA, tA)]
    )
    y = spd_solve(M, rhs)
    M = y[:9].reshape(3, 3)
    M = M * jnp.where(det3(M) < 0, -1.0, 1.0).astype(dt)
    return project_so3(M), y[9:]


def _dual(q, t):
    """Dual part ``q' = (0, t) q / 2`` of the unit dual quaternion of ``(q, t)``."""
    return 0.5 * quat_mul(jnp.concatenate([jnp.zeros_like(t[..., :1]), t], axis=-1), q)


def _daniilidis(qA, tA, qB, tB):
    a, b = qA[:, 1:], qB[:, 1:]
    ap, bp = _dual(qA, tA)[:, 1:], _dual(qB, tB)[:, 1:]
    u, sv, up, svp = a - b, a + b, ap - bp, ap + bp
    # rows per motion: T = [[P(u, s), 0], [P(u', s'), P(u, s)]] with P(u, s) = [u, [s]_x]
    PP = _sum_PtP(u, sv, u, sv)
    TT = jnp.block(
        [
            [PP + _sum_PtP(up, svp, up, svp), _sum_PtP(up, svp, u, sv)],
            [_sum_PtP(u, sv, up, svp), PP],
        ]
    )
    _, V = jnp.linalg.eigh(TT)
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


def _anchor(qA, qB):
    """Sign-robust first estimate of ``q_X``: Horaud's system weighted by ``w_A w_B``.

    With ``w >= 0`` on both sides the signs of a pair can disagree only when it turns by nearly
    180 degrees (``w ~ 0``, below the noise); those pairs get a weight of about zero here.
    """
    return _smallest_eigvec(_horaud_matrix(qA, qB, qA[:, 0] * qB[:, 0]))


def _quats(A, B):
    """Unit quaternions of both sides, with the signs of ``q_B`` aligned to ``q_A``."""
    qA = quat_from_matrix(A[:, :3, :3])
    qB = quat_from_matrix(B[:, :3, :3])
    q0 = _anchor(qA, qB)
    return qA, align_signs(qA, qB, q0), q0


@partial(jax.jit, static_argnames="method")
def solve_rotation(
    A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"], method: str = "park"
) -> Float[Array, "3 3"]:
    """Rotation ``R_X`` of ``A_k X = X B_k`` by the rotation step of ``method``."""
    if method == "screw":  # rotation and translation are registered jointly
        return screw_mod.solve(A, B)[:3, :3]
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
    ``hecal.batch.solve_axxb`` at the boundary. Cost is linear in ``N``. See the module docstring
    for the math and the references.
    """
    if method == "andreff":
        R, t = _andreff(A[:, :3, :3], A[:, :3, 3], B[:, :3, :3], B[:, :3, 3])
        return _pose(R, t)
    if method == "daniilidis":
        qA, qB, _ = _quats(A, B)
        R, t = _daniilidis(qA, A[:, :3, 3], qB, B[:, :3, 3])
        return _pose(R, t)
    if method == "screw":
        return screw_mod.solve(A, B)
    R = solve_rotation(A, B, method)
    t = translation_lstsq(A[:, :3, :3], A[:, :3, 3], R, B[:, :3, 3])
    return _pose(R, t)


def solve_indexed(
    A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"], index: Int[Array, ""]
) -> Float[Array, "4 4"]:
    """``solve(A, B, METHODS[index])`` with the method chosen at run time (``lax.switch``).

    One compiled function serves every method (the shared steps, quaternions and the first
    estimate, are compiled once), which is what ``hecal.batch.solve_axxb`` uses: compile time
    matters more than the few extra operations. Under ``vmap`` keep ``index`` unbatched, so that
    only the chosen branch runs.
    """
    RA, tA = A[:, :3, :3], A[:, :3, 3]
    RB, tB = B[:, :3, :3], B[:, :3, 3]
    qA, qB, q0 = _quats(A, B)
    no_t = jnp.zeros(3, A.dtype)

    def _with_t(X):
        return X[:3, :3], X[:3, 3], jnp.array(True)

    def rotation_only(f):
        return lambda: (f(), no_t, jnp.array(False))

    branches = {
        "tsai": rotation_only(lambda: _rot_tsai(qA, qB, q0)),
        "park": rotation_only(lambda: _rot_park(qA, qB)),
        "horaud": rotation_only(lambda: _rot_horaud(qA, qB)),
        "andreff": lambda: (*_andreff(RA, tA, RB, tB), jnp.array(True)),
        "daniilidis": lambda: (*_daniilidis(qA, tA, qB, tB), jnp.array(True)),
        "chou": rotation_only(lambda: _rot_chou(qA, qB)),
        "screw": lambda: _with_t(screw_mod.solve(A, B)),
    }
    R, t, has_t = jax.lax.switch(index, [branches[m] for m in METHODS])
    t = jnp.where(has_t, t, translation_lstsq(RA, tA, R, tB))
    return _pose(R, t)


# --- motion pairs formed inside the kernel ----------------------------------------------------


#: pairs per block of the Park-Martin accumulation: a block's per-pair arrays (a few hundred
#: bytes a pair) stay in cache, which measured 3x faster than one pass over 5e5 pairs on CPU
PAIR_BLOCK = 16384


def _sign_keys(qA: Float[Array, "N 4"], qB: Float[Array, "N 4"], q0: Float[Array, "4"]):
    """``r_i = q_B,i q_0^* q_A,i^*`` per pose: ``align_signs`` of the pair motions in ``O(N)``.

    ``align_signs(q_a, q_b, q_0)`` of the pair ``q_a = q_A,i^* q_A,j``, ``q_b = q_B,i^* q_B,j``
    tests the sign of ``q_a . (q_0 q_b q_0^*) = Re(q_a^* q_0 q_b q_0^*)``, and by the cyclic
    invariance of the real part, ``Re(x y) = Re(y x)``, that is ``r_i . r_j``: four products a
    pair instead of two quaternion products.
    """
    return quat_mul(quat_mul(qB, quat_conj(q0)), quat_conj(qA))


def _park_moments(qA, RA, tA, qB, RB, tB, r, i, j, translation=True):
    """Sums over the pairs ``(i, j)`` of what Park-Martin and the translation step need.

    ``M = sum alpha beta^T`` (rotation logarithms of ``A_ij`` and ``B_ij``, signs aligned by
    ``q0``, through its sign keys ``r = _sign_keys(qA, qB, q0)``), ``G = sum C^T C`` and
    ``h = sum C^T t_A`` with ``C = R_A - I`` (formed per pair, as in ``translation_lstsq``), and
    ``T[r, a, c] = sum C[r, a] t_B[c]``, so that ``sum C^T (R_X t_B - t_A) = T : R_X - h`` once
    ``R_X`` is known: one pass over the pairs. The padding pair ``(0, 0)`` is the identity motion
    and adds nothing.
    """
    qa = quat_mul(quat_conj(qA[i]), qA[j])
    qb = quat_mul(quat_conj(qB[i]), qB[j])
    # w >= 0 on the A side, as quat_from_matrix gives for the stacked motions: the logarithm on
    # the principal branch (angle in [0, pi], as OpenCV takes it), B's sign aligned to it
    # (align_signs, through the keys)
    sa = jnp.where(qa[:, 0] < 0, -1.0, 1.0).astype(qa.dtype)
    sb = jnp.where(sa * jnp.sum(r[i] * r[j], axis=-1) < 0, -1.0, 1.0).astype(qa.dtype)
    M = quat_rotvec(qa * sa[:, None]).T @ quat_rotvec(qb * sb[:, None])
    if not translation:
        return M, None, None, None
    Ri = RA[i]
    # R_i^T R_j and R_i^T (t_j - t_i) as broadcast sums (batched 3x3 matmuls are slow on CPU)
    C = (Ri[:, :, :, None] * RA[j][:, :, None, :]).sum(1) - jnp.eye(3, dtype=RA.dtype)
    tAk = (Ri * (tA[j] - tA[i])[:, :, None]).sum(1)
    tBk = (RB[i] * (tB[j] - tB[i])[:, :, None]).sum(1)
    rows = C.reshape(-1, 3)
    G = rows.T @ rows
    h = rows.T @ tAk.reshape(-1)
    T = (C[:, :, :, None] * tBk[:, None, None, :]).sum(0)
    return M, G, h, T


#: up to this many poses the prefix sums over the poses are one product with a constant
#: triangular matrix (one small GEMM for a whole vmapped chunk); jnp.cumsum, a reduce-window on
#: CPU, measured slower for N = 20 than the rest of the translation step together
PREFIX_MATMUL = 64


def _before(x: Float[Array, "N ..."]) -> Float[Array, "N ..."]:
    """``sum_{i < j} x_i`` for each ``j`` (exclusive prefix sum over the leading axis)."""
    n = x.shape[0]
    if n <= PREFIX_MATMUL:
        return jnp.tensordot(jnp.asarray(np.tri(n, k=-1), x.dtype), x, axes=1)
    return jnp.cumsum(x, axis=0) - x


def _all_pairs_translation(RA, tA, RB, tB, RX):
    """``t_X`` of the translation equations of all pairs ``i < j``, in ``O(N)``.

    With ``C_ij = R_i^T R_j - I``, ``t_Aij = R_i^T (t_j - t_i)``, ``t_Bij = S_i^T (u_j - u_i)``
    (``S``, ``u`` of ``B``), every sum over the pairs separates into sums over the poses.
    ``C^T C = 2 I - R_j^T R_i - R_i^T R_j`` and ``C^T t_A = (R_j - R_i)^T (t_j - t_i)`` are
    symmetric in ``i, j``, so their sums over ``i < j`` are half those over all ``i, j``:
    ``G = (2 K + N) I - S_R^T S_R`` and ``h = N sum R^T t - S_R^T sum t`` (``S_R = sum R``,
    ``K = N (N - 1) / 2``). ``C^T R_X t_B = R_j^T P_i (u_j - u_i) - R_X S_i^T (u_j - u_i)`` with
    ``P_i = R_i R_X S_i^T`` is not (the pair's direction matters), and takes prefix sums
    (``_before``). ``G`` cancels to what the rotations add: a relative error of
    ``eps K / sum theta^2``, immaterial in float64 and, for rotations above a few degrees, in
    float32 (``solve_on_pairs`` forms ``C`` pair by pair instead).
    """
    n = RA.shape[0]
    dt = RA.dtype
    # broadcast sums (mm, mv), not einsum: batched 3x3 dots are slow under vmap on CPU
    RAt, RBt = jnp.swapaxes(RA, -1, -2), jnp.swapaxes(RB, -1, -2)
    S = RA.sum(0)
    G = (n * n) * jnp.eye(3, dtype=dt) - S.T @ S  # 2 K + N = N^2
    h = n * mv(RAt, tA).sum(0) - S.T @ tA.sum(0)
    P = mm(mm(RA, jnp.broadcast_to(RX, RA.shape)), RBt)  # R_i R_X S_i^T
    g = mv(RAt, mv(_before(P), tB) - _before(mv(P, tB))).sum(0)
    count_after = (n - 1 - jnp.arange(n)).astype(dt)  # j > i
    u = mv(jnp.swapaxes(_before(RB), -1, -2), tB) - count_after[:, None] * mv(RBt, tB)
    return spd_solve(G, g - h - RX @ u.sum(0))


def _park_pairs(A, B, i, j, all_pairs: bool = False):
    RA, tA = A[:, :3, :3], A[:, :3, 3]
    RB, tB = B[:, :3, :3], B[:, :3, 3]
    qA = quat_from_matrix(RA)
    qB = quat_from_matrix(RB)
    # the sign anchor from the star motions (N - 1 of them): it need only be good to well
    # under 90 degrees (align_signs), and costs O(N) instead of a pass over all pairs
    s = np.arange(1, A.shape[0])
    q0 = _anchor(quat_mul(quat_conj(qA[:1]), qA[s]), quat_mul(quat_conj(qB[:1]), qB[s]))
    args = (qA, RA, tA, qB, RB, tB, _sign_keys(qA, qB, q0))
    i, j = jnp.asarray(i), jnp.asarray(j)
    k = i.shape[0]
    if all_pairs:  # the rotation pass over the pairs, the translation from prefix sums
        step = partial(_park_moments, translation=False)
    else:
        step = _park_moments
    if k <= PAIR_BLOCK:
        M, G, h, T = step(*args, i, j)
    else:
        nb = -(-k // PAIR_BLOCK)
        pad = jnp.zeros(nb * PAIR_BLOCK - k, dtype=i.dtype)
        ib = jnp.concatenate([i, pad]).reshape(nb, PAIR_BLOCK)
        jb = jnp.concatenate([j, pad]).reshape(nb, PAIR_BLOCK)

        def body(acc, ij):
            return jax.tree.map(jnp.add, acc, step(*args, *ij)), None

        dt = A.dtype
        zero = (
            jnp.zeros((3, 3), dt),
            None if all_pairs else jnp.zeros((3, 3), dt),
            None if all_pairs else jnp.zeros(3, dt),
            None if all_pairs else jnp.zeros((3,) * 3, dt),
        )
        (M, G, h, T), _ = jax.lax.scan(body, zero, (ib, jb))
    R = project_so3(M)
    if all_pairs:
        return _pose(R, _all_pairs_translation(RA, tA, RB, tB, R))
    return _pose(R, spd_solve(G, jnp.einsum("rac,rc->a", T, R) - h))


def _relative(T, i, j):
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ri = R[i]
    Rk = (Ri[:, :, :, None] * R[j][:, :, None, :]).sum(1)
    tk = (Ri * (t[j] - t[i])[:, :, None]).sum(1)
    top = jnp.concatenate([Rk, tk[:, :, None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], T.dtype), (i.size, 1, 4))
    return jnp.concatenate([top, bottom], -2)


@partial(jax.jit, static_argnames=("method", "pairs"))
def solve_pairs(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    method: str = "park",
    pairs: str = "all",
) -> Float[Array, "4 4"]:
    """Closed-form ``X`` from the motion pairs of *absolute* poses, formed inside the kernel.

    ``A_ij X = X B_ij`` with ``A_ij = A_i^-1 A_j``, ``B_ij = B_i^-1 B_j`` over the pairs of
    ``pairs`` (``pair_indices``): the same estimate as ``solve(A_ij, B_ij, method)`` on the
    stacked motions, without the ``(K, 4, 4)`` stacks in memory. For ``"park"`` the pairs are
    never formed at all: one blocked pass accumulates Park-Martin's ``M`` and the 3x3 normal
    equations of the translation (``_park_moments``; quaternion products for the rotations),
    about 0.08 us a pair on one CPU core (N = 1000), so all ``N (N - 1) / 2`` pairs, OpenCV's
    scheme, cost what a few hundred flops should. Other methods form the motions in the kernel
    and call ``solve``. No validation (``hecal.batch.solve_axxb(..., pairs=...)`` is the checked
    entry point).
    """
    i, j = pair_indices(A.shape[0], pairs)
    if method == "park":
        return _park_pairs(A, B, i, j, all_pairs=pairs == "all")
    return solve_on_pairs(A, B, i, j, method)


def solve_on_pairs(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    i: Int[Array, " K"],
    j: Int[Array, " K"],
    method: str = "park",
) -> Float[Array, "4 4"]:
    """``solve_pairs`` on the pairs ``(i_k, j_k)`` given as (possibly traced) index arrays.

    A pair ``(0, 0)`` is the identity motion, which adds nothing to any method's sums (every
    row of every method's system vanishes for it): index arrays padded with ``(0, 0)`` to a
    size bucket give the estimate of the real pairs from one compiled program.
    """
    if method == "park":
        return _park_pairs(A, B, i, j)
    return solve(_relative(A, i, j), _relative(B, i, j), method)
