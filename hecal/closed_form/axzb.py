"""Closed-form solvers of the robot-world / hand-eye equation ``A_k X = Z B_k``, pure JAX.

Here ``A_k`` and ``B_k`` are *absolute* poses (in the seed's frames ``A_k = T_r_h(k)`` robot
forward kinematics, ``B_k = T_c_e(k)`` tracker, ``X = T_h_e``, ``Z = T_r_c``; see
``hecal.eye_in_hand``, ``hecal.eye_to_hand``, ``hecal.robot_world`` for the other setups).
Splitting into rotation and translation,

    R_A R_X = R_Z R_B                          (rotation)
    R_A t_X + t_A = R_Z t_B + t_Z              (translation).

Methods (``METHODS``):

* ``"shah"``: Shah (2013), Kronecker product. With column-major ``vec``,
  ``(R_B (x) R_A) vec(R_X) = vec(R_A R_X R_B^T) = vec(R_Z)``, so ``vec(R_X)`` and ``vec(R_Z)`` are
  the first right and left singular vectors of ``sum_k R_B (x) R_A`` (singular value ``N`` without
  noise); both are orthonormalised (determinant scaled to +1, SVD), then ``(t_X, t_Z)`` solve the
  stacked translation equations by least squares.
* ``"li"``: Li, Wang & Wu (2010), the linear Kronecker form: ``R_A R_X - R_Z R_B = 0`` and
  ``R_Z t_B - R_A t_X + t_Z = t_A`` solved jointly for all 24 unknowns (the form OpenCV
  implements), then both rotations orthonormalised; translations from the same solve.
* ``"dornaika"``: Dornaika & Horaud (1998), closed form with unit quaternions: minimise
  ``sum |q_A q_X - q_Z q_B|^2 = 2N - 2 q_X^T C q_Z`` with ``C = sum Q(q_A)^T W(q_B)``, so ``q_X``
  and ``q_Z`` are the first left and right singular vectors of the 4x4 ``C``; translations as Shah.
  The signs of ``q_B`` are aligned with a sign-free first estimate (Shah's rotations), which keeps
  the method exact when motions turn by nearly 180 degrees.
* ``"screw_axzb"``: the screw-axis registration of ``hecal.closed_form.screw`` on the motions of all
  pairs of poses, then ``Z`` (unit weights here; ``hecal.calibrate(problem, method="screw")``
  weights by the problem's noise).

All least-squares problems are accumulated as normal matrices (6x6, 24x24), so the cost is linear
in ``N``. Functions take one problem, ``(N, 4, 4)`` stacks, are jit / vmap friendly and validate
nothing (``hecal.batch.solve_axzb`` is the checked, batched entry point). Quaternions are ``wxyz``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from hecal.closed_form import screw as screw_mod
from robocal.quat import (
    det3,
    project_so3,
    quat_from_matrix,
    quat_left,
    quat_mul,
    quat_right,
    quat_to_matrix,
    spd_solve,
)

__all__ = ["METHODS", "solve", "solve_indexed", "translation_lstsq", "z_from_x"]

METHODS: tuple[str, ...] = ("shah", "li", "dornaika", "screw_axzb")


def _pose(R: Float[Array, "3 3"], t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    T = jnp.eye(4, dtype=R.dtype)
    return T.at[:3, :3].set(R).at[:3, 3].set(t)


def _normalize_rotation(M: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    """Positive determinant by the sign of the scale, then the closest rotation (OpenCV's rule)."""
    M = M * jnp.where(det3(M) < 0, -1.0, 1.0).astype(M.dtype)
    return project_so3(M)


def translation_lstsq(
    RA: Float[Array, "N 3 3"],
    tA: Float[Array, "N 3"],
    RZ: Float[Array, "3 3"],
    tB: Float[Array, "N 3"],
    weights: Float[Array, " N"] | None = None,
) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Least-squares ``(t_X, t_Z)`` of ``-R_A t_X + t_Z = t_A - R_Z t_B`` (6x6 normal equations),
    each pose weighted by ``weights`` (``None``: all 1)."""
    n = RA.shape[0]
    w = _weights(weights, n, RA.dtype)
    I3 = jnp.broadcast_to(jnp.eye(3, dtype=RA.dtype), (n, 3, 3))
    C = jnp.concatenate([-RA, I3], axis=-1)  # (N, 3, 6)
    d = tA - jnp.einsum("ij,kj->ki", RZ, tB)
    wC = C * w[:, None, None]
    t = spd_solve(jnp.einsum("kji,kjl->il", wC, C), jnp.einsum("kji,kj->i", wC, d))
    return t[:3], t[3:]


def _weights(weights, n, dtype):
    return jnp.ones(n, dtype) if weights is None else jnp.asarray(weights, dtype)


def _shah_rotations(RA, RB, w):
    S = jnp.einsum("k,kij,kab->iajb", w, RB, RA).reshape(9, 9)  # sum w R_B (x) R_A
    U, _, Vt = jnp.linalg.svd(S)
    RX = Vt[0].reshape(3, 3).T  # column-major vec
    RZ = U[:, 0].reshape(3, 3).T
    return _normalize_rotation(RX), _normalize_rotation(RZ)


def _li(RA, tA, RB, tB, w):
    n = RA.shape[0]
    dt = RA.dtype
    I3 = jnp.eye(3, dtype=dt)
    # row-major vec: (R_A (x) I) vec(R_X) = vec(R_A R_X), (I (x) R_B^T) vec(R_Z) = vec(R_Z R_B)
    kA = jnp.broadcast_to(jnp.einsum("kij,ab->kiajb", RA, I3).reshape(n, 9, 9), (n, 9, 9))
    kB = jnp.einsum("ij,kba->kiajb", I3, RB).reshape(n, 9, 9)
    top = jnp.concatenate([kA, -kB, jnp.zeros((n, 9, 6), dt)], axis=-1)
    kt = jnp.einsum("ij,kb->kijb", I3, tB).reshape(n, 3, 9)  # (I (x) t_B^T) vec(R_Z) = R_Z t_B
    bottom = jnp.concatenate(
        [jnp.zeros((n, 3, 9), dt), kt, -RA, jnp.broadcast_to(I3, (n, 3, 3))], axis=-1
    )
    J = jnp.concatenate([top, bottom], axis=-2)  # (N, 12, 24)
    rhs = jnp.concatenate([jnp.zeros((n, 9), dt), tA], axis=-1)
    wJ = J * w[:, None, None]
    y = spd_solve(jnp.einsum("kji,kjl->il", wJ, J), jnp.einsum("kji,kj->i", wJ, rhs))
    RX = _normalize_rotation(y[:9].reshape(3, 3))
    RZ = _normalize_rotation(y[9:18].reshape(3, 3))
    return RX, y[18:21], RZ, y[21:24]


def _dornaika_rotations(RA, RB, w):
    RX0, RZ0 = _shah_rotations(RA, RB, w)
    qA = quat_from_matrix(RA)
    qB = quat_from_matrix(RB)
    lhs = quat_mul(qA, quat_from_matrix(RX0))
    rhs = quat_mul(quat_from_matrix(RZ0), qB)
    # q_A q_X = +- q_Z q_B: make it + for every pose, using the sign-free Kronecker estimate.
    s = jnp.where(jnp.sum(lhs * rhs, axis=-1) < 0, -1.0, 1.0).astype(qB.dtype)
    qB = qB * s[:, None]
    C = jnp.einsum("k,kji,kjl->il", w, quat_left(qA), quat_right(qB))
    U, _, Vt = jnp.linalg.svd(C)
    return quat_to_matrix(U[:, 0]), quat_to_matrix(Vt[0])


@partial(jax.jit, static_argnames="method")
def solve(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    method: str = "shah",
    weights: Float[Array, " N"] | None = None,
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"]]:
    """Closed-form ``(X, Z)`` of ``A_k X = Z B_k`` from ``N`` absolute pose pairs, no validation.

    Pure JAX core for use inside ``jit`` / ``vmap`` (``method`` static, one of ``METHODS``).
    ``A`` and ``B`` are ``(N, 4, 4)``, ``N >= 3`` with motions about non-parallel axes; nothing is
    checked (use ``hecal.batch.solve_axzb`` at the boundary). See the module docstring for the math.
    ``weights`` (``(N,)``, default all 1) scale each pose's terms in the sums of Shah, Li and
    Dornaika (a pose of weight 0 adds nothing: what padding to a size bucket relies on); the
    screw registration weights by its own covariances and takes none.
    """
    w = _weights(weights, A.shape[0], A.dtype)
    RA, tA = A[:, :3, :3], A[:, :3, 3]
    RB, tB = B[:, :3, :3], B[:, :3, 3]
    if method == "li":
        RX, tX, RZ, tZ = _li(RA, tA, RB, tB, w)
        return _pose(RX, tX), _pose(RZ, tZ)
    if method == "screw_axzb":
        return screw_mod.solve_axzb(A, B)
    if method == "shah":
        RX, RZ = _shah_rotations(RA, RB, w)
    elif method == "dornaika":
        RX, RZ = _dornaika_rotations(RA, RB, w)
    else:
        raise ValueError(f"unknown AX=ZB method {method!r}; expected one of {METHODS}")
    tX, tZ = translation_lstsq(RA, tA, RZ, tB, w)
    return _pose(RX, tX), _pose(RZ, tZ)


def solve_indexed(
    A: Float[Array, "N 4 4"], B: Float[Array, "N 4 4"], index: Int[Array, ""]
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"]]:
    """``solve(A, B, METHODS[index])`` with the method chosen at run time (``lax.switch``).

    One compiled function for every method (what ``hecal.batch.solve_axzb`` uses); keep ``index``
    unbatched under ``vmap``.
    """
    w = jnp.ones(A.shape[0], A.dtype)
    RA, tA = A[:, :3, :3], A[:, :3, 3]
    RB, tB = B[:, :3, :3], B[:, :3, 3]

    def _split_both(X, Z):
        return X[:3, :3], X[:3, 3], Z[:3, :3], Z[:3, 3]

    def rotations_only(f):
        def branch():
            RX, RZ = f()
            tX, tZ = translation_lstsq(RA, tA, RZ, tB)
            return RX, tX, RZ, tZ

        return branch

    branches = {
        "shah": rotations_only(lambda: _shah_rotations(RA, RB, w)),
        "li": lambda: _li(RA, tA, RB, tB, w),
        "dornaika": rotations_only(lambda: _dornaika_rotations(RA, RB, w)),
        "screw_axzb": lambda: _split_both(*screw_mod.solve_axzb(A, B)),
    }
    RX, tX, RZ, tZ = jax.lax.switch(index, [branches[m] for m in METHODS])
    return _pose(RX, tX), _pose(RZ, tZ)


def z_from_x(
    A: Float[Array, "N 4 4"],
    B: Float[Array, "N 4 4"],
    X: Float[Array, "4 4"],
    weights: Float[Array, " N"] | None = None,
) -> Float[Array, "4 4"]:
    """Least-squares ``Z`` of ``A_k X = Z B_k`` given ``X``: each pose gives
    ``Z_k = A_k X B_k^-1``; the rotation is their chordal mean (the polar factor of
    ``sum_k R_Zk``), the translation their mean. Pure JAX (what turns an ``A X = X B`` closed
    form into a start for the absolute problem). ``weights`` weight both means (default 1)."""
    w = _weights(weights, A.shape[0], A.dtype)
    RA, tA = A[:, :3, :3], A[:, :3, 3]
    RB, tB = B[:, :3, :3], B[:, :3, 3]
    RX, tX = X[:3, :3], X[:3, 3]
    RAX = jnp.einsum("kij,jl->kil", RA, RX)
    tAX = jnp.einsum("kij,j->ki", RA, tX) + tA
    RZk = jnp.einsum("kij,klj->kil", RAX, RB)  # R_A R_X R_B^T
    tZk = tAX - jnp.einsum("kij,kj->ki", RZk, tB)
    U, _, Vt = jnp.linalg.svd(jnp.einsum("k,kij->ij", w, RZk))
    d = jnp.sign(jnp.linalg.det(U @ Vt))
    R = U @ jnp.diag(jnp.array([1.0, 1.0, 1.0], dtype=A.dtype).at[2].set(d)) @ Vt
    return _pose(R, jnp.einsum("k,ki->i", w, tZk) / jnp.sum(w))
