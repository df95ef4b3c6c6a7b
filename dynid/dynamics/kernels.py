"""Single-sample kernels (pure JAX): kinematics, recursive Newton-Euler, the regressor row block,
the mass and Coriolis matrices and the geometric Jacobian of one state ``q (n,)``.

Conventions (the :mod:`dynid.model.robot` docstring has the model): spatial algebra after
Featherstone, *Rigid Body Dynamics Algorithms* (2008), motion vectors ``[omega; v_O]``, force
vectors ``[n_O; f]``, angular part first; gravity enters as a fictitious base acceleration
``-g``. The regressor is the classic one (Atkeson, An and Hollerbach 1986; Khalil and Dombre
2002): each link's wrench is linear in its ``pi_i``, ``f_i = Y_i pi_i``; all wrenches are moved to
the base frame and projected on the joint screws, ``W[j, i] = S_j^0 . Y_i^0`` for every link ``i``
in the subtree of joint ``j``.

``robot`` is a :class:`dynid.model.robot.Robot`, read through its fields (``T_parent_joint``,
``axis``, ``inertial``, ``parent``, ``prismatic``, ``subtree_mask``, joint terms): this module
sits below the model and does not import it. The batched functions of :mod:`dynid.dynamics.batched`
``vmap`` these kernels (trees) or use the batch-minor ones of :mod:`dynid.dynamics.chain` (serial
chains).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "matvec",
    "matmul",
    "cross_matrix",
    "symmetric",
    "parent_index",
    "joint_transforms",
    "motion_subspace",
    "link_poses",
    "kinematics_recursion",
    "link_wrench",
    "link_regressor",
    "coulomb_term",
    "rnea_single",
    "regressor_single",
    "forward_kinematics_single",
    "jacobian_single",
    "spatial_inertia_world",
    "joint_screws_world",
    "mass_matrix_single",
    "coriolis_matrix_single",
]


def matvec(A, x):
    """``A @ x`` over the last axes, batched over leading ones, as a broadcast sum.

    The elementwise form: inside scans under nested forward-mode derivatives, XLA:CPU's dot
    emitter can hit an unsupported layout (a hard abort), which broadcasting avoids.
    """
    return jnp.sum(A * x[..., None, :], axis=-1)


def matmul(A, B):
    """``A @ B`` over the last two axes as a broadcast sum (see :func:`matvec`)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def cross_matrix(x):
    """``[x]_x`` with ``[x]_x y = x cross y``, batched over leading axes."""
    z = jnp.zeros_like(x[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -x[..., 2], x[..., 1]], -1),
            jnp.stack([x[..., 2], z, -x[..., 0]], -1),
            jnp.stack([-x[..., 1], x[..., 0], z], -1),
        ],
        -2,
    )


def symmetric(v):
    """The symmetric 3x3 tensor of ``(I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)`` (one tensor)."""
    xx, xy, yy, xz, yz, zz = v[0], v[1], v[2], v[3], v[4], v[5]
    return jnp.stack([jnp.stack([xx, xy, xz]), jnp.stack([xy, yy, yz]), jnp.stack([xz, yz, zz])])


def parent_index(robot):
    """Parent indices as an int array (``-1``: base) for use inside ``lax.scan``."""
    return jnp.asarray(np.array(robot.parent, dtype=np.int32))


def joint_transforms(robot, q: Float[Array, " n"]):
    """Parent-to-link rotations ``R (n, 3, 3)`` and translations ``p (n, 3)`` at ``q``."""
    T0 = robot.T_parent_joint
    R0, p0 = T0[:, :3, :3], T0[:, :3, 3]
    a = robot.axis
    prism = robot.prismatic
    theta = jnp.where(prism, 0.0, q)
    # Rodrigues: exact for a unit axis
    K = jnp.zeros((a.shape[0], 3, 3), dtype=a.dtype)
    K = K.at[:, 0, 1].set(-a[:, 2]).at[:, 0, 2].set(a[:, 1])
    K = K.at[:, 1, 0].set(a[:, 2]).at[:, 1, 2].set(-a[:, 0])
    K = K.at[:, 2, 0].set(-a[:, 1]).at[:, 2, 1].set(a[:, 0])
    s, c = jnp.sin(theta)[:, None, None], jnp.cos(theta)[:, None, None]
    eye = jnp.eye(3, dtype=a.dtype)
    Rq = eye + s * K + (1 - c) * matmul(K, K)
    R = matmul(R0, Rq)
    d = jnp.where(prism, q, 0.0)
    p = p0 + matvec(R0, a * d[:, None])
    return R, p


def link_poses(robot, q):
    """World rotations ``(n, 3, 3)`` and positions ``(n, 3)`` of every link frame.

    A ``lax.scan`` over the joints in topological order (trees included: each step reads its
    parent's pose from the carried buffer), so that the compiled program does not grow with n.
    """
    R, p = joint_transforms(robot, q)
    n = robot.n_joints
    eye = jnp.eye(3, dtype=R.dtype)

    def step(carry, xs):
        Rw, pw = carry
        i, pa, Ri, pi = xs
        root = pa < 0
        pa_ = jnp.maximum(pa, 0)
        Rp = jnp.where(root, eye, Rw[pa_])
        pp = jnp.where(root, 0.0, pw[pa_])
        Rw = Rw.at[i].set(matmul(Rp, Ri))
        pw = pw.at[i].set(pp + matvec(Rp, pi))
        return (Rw, pw), None

    init = (jnp.zeros((n, 3, 3), R.dtype), jnp.zeros((n, 3), R.dtype))
    (Rw, pw), _ = jax.lax.scan(step, init, (jnp.arange(n), parent_index(robot), R, p))
    return Rw, pw


def motion_subspace(robot):
    """Joint screws in the link frame: angular part ``(n, 3)`` and linear part ``(n, 3)``."""
    prism = robot.prismatic[:, None]
    Sw = jnp.where(prism, 0.0, robot.axis)
    Sv = jnp.where(prism, robot.axis, 0.0)
    return Sw, Sv


def kinematics_recursion(robot, q, qd, qdd, g):
    """Forward pass of RNEA: link-frame ``w, v, dw, dv`` (each ``(n, 3)``) and ``R, p``.

    Base: ``v_0 = 0``, ``a_0 = [0; -g]`` so gravity appears as an upward acceleration.
    Returns ``((w, v, dw, dv), (R, p), (Sw, Sv))``.
    """
    R, p = joint_transforms(robot, q)
    Sw, Sv = motion_subspace(robot)
    n = robot.n_joints
    dt = R.dtype

    def step(carry, xs):
        i, pa, Ri, pi, sw_, sv_, qdi, qddi = xs
        root = pa < 0
        pa_ = jnp.maximum(pa, 0)
        w_p = jnp.where(root, 0.0, carry[0][pa_])
        v_p = jnp.where(root, 0.0, carry[1][pa_])
        dw_p = jnp.where(root, 0.0, carry[2][pa_])
        dv_p = jnp.where(root, -g, carry[3][pa_])
        Rt = Ri.T
        # X_{i <- parent} applied to motion vectors
        w = matvec(Rt, w_p)
        v = matvec(Rt, v_p + jnp.cross(w_p, pi))
        dw = matvec(Rt, dw_p)
        dv = matvec(Rt, dv_p + jnp.cross(dw_p, pi))
        sw, sv = sw_ * qdi, sv_ * qdi
        w = w + sw
        v = v + sv
        # a_i = X a_p + S qdd + v_i x (S qd)   (spatial cross product, Featherstone eq. 2.31)
        dw = dw + sw_ * qddi + jnp.cross(w, sw)
        dv = dv + sv_ * qddi + jnp.cross(w, sv) + jnp.cross(v, sw)
        new = tuple(c.at[i].set(x) for c, x in zip(carry, (w, v, dw, dv), strict=True))
        return new, None

    init = tuple(jnp.zeros((n, 3), dt) for _ in range(4))
    xs = (jnp.arange(n), parent_index(robot), R, p, Sw, Sv, qd, qdd)
    (W, V, DW, DV), _ = jax.lax.scan(step, init, xs)
    return (W, V, DW, DV), (R, p), (Sw, Sv)


def link_wrench(pi, w, v, dw, dv):
    """Wrench ``[n_O; f]`` on a link about its origin: ``I a + v x* I v`` (linear in ``pi``)."""
    m, h, I = pi[0], pi[1:4], symmetric(pi[4:10])
    Iv_n = matvec(I, w) + jnp.cross(h, v)
    Iv_f = m * v - jnp.cross(h, w)
    Ia_n = matvec(I, dw) + jnp.cross(h, dv)
    Ia_f = m * dv - jnp.cross(h, dw)
    n = Ia_n + jnp.cross(w, Iv_n) + jnp.cross(v, Iv_f)
    f = Ia_f + jnp.cross(w, Iv_f)
    return jnp.concatenate([n, f])


def link_regressor(w, v, dw, dv):
    """``Y (..., 6, 10)`` with ``link_wrench(pi, w, v, dw, dv) = Y pi`` (closed form).

    From ``n = I dw + w x I w + h x dv + w x (h x v) - v x (h x w)`` and
    ``f = m (dv + w x v) - h x dw - w x (h x w)``: the ``h`` blocks are
    ``-[dv] - [w][v] + [v][w]`` (moment) and ``[dw] + [w][w]`` (force), the inertia block is
    ``L(dw) + [w] L(w)`` with ``I x = L(x) (I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``.
    """
    Wx, Vx, DWx, DVx = (cross_matrix(x) for x in (w, v, dw, dv))
    z = jnp.zeros_like(w[..., 0])

    def L(x):
        x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
        return jnp.stack(
            [
                jnp.stack([x0, x1, z, x2, z, z], -1),
                jnp.stack([z, x0, x1, z, x2, z], -1),
                jnp.stack([z, z, z, x0, x1, x2], -1),
            ],
            -2,
        )

    N_h = -DVx - matmul(Wx, Vx) + matmul(Vx, Wx)
    F_h = DWx + matmul(Wx, Wx)
    N_I = L(dw) + matmul(Wx, L(w))
    F_m = (dv + jnp.cross(w, v))[..., :, None]
    zeros3 = jnp.zeros(w.shape[:-1] + (3, 1), w.dtype)
    zeros36 = jnp.zeros(w.shape[:-1] + (3, 6), w.dtype)
    top = jnp.concatenate([zeros3, N_h, N_I], axis=-1)
    bottom = jnp.concatenate([F_m, F_h, zeros36], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def coulomb_term(robot, qd):
    """The Coulomb factor of the joint torque: ``sign(qd)``, or ``tanh(qd / eps)`` when the
    robot's ``friction_eps = eps > 0`` (any shape of ``qd``)."""
    eps = robot.friction_eps
    smooth = eps > 0
    safe = jnp.where(smooth, eps, 1.0)  # no 0/0 in the branch that is not taken (nor its grad)
    return jnp.where(smooth, jnp.tanh(qd / safe), jnp.sign(qd))


def rnea_single(robot, q, qd, qdd, g, joint_terms: bool = True):
    """Joint torques ``(n,)`` of one state by RNEA with gravity ``g``; ``joint_terms`` adds
    armature, friction and offset."""
    (W, V, DW, DV), (R, p), (Sw, Sv) = kinematics_recursion(robot, q, qd, qdd, g)
    wrench = jax.vmap(link_wrench)(robot.inertial, W, V, DW, DV)  # (n, 6)
    n = robot.n_joints

    def step(f, xs):
        # backward pass: joint torque, then the wrench moved to the parent (X*_{parent <- i})
        i, pa, Ri, pi, sw, sv = xs
        tau_i = jnp.sum(sw * f[i, :3]) + jnp.sum(sv * f[i, 3:])
        fR = matvec(Ri, f[i, 3:])
        nR = matvec(Ri, f[i, :3]) + jnp.cross(pi, fR)
        add = jnp.where(pa < 0, 0.0, jnp.concatenate([nR, fR]))
        f = f.at[jnp.maximum(pa, 0)].add(add)
        return f, tau_i

    xs = (jnp.arange(n), parent_index(robot), R, p, Sw, Sv)
    _, tau = jax.lax.scan(step, wrench, xs, reverse=True)
    if joint_terms:
        tau = (
            tau
            + robot.armature * qdd
            + robot.viscous * qd
            + robot.coulomb * coulomb_term(robot, qd)
            + robot.offset
        )
    return tau


def regressor_single(robot, q, qd, qdd):
    """The regressor ``W (n, 14 n)`` of one state, ``tau = W @ robot.parameters``."""
    n = robot.n_joints
    g = robot.gravity_vector
    (W, V, DW, DV), _, (Sw, Sv) = kinematics_recursion(robot, q, qd, qdd, g)
    # Y_i = d f_i / d pi_i (6 x 10), f_i = Y_i pi_i
    Y = link_regressor(W, V, DW, DV)
    # move every link wrench to the base frame (moment about the base origin)
    Rw, pw = link_poses(robot, q)
    # broadcast-and-sum instead of einsum: under vmap an einsum becomes a batched dot of 3x3
    # blocks, which XLA:CPU runs one tiny matrix at a time
    Yf = matmul(Rw, Y[:, 3:])
    Yn = matmul(Rw, Y[:, :3]) + jnp.cross(pw[:, :, None], Yf, axis=1)
    # joint screws in the base frame: S^0 = [R s_w; p x (R s_w) + R s_v]
    Sw0 = matvec(Rw, Sw)
    Sv0 = jnp.cross(pw, Sw0) + matvec(Rw, Sv)
    Wi = jnp.sum(Sw0[:, None, :, None] * Yn[None], axis=2) + jnp.sum(
        Sv0[:, None, :, None] * Yf[None], axis=2
    )
    Wi = Wi * jnp.asarray(robot.subtree_mask, dtype=Wi.dtype)[:, :, None]
    Wi = Wi.reshape(n, 10 * n)
    eye = jnp.eye(n, dtype=W.dtype)
    cols = jnp.stack([eye * qdd, eye * qd, eye * coulomb_term(robot, qd), eye], axis=-1)
    return jnp.concatenate([Wi, cols.reshape(n, 4 * n)], axis=1)


def forward_kinematics_single(robot, q):
    """``T_base_link (n, 4, 4)`` of every link at one configuration."""
    R, p = link_poses(robot, q)
    top = jnp.concatenate([R, p[:, :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=R.dtype), (R.shape[0], 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def jacobian_single(robot, q, link, T_lf):
    """Geometric Jacobian ``(6, n)``, ``[v; omega]`` in base axes, of the origin of the frame
    ``T_lf`` attached to link ``link``.

    ``link`` may be traced (one compiled program for every link and frame of a robot): the
    ancestors of the link come from a row of the static subtree mask.
    """
    Rw, pw = link_poses(robot, q)
    Sw, Sv = motion_subspace(robot)
    p_target = pw[link] + Rw[link] @ T_lf[:3, 3]
    anc = jnp.asarray(robot.subtree_mask, dtype=Rw.dtype)[:, link]
    w = jnp.einsum("nij,nj->ni", Rw, Sw)
    v = jnp.einsum("nij,nj->ni", Rw, Sv) + jnp.cross(w, p_target[None, :] - pw)
    return (jnp.concatenate([v, w], axis=1) * anc[:, None]).T


def spatial_inertia_world(robot, Rw, pw):
    """Link spatial inertias about the base origin in base axes, ``(n, 6, 6)``.

    ``I^0 = X*_{0 i} I_i X_{i 0}`` with ``I_i = [[I_O, [h]], [[h]^T, m 1]]`` and
    ``X_{0 i} = [[R, 0], [[p] R, R]]`` (motion, angular part first).
    """
    pi = robot.inertial
    m, h, I = pi[:, 0], pi[:, 1:4], jax.vmap(symmetric)(pi[:, 4:10])
    H = cross_matrix(h)
    eye = jnp.eye(3, dtype=pi.dtype)
    Ii = jnp.concatenate(
        [
            jnp.concatenate([I, H], axis=-1),
            jnp.concatenate([jnp.swapaxes(H, -1, -2), m[:, None, None] * eye], axis=-1),
        ],
        axis=-2,
    )
    P = cross_matrix(pw)
    Z = jnp.zeros_like(Rw)
    Rt = jnp.swapaxes(Rw, -1, -2)
    Xi0 = jnp.concatenate(
        [jnp.concatenate([Rt, Z], -1), jnp.concatenate([-matmul(Rt, P), Rt], -1)], -2
    )
    return jnp.einsum("nab,nbc,ncd->nad", jnp.swapaxes(Xi0, -1, -2), Ii, Xi0)


def joint_screws_world(robot, Rw, pw):
    """Joint screws ``S^0 (n, 6)`` in base axes about the base origin."""
    Sw, Sv = motion_subspace(robot)
    Sw0 = jnp.einsum("nij,nj->ni", Rw, Sw)
    Sv0 = jnp.cross(pw, Sw0) + jnp.einsum("nij,nj->ni", Rw, Sv)
    return jnp.concatenate([Sw0, Sv0], axis=-1)


def mass_matrix_single(robot, q):
    """Joint-space inertia ``M(q) (n, n)`` of one configuration, armature on the diagonal."""
    # composite rigid bodies in the base frame (Featherstone's CRBA, vectorised over a tree):
    # M_jk = S_j . Ic_{deeper of j, k} S_k when one joint is an ancestor of the other, else 0
    Rw, pw = link_poses(robot, q)
    I0 = spatial_inertia_world(robot, Rw, pw)
    S = joint_screws_world(robot, Rw, pw)
    mask = jnp.asarray(robot.subtree_mask, dtype=I0.dtype)
    Ic = jnp.einsum("ji,iab->jab", mask, I0)
    A = jnp.einsum("ja,kab,kb->jk", S, Ic, S)  # Ic of k: k in the subtree of j
    M = jnp.where(mask > 0, A, 0.0)
    M = M + jnp.triu(M, 1).T
    return M + jnp.diag(robot.armature)


def coriolis_matrix_single(robot, q, qd):
    """Coriolis matrix ``C(q, qd) (n, n)`` of one state from the Christoffel symbols of ``M``."""
    # Christoffel symbols of the first kind, contracted with qd:
    #   C = (M_dot + J - J^T) / 2,  M_dot = dM/dq . qd,  J = d(M(q) qd)/dq at fixed qd,
    # and M(q) qd = RNEA(q, 0, qd) without gravity and joint terms (linear in qdd).
    z = jnp.zeros_like(q)
    g0 = jnp.zeros(3, dtype=q.dtype)
    _, M_dot = jax.jvp(lambda x: mass_matrix_single(robot, x), (q,), (qd,))
    # one jvp per column: a batched-tangent jacfwd here aborts XLA:CPU's dot emitter (jax 0.10)
    n = robot.n_joints
    eye = jnp.eye(n, dtype=q.dtype)
    J = jnp.stack(
        [
            jax.jvp(lambda x: rnea_single(robot, x, z, qd, g0, joint_terms=False), (q,), (eye[j],))[
                1
            ]
            for j in range(n)
        ],
        axis=1,
    )
    return 0.5 * (M_dot + J - J.T)
