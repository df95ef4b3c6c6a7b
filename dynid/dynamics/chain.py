"""Batch-minor kernels for serial chains: the fast path of the batched functions of
:mod:`dynid.dynamics.batched` for robots whose joint ``i`` has parent ``i - 1``
(``robot.is_chain``).

Under ``jax.vmap`` of the single-sample kernels (:mod:`dynid.dynamics.kernels`) the sample axis is
leading and the minor axes are 3 or 3x3, which XLA:CPU cannot vectorise. Here the sample axis is
last: every 3-vector is a tuple of three arrays ``(B,)`` (or ``(n, B)`` for all links), every
operation is elementwise, and the fusions run SIMD over the samples. Two XLA:CPU facts shape the
code:

* it has no sibling multi-output fusion: each output array recomputes everything it depends
  on. Intermediates are therefore materialised at ``lax.scan`` boundaries (the ys and carry of
  a scan over the joints of the chain), so that an output recomputes at most one joint's work;
* a carried buffer updated at a dynamic index (``buf.at[i].set``) is copied every iteration.
  Over a serial chain the carry is only the parent's state, and the per-link results leave as
  ys.

Trees (``parent[i] != i - 1``) use the vmapped single-sample kernels. ``robot`` is a
:class:`dynid.model.robot.Robot`, read through its fields (this module does not import the model).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from dynid.dynamics.kernels import coulomb_term, cross_matrix, matmul, matvec, motion_subspace

__all__ = [
    "CHAIN_CHUNK",
    "chain_constants",
    "chain_angles",
    "chain_step_transform",
    "chain_forward",
    "chain_rnea",
    "pair_columns",
    "chain_inertial_regressor",
    "joint_columns",
    "chain_regressor",
    "chain_inverse_dynamics",
    "chunk_size",
    "map_chunks",
    "chain_row_blocks",
    "chain_normal_equations_chunk",
]


def _t3(x, k0=0):
    return (x[k0], x[k0 + 1], x[k0 + 2])


def _tcross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _tadd(*vs):
    return tuple(functools.reduce(jnp.add, c) for c in zip(*vs, strict=True))


def _tscale(v, s):
    return tuple(x * s for x in v)


def _tmv(R, x):
    """``R x`` for a nested 3x3 tuple ``R``."""
    return tuple(R[r][0] * x[0] + R[r][1] * x[1] + R[r][2] * x[2] for r in range(3))


def _tmtv(R, x):
    """``R^T x``."""
    return tuple(R[0][c] * x[0] + R[1][c] * x[1] + R[2][c] * x[2] for c in range(3))


def _tsym(v):
    xx, xy, yy, xz, yz, zz = v
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


def chain_constants(robot):
    """Per joint ``A, B, C (n, 3, 3)`` with ``R(q) = A + sin(q) B + (1 - cos q) C`` (Rodrigues
    after the fixed rotation: ``A = R0``, ``B = R0 [a]``, ``C = R0 [a]^2``), ``p0, R0 a (n, 3)``
    (``p(q) = p0 + R0 a q`` for a prismatic joint) and the screws ``Sw, Sv (n, 3)``."""
    T0 = robot.T_parent_joint
    R0, p0 = T0[:, :3, :3], T0[:, :3, 3]
    K = cross_matrix(robot.axis)
    B = matmul(R0, K)
    Sw, Sv = motion_subspace(robot)
    return R0, B, matmul(B, K), p0, matvec(R0, robot.axis), Sw, Sv


def chain_angles(robot, qT):
    """``sin q``, ``1 - cos q`` (zero for prismatic joints) and the prismatic offsets, ``(n, B)``.

    Computed once outside the scans (as their xs they are materialised, not recomputed by every
    consumer)."""
    prism = robot.prismatic[:, None]
    s = jnp.where(prism, 0.0, jnp.sin(qT))
    c1 = jnp.where(prism, 0.0, 1.0 - jnp.cos(qT))
    return s, c1, jnp.where(prism, qT, 0.0)


def chain_step_transform(A, B, C, p0, Ra, s, c1, d):
    """Parent-to-link rotation (nested tuple) and offset of one joint, samples ``(B,)``."""
    R = tuple(tuple(A[r, c] + s * B[r, c] + c1 * C[r, c] for c in range(3)) for r in range(3))
    return R, tuple(p0[k] + Ra[k] * d for k in range(3))


def chain_forward(robot, qT, qdT, qddT, g, transforms: bool = False):
    """Forward RNEA pass over the chain: link-frame ``w, v, dw, dv`` as 12 arrays ``(n, B)``;
    with ``transforms`` also the joint rotations (9, row-major) and offsets (3)."""
    n, nb = qT.shape
    dt = qT.dtype
    A, B, C, p0, Ra, Sw, Sv = chain_constants(robot)
    s, c1, d = chain_angles(robot, qT)

    def step(carry, xs):
        A_, B_, C_, p0_, Ra_, sw, sv, s_, c1_, d_, qd_, qdd_ = xs
        w_p, v_p, dw_p, dv_p = (_t3(carry, k) for k in (0, 3, 6, 9))
        R, p = chain_step_transform(A_, B_, C_, p0_, Ra_, s_, c1_, d_)
        sw, sv = _t3(sw), _t3(sv)
        swq, svq = _tscale(sw, qd_), _tscale(sv, qd_)
        # v_i = X v_p + S qd,  a_i = X a_p + S qdd + v_i x (S qd)  (Featherstone eq. 2.31)
        w = _tadd(_tmtv(R, w_p), swq)
        v = _tadd(_tmtv(R, _tadd(v_p, _tcross(w_p, p))), svq)
        dw = _tadd(_tmtv(R, dw_p), _tscale(sw, qdd_), _tcross(w, swq))
        dv = _tadd(
            _tmtv(R, _tadd(dv_p, _tcross(dw_p, p))),
            _tscale(sv, qdd_),
            _tcross(w, svq),
            _tcross(v, swq),
        )
        new = w + v + dw + dv
        if not transforms:
            return new, new
        # many outputs a step: one stacked array each for the carry and the ys (fewer kernels)
        return jnp.stack(new), jnp.stack(new + R[0] + R[1] + R[2] + p)

    z = jnp.zeros((nb,), dt)
    init = (z,) * 9 + tuple(jnp.broadcast_to(-g[k], (nb,)) for k in range(3))
    xs = (A, B, C, p0, Ra, Sw, Sv, s, c1, d, qdT, qddT)
    if not transforms:
        return jax.lax.scan(step, init, xs)[1]
    ys = jax.lax.scan(step, jnp.stack(init), xs)[1]
    return tuple(ys[:, k] for k in range(ys.shape[1]))


def chain_rnea(robot, qT, qdT, qddT, g):
    """Rigid-body torques ``(n, B)`` of a serial chain (no joint terms)."""
    st = chain_forward(robot, qT, qdT, qddT, g)
    w, v, dw, dv = (_t3(st, k) for k in (0, 3, 6, 9))
    pi = [robot.inertial[:, k : k + 1] for k in range(10)]
    m, h, I = pi[0], tuple(pi[1:4]), _tsym(pi[4:10])
    # link wrench I a + v x* I v about the link origin (as link_wrench), all links at once
    Ivn = _tadd(_tmv(I, w), _tcross(h, v))
    Ivf = _tadd(_tscale(v, m), _tscale(_tcross(h, w), -1.0))
    Ian = _tadd(_tmv(I, dw), _tcross(h, dv))
    Iaf = _tadd(_tscale(dv, m), _tscale(_tcross(h, dw), -1.0))
    f_own = _tadd(Ian, _tcross(w, Ivn), _tcross(v, Ivf)) + _tadd(Iaf, _tcross(w, Ivf))
    A, B, C, p0, Ra, Sw, Sv = chain_constants(robot)
    s, c1, d = chain_angles(robot, qT)

    def step(f_child, xs):
        # backward pass: own wrench plus the child's (already in this frame), the torque, and
        # the total moved to the parent frame (X*_{parent <- i})
        A_, B_, C_, p0_, Ra_, sw, sv, s_, c1_, d_ = xs[:10]
        f = _tadd(xs[10:], f_child)
        nn, ff = f[:3], f[3:]
        tau = sum(sw[k] * nn[k] + sv[k] * ff[k] for k in range(3))
        R, p = chain_step_transform(A_, B_, C_, p0_, Ra_, s_, c1_, d_)
        fR = _tmv(R, ff)
        return _tadd(_tmv(R, nn), _tcross(p, fR)) + fR, tau

    init = (jnp.zeros_like(qT[0]),) * 6
    _, tau = jax.lax.scan(step, init, (A, B, C, p0, Ra, Sw, Sv, s, c1, d) + f_own, reverse=True)
    return tau


def pair_columns(u, s, w, v, dw, dv):
    """The 10 entries ``S_j . Y_i[:, c]`` of the regressor from joint ``j``'s screw in link ``i``'s
    frame ``(u, s)`` and link ``i``'s ``w, v, dw, dv`` (closed form of ``link_regressor``).

    With ``a = dv + w x v``: mass ``s . a``; first moments ``a x u + s x dw + w x (w x s)``;
    inertia ``L(dw)^T u + L(w)^T (u x w)``, ``I x = L(x) (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``.
    """
    a = _tadd(dv, _tcross(w, v))
    out = [s[0] * a[0] + s[1] * a[1] + s[2] * a[2]]
    out += list(_tadd(_tcross(a, u), _tcross(s, dw), _tcross(w, _tcross(w, s))))

    def LT(x, y):
        x0, x1, x2 = x
        return [
            x0 * y[0],
            x1 * y[0] + x0 * y[1],
            x1 * y[1],
            x2 * y[0] + x0 * y[2],
            x2 * y[1] + x1 * y[2],
            x2 * y[2],
        ]

    out += [p + q for p, q in zip(LT(dw, u), LT(w, _tcross(u, w)), strict=True)]
    return out


def chain_inertial_regressor(robot, qT, qdT, qddT) -> list:
    """Inertial part of the regressor of a serial chain: per link ``i``, ``Z_i (10, i + 1, B)``
    with ``Z_i[c, j] = W[j, 10 i + c]`` for the joints ``j <= i`` (for ``j > i`` the entry is
    zero: link ``i`` is not in joint ``j``'s subtree, and it is never computed).

    The screw ``S_j`` of joint ``j`` in link ``i``'s frame moves out link by link,
    ``S_j^(i) = X_{i <- i-1} S_j^(i-1)`` (motion transform), ``S_i^(i)`` the joint's own, and
    ``W[j, 10 i + c] = S_j^(i) . Y_i[:, c]`` (:func:`pair_columns`). The loop over links is
    unrolled, the joints ``j <= i`` an array axis, and each link's screws ``(6, i, B)`` pass an
    optimisation barrier: XLA:CPU has no multi-output fusion, so they are materialised once
    rather than recomputed by every column that reads them, and no ``j > i`` slot is computed.
    """
    n, nb = qT.shape
    ys = chain_forward(robot, qT, qdT, qddT, robot.gravity_vector, transforms=True)
    Sw, Sv = motion_subspace(robot)
    out = []
    u = s = None
    for i in range(n):
        own = [jnp.broadcast_to(S[i, k], (1, nb)) for S in (Sw, Sv) for k in range(3)]
        if i == 0:
            u, s = tuple(own[:3]), tuple(own[3:])
        else:
            R = tuple(tuple(ys[12 + 3 * r + c][i] for c in range(3)) for r in range(3))
            p = tuple(ys[21 + k][i] for k in range(3))
            moved = jnp.stack(_tmtv(R, u) + _tmtv(R, _tadd(s, _tcross(u, p))))
            moved = jax.lax.optimization_barrier(moved)
            u = tuple(jnp.concatenate([moved[k], own[k]]) for k in range(3))
            s = tuple(jnp.concatenate([moved[3 + k], own[3 + k]]) for k in range(3))
        kin = [tuple(ys[m][i] for m in range(k, k + 3)) for k in (0, 3, 6, 9)]
        out.append(jnp.stack(pair_columns(u, s, *kin)))
    return out


def joint_columns(robot, qT, qdT, qddT):
    """Armature and friction columns of joint ``j``'s row, ``[qdd, qd, sgn(qd), 1]``,
    ``(n, 4, B)``."""
    return jnp.stack([qddT, qdT, coulomb_term(robot, qdT), jnp.ones_like(qT)], axis=1)


def chain_regressor(robot, q, qd, qdd):
    """Full regressor ``(B, n, 14 n)`` of a serial chain for one chunk of samples."""
    nb, n = q.shape
    qT, qdT, qddT = q.T, qd.T, qdd.T
    Zl = chain_inertial_regressor(robot, qT, qdT, qddT)
    Z = jnp.stack([jnp.pad(Z, ((0, 0), (0, n - 1 - i), (0, 0))) for i, Z in enumerate(Zl)])
    Z = jnp.transpose(Z, (3, 2, 0, 1)).reshape(nb, n, 10 * n)
    eye = jnp.eye(n, dtype=q.dtype)[:, :, None, None]
    J = jnp.transpose(eye * joint_columns(robot, qT, qdT, qddT)[None], (3, 0, 1, 2))
    return jnp.concatenate([Z, J.reshape(nb, n, 4 * n)], axis=2)


def chain_inverse_dynamics(robot, q, qd, qdd):
    """Torques ``(B, n)`` of a serial chain for one chunk, joint terms included."""
    qT, qdT, qddT = q.T, qd.T, qdd.T
    tau = jnp.stack(chain_rnea(robot, qT, qdT, qddT, robot.gravity_vector))
    tau = (
        tau
        + robot.armature[:, None] * qddT
        + robot.viscous[:, None] * qdT
        + robot.coulomb[:, None] * coulomb_term(robot, qdT)
        + robot.offset[:, None]
    )
    return tau.T


CHAIN_CHUNK = 4096  # samples per chunk: a chunk's arrays stay in cache


def chunk_size(N: int, target: int = CHAIN_CHUNK) -> int:
    """A chunk that divides ``N`` (no padding, no copy of a sliced output) when one between
    ``target / 4`` and ``target`` exists, else ``target`` (the input is padded)."""
    if N <= target:
        return max(N, 1)
    for c in range(target, target // 4 - 1, -1):
        if N % c == 0:
            return c
    return target


def map_chunks(fn, *arrays):
    """``fn`` over fixed-size chunks of the leading (sample) axis with ``lax.map``."""
    N = arrays[0].shape[0]
    c = chunk_size(N)
    n_chunks = -(-N // c)
    pad = n_chunks * c - N
    xs = tuple(
        jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)]) if pad else x for x in arrays
    )
    out = jax.lax.map(lambda a: fn(*a), tuple(x.reshape((n_chunks, c) + x.shape[1:]) for x in xs))
    out = out.reshape((n_chunks * c,) + out.shape[2:])
    return out[:N] if pad else out


def chain_row_blocks(n: int) -> list[np.ndarray]:
    """Columns of the full regressor that can be non-zero in joint ``j``'s row of a serial chain:
    the inertial columns of links ``j..n-1`` and joint ``j``'s own 4 columns."""
    return [
        np.concatenate([np.arange(10 * j, 10 * n), 10 * n + 4 * j + np.arange(4)]) for j in range(n)
    ]


def chain_normal_equations_chunk(robot, qT, qdT, qddT, tauT, wv):
    """Per joint row ``j`` of one chunk (inputs ``(n, B)``, rows weighted by ``wv (n, B)``) the
    augmented Gram matrix ``[Z_j; t_j] [Z_j; t_j]^T``: ``G_j = Z_j Z_j^T``, ``b_j = Z_j t_j`` and
    ``|t_j|^2`` from one matrix product.

    ``Z_j (P_j, B)`` holds the possibly non-zero columns of row ``j`` (:func:`chain_row_blocks`):
    one product per joint, contracting over the samples, ``sum_j P_j^2`` instead of
    ``n (14 n)^2`` multiply-adds a sample.
    """
    n, nb = qT.shape
    Z = chain_inertial_regressor(robot, qT, qdT, qddT)
    J = joint_columns(robot, qT, qdT, qddT)
    t = tauT[:, None, :]
    out = []
    for j in range(n):
        Zj = jnp.concatenate([Z[i][:, j] for i in range(j, n)] + [J[j], t[j]], axis=0) * wv[j]
        out.append(Zj @ Zj.T)
    return out
