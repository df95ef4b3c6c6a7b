"""The batched dynamics API: forward kinematics, inverse dynamics, the regressor
``tau = W(q, qd, qdd) p``, the mass and Coriolis matrices, gravity, forward dynamics, the
geometric Jacobian and the normal equations of the regressor, for a batch of states ``(N, n)``.

All heavy functions are module-level, jitted, and take the robot as a pytree argument: a robot
with new parameter values (:meth:`dynid.Robot.with_parameters`) reuses the compiled code. They do
not check their input (they run under ``jit`` and ``vmap`` of a caller): :func:`check_state` and
:func:`check_states` are the boundary checks (shape, finiteness) that the methods of
:class:`dynid.Robot` apply before calling them, and :func:`regressor_normal_equations` applies
itself. Serial chains run the batch-minor kernels of :mod:`dynid.dynamics.chain`, trees the vmapped
single-sample kernels of :mod:`dynid.dynamics.kernels`.

``robot`` is a :class:`dynid.model.robot.Robot`, read through its fields: this module sits below the
model (whose methods call it) and does not import it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.dynamics.chain import (
    chain_inverse_dynamics,
    chain_normal_equations_chunk,
    chain_regressor,
    chain_row_blocks,
    map_chunks,
)
from dynid.dynamics.kernels import (
    coriolis_matrix_single,
    coulomb_term,
    forward_kinematics_single,
    jacobian_single,
    mass_matrix_single,
    regressor_single,
    rnea_single,
)
from dynid.model.transmission import motor_columns
from robocal.lsq import NormalEquations

__all__ = [
    "check_state",
    "check_states",
    "forward_kinematics",
    "frame_jacobian",
    "jacobian",
    "inverse_dynamics",
    "regressor",
    "mass_matrix",
    "gravity",
    "coriolis",
    "coriolis_matrix",
    "forward_dynamics",
    "regressor_normal_equations",
    "motor_terms",
]


# --------------------------------------------------------------------------------------------
# boundary checks


def check_state(robot, name: str, x) -> tuple[Array, bool]:
    """Validate one state array: ``(n,)`` or ``(N, n)``, finite. Returns ``(x (N, n), single)``."""
    n = robot.n_joints
    if isinstance(x, jax.core.Tracer):
        x = jnp.asarray(x)
    else:
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(robot.T_parent_joint.dtype)
    if x.ndim not in (1, 2) or x.shape[-1] != n:
        raise ValueError(
            f"{name} has shape {x.shape}; expected ({n},) or (N, {n}) for the {n} joints of "
            f"{robot.name!r} ({', '.join(robot.joint_names)})"
        )
    if not isinstance(x, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(x))):
        bad = np.argwhere(~np.isfinite(np.asarray(x)))[0]
        raise ValueError(
            f"{name} contains NaN or inf (first at index {tuple(int(b) for b in bad)}); remove or "
            "interpolate those samples before calling"
        )
    single = x.ndim == 1
    return (x[None] if single else x), single


def check_states(robot, **arrays) -> tuple[tuple[Array, ...], bool]:
    """:func:`check_state` of every named array, and the same number of samples in all.

    Returns the arrays as ``(N, n)`` and whether all of them were single states ``(n,)``.
    """
    out, singles, lens = [], [], []
    for name, x in arrays.items():
        x2, single = check_state(robot, name, x)
        out.append(x2)
        singles.append(single)
        lens.append(x2.shape[0])
    if len(set(lens)) > 1:
        shapes = ", ".join(f"{k} {o.shape}" for k, o in zip(arrays, out, strict=True))
        raise ValueError(f"state arrays have different numbers of samples: {shapes}")
    return tuple(out), all(singles)


# --------------------------------------------------------------------------------------------
# batched, jitted functions (no input checks)


@jax.jit
def forward_kinematics(robot, q: Float[Array, "N n"]) -> Float[Array, "N n 4 4"]:
    """``T_base_link`` of every link for a batch of configurations."""
    return jax.vmap(forward_kinematics_single, in_axes=(None, 0))(robot, q)


@jax.jit
def frame_jacobian(robot, q, link, T_link_frame) -> Float[Array, "N 6 n"]:
    """Geometric Jacobian ``[v; omega]`` (base axes) of the origin of the frame ``T_link_frame``
    rigidly attached to link ``link`` (an index, may be traced), batched."""
    return jax.vmap(jacobian_single, in_axes=(None, 0, None, None))(robot, q, link, T_link_frame)


def jacobian(robot, q: Float[Array, "N n"], link: int) -> Float[Array, "N 6 n"]:
    """Geometric Jacobian ``[v; omega]`` (base axes) of link ``link``'s origin, batched."""
    return frame_jacobian(robot, q, jnp.asarray(link), jnp.eye(4, dtype=robot.T_parent_joint.dtype))


def motor_terms(robot, qd, qdd) -> tuple[Array, Array]:
    """Per-motor basis ``(N, n, 4)`` of the joint parameters ``[Ia, fv, fc, fo]``: the motor's
    acceleration and velocity ``(T qdd)_k``, ``(T qd)_k``, the Coulomb factor of its joint-side
    speed ``(C qd)_k`` and ``1`` (:mod:`dynid.model.transmission`; motor = joint without one), and
    the coefficients ``(n, 4)``. Joint torque: ``T^T`` of their product (``motor_columns``)."""
    tx = robot.transmission
    if tx is None:
        acc, vel, speed = qdd, qd, qd
    else:
        acc, vel, speed = tx.motor_motion(qdd), tx.motor_motion(qd), tx.joint_side_speed(qd)
    basis = jnp.stack([acc, vel, coulomb_term(robot, speed), jnp.ones_like(qd)], axis=-1)
    coef = jnp.stack([robot.armature, robot.viscous, robot.coulomb, robot.offset], axis=-1)
    return basis, coef


@jax.jit
def inverse_dynamics(robot, q, qd, qdd) -> Float[Array, "N n"]:
    """Batched RNEA torques including armature, friction and offset (of the motors, through
    ``T^T``, when the robot has a transmission).

    Serial chains: batch-minor kernels over chunks of samples; trees: the vmapped single-sample
    kernel.
    """
    if robot.transmission is not None:
        basis, coef = motor_terms(robot, qd, qdd)
        tau_m = jnp.sum(basis * coef, axis=-1)
        return _joint_side_inverse_dynamics(_rigid(robot), q, qd, qdd) + (
            robot.transmission.joint_torque(tau_m)
        )
    return _joint_side_inverse_dynamics(robot, q, qd, qdd)


def _joint_side_inverse_dynamics(robot, q, qd, qdd):
    if robot.is_chain:
        return map_chunks(functools.partial(chain_inverse_dynamics, robot), q, qd, qdd)
    return jax.vmap(rnea_single, in_axes=(None, 0, 0, 0, None))(
        robot, q, qd, qdd, robot.gravity_vector
    )


def _with_motor_columns(robot, W, qd, qdd):
    # the joint-side [qdd, qd, sgn, 1] columns of the kernels become the motors' through T^T
    if robot.transmission is None:
        return W
    n = robot.n_joints
    basis, _ = motor_terms(robot, qd, qdd)
    return jnp.concatenate([W[..., : 10 * n], motor_columns(basis, robot.transmission)], -1)


@jax.jit
def regressor(robot, q, qd, qdd) -> Float[Array, "N n p"]:
    """Batched regressor ``W (N, n, 14 n)``, ``tau = W @ robot.parameters``.

    The stacked regressor is large (8 * 14 n^2 bytes a sample: 0.4 GB for 100,000 TX90 samples)
    and writing it is most of the cost; least squares needs only
    :func:`regressor_normal_equations`. With a transmission the last ``4 n`` columns are the
    motors' (``T^T e_k e_k^T T qdd`` for rotor inertia ``k``, :mod:`dynid.model.transmission`).
    """
    if robot.is_chain:
        W = map_chunks(functools.partial(chain_regressor, robot), q, qd, qdd)
    else:
        W = jax.vmap(regressor_single, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)
    return _with_motor_columns(robot, W, qd, qdd)


@jax.jit
def mass_matrix(robot, q) -> Float[Array, "N n n"]:
    """Batched joint-space inertia ``M(q)``, armature on the diagonal (with a transmission:
    ``+ T^T diag(J_m) T``, the rotor inertias)."""
    if robot.transmission is None:
        return jax.vmap(mass_matrix_single, in_axes=(None, 0))(robot, q)
    M = jax.vmap(mass_matrix_single, in_axes=(None, 0))(_rigid(robot), q)
    T = robot.transmission.matrix
    return M + (T.T * robot.armature[None, :]) @ T


def _rigid(robot):
    """Same tree structure, joint terms zeroed: shares the compiled ``inverse_dynamics``."""
    return robot.without_friction()


def gravity(robot, q) -> Float[Array, "N n"]:
    """Batched gravity torques ``g(q) = RNEA(q, 0, 0)`` without friction or offset."""
    z = jnp.zeros_like(q)
    return inverse_dynamics(_rigid(robot), q, z, z)


def coriolis(robot, q, qd) -> Float[Array, "N n"]:
    """Batched ``C(q, qd) qd = RNEA(q, qd, 0)`` without gravity and joint terms."""
    z = jnp.zeros_like(q)
    r = _rigid(robot).with_gravity(jnp.zeros_like(robot.gravity_vector))
    return inverse_dynamics(r, q, qd, z)


def forward_dynamics(robot, q, qd, tau) -> Float[Array, "N n"]:
    """Batched joint accelerations ``M^-1 (tau - RNEA(q, qd, 0))`` (friction and offset included).

    Composed of the jitted :func:`mass_matrix` and :func:`inverse_dynamics` (so that it reuses
    their compiled code) and a Cholesky solve.
    """
    h = inverse_dynamics(robot, q, qd, jnp.zeros_like(q))
    M = mass_matrix(robot, q)
    return _cho_solve_batch(M, tau - h)


@jax.jit
def _cho_solve_batch(M, b):
    return jax.vmap(lambda A, y: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), y))(
        M, b
    )


@jax.jit
def coriolis_matrix(robot, q, qd) -> Float[Array, "N n n"]:
    """Batched Coriolis matrix from Christoffel symbols (``M_dot - 2 C`` skew-symmetric)."""
    return jax.vmap(coriolis_matrix_single, in_axes=(None, 0, 0))(robot, q, qd)


# --------------------------------------------------------------------------------------------
# normal equations of the regressor, streamed over chunks of samples


def _vmap_normal_equations_chunk(robot, q, qd, qdd, tau, wv):
    P = robot.n_parameters
    W = jax.vmap(regressor_single, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)
    W = _with_motor_columns(robot, W, qd, qdd)
    Wt = jnp.concatenate([W, tau[:, :, None]], axis=2) * wv.T[:, :, None]
    Wf = Wt.reshape(-1, P + 1)
    return [Wf.T @ Wf]


@functools.partial(jax.jit, static_argnames=("chunk",))
def chunked_normal_equations(robot, q, qd, qdd, tau, w, valid, chunk):
    """The normal equations ``(W^T W, W^T tau, tau^T tau)`` of the samples where ``valid (N,)`` is 1
    (0: padding; ``None``: every sample), summed over chunks of ``chunk`` samples in a scan: one
    compiled program per (robot, chunk, N)."""
    N, n = q.shape
    n_chunks = -(-N // chunk)
    pad = n_chunks * chunk - N
    # the chain's row blocks hold each joint's own 4 columns only: a coupling breaks that
    chain = robot.is_chain and robot.transmission is None

    def padded(x):
        x = jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)])
        x = x.reshape((n_chunks, chunk) + x.shape[1:])
        # the chain kernels take samples last: transposed once here, not chunk by chunk
        return jnp.swapaxes(x, 1, 2) if chain and x.ndim == 3 else x

    valid = padded(jnp.ones(N, dtype=q.dtype) if valid is None else valid)
    P = 14 * n
    if chain:
        chunk_fn, blocks = chain_normal_equations_chunk, chain_row_blocks(n)
    else:
        chunk_fn, blocks = _vmap_normal_equations_chunk, [np.arange(P)]

    def body(acc, xs):
        qc, qdc, qddc, tc, vc = xs
        wv = w[:, None] * vc[None, :]
        out = chunk_fn(robot, qc, qdc, qddc, tc, wv)
        return [a + g for a, g in zip(acc, out, strict=True)], None

    init = [jnp.zeros((len(c) + 1, len(c) + 1), q.dtype) for c in blocks]
    G, _ = jax.lax.scan(body, init, (padded(q), padded(qd), padded(qdd), padded(tau), valid))
    A = jnp.zeros((P, P), q.dtype)
    b = jnp.zeros(P, q.dtype)
    for cols, Gj in zip(blocks, G, strict=True):
        A = A.at[np.ix_(cols, cols)].add(Gj[:-1, :-1])
        b = b.at[cols].add(Gj[:-1, -1])
    return A, b, sum(Gj[-1, -1] for Gj in G)


NE_CHUNK_CPU = 1024  # a chunk's regressor blocks (~2 kB a sample) stay in a core's L2 cache
NE_CHUNK_OTHER = 4096  # accelerators: fewer, larger kernels
#: On the CPU a long log is cut into this many parts, run at once from as many host threads and
#: summed in order: XLA:CPU runs one program's scan on one core, two programs dispatched from
#: two threads run on two (100,000 TX90 samples: 1.82 -> 1.31 us a sample on 2 cores). A fixed
#: number, not the machine's core count, so that the sum is the same on every machine.
NE_PARTS_CPU = 2
_POOL: list = []


def normal_equation_parts(N: int, chunk: int) -> int:
    """How many concurrent parts the normal equations of ``N`` samples run in."""
    return NE_PARTS_CPU if jax.default_backend() == "cpu" and N >= NE_PARTS_CPU * chunk else 1


def _run_parts(robot, q, qd, qdd, tau, w, chunk, parts: int):
    """:func:`chunked_normal_equations` of ``parts`` equal slices of the samples (the last padded
    with zero-weight zero states, so all share one program), run from host threads, summed in
    order."""
    if parts == 1:
        return chunked_normal_equations(robot, q, qd, qdd, tau, w, None, chunk)
    N = q.shape[0]
    size = -(-N // (parts * chunk)) * chunk  # whole chunks: only the last part is padded
    pad = parts * size - N

    def split(x):
        # in numpy: eager jax pads and slices would compile once per log length
        x = np.asarray(x)
        x = np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)])
        return [x[k * size : (k + 1) * size] for k in range(parts)]

    valid = np.ones(N, q.dtype)
    slices = [split(x) for x in (q, qd, qdd, tau, valid)]
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor

        _POOL.append(ThreadPoolExecutor(NE_PARTS_CPU, thread_name_prefix="dynid-ne"))

    def one(k):
        args = [s[k] for s in slices]
        return jax.block_until_ready(chunked_normal_equations(robot, *args[:4], w, args[4], chunk))

    results = [f.result() for f in [_POOL[0].submit(one, k) for k in range(parts)]]
    A, b, c = results[0]
    for Ak, bk, ck in results[1:]:
        A, b, c = A + Ak, b + bk, c + ck
    return A, b, c


def regressor_normal_equations(
    robot, q, qd, qdd, tau, chunk: int | None = None, joint_weights=None
) -> NormalEquations:
    """Accumulate ``W^T W`` and ``W^T tau`` over samples, chunk by chunk.

    Identification only needs these (``14 n x 14 n`` and ``14 n``), not the ``N x n x 14 n``
    stacked regressor: memory stays ``O(chunk)`` and the work is one pass of ``lax.scan``.
    ``chunk`` (samples a step) defaults to ``NE_CHUNK_CPU`` on the CPU, where the chunk's
    intermediates should fit the cache, and to ``NE_CHUNK_OTHER`` elsewhere.
    ``joint_weights (n,)`` scales each joint's rows (e.g. ``1 / sigma_j`` for weighted least
    squares). The last chunk is zero-padded with zero weight. On the CPU a log of at least
    ``NE_PARTS_CPU`` chunks runs as that many concurrent parts (one core each). The same
    :class:`robocal.lsq.NormalEquations` as :func:`robocal.lsq.normal_equations` of the stacked
    ``regressor(robot, q, qd, qdd)``, without stacking it.
    """
    (q, qd, qdd, tau), _ = check_states(robot, q=q, qd=qd, qdd=qdd, tau=tau)
    n = robot.n_joints
    w = jnp.ones(n, q.dtype) if joint_weights is None else jnp.asarray(joint_weights, q.dtype)
    if w.shape != (n,):
        raise ValueError(f"joint_weights has shape {w.shape}, expected ({n},)")
    if chunk is None:
        chunk = NE_CHUNK_CPU if jax.default_backend() == "cpu" else NE_CHUNK_OTHER
    chunk = int(max(1, min(chunk, q.shape[0])))
    concrete = not any(isinstance(x, jax.core.Tracer) for x in (q, qd, qdd, tau, w))
    parts = normal_equation_parts(q.shape[0], chunk) if concrete else 1
    A, b, c = _run_parts(robot, q, qd, qdd, tau, w, chunk, parts)
    return NormalEquations(A, b, c, jnp.asarray(q.shape[0] * n, dtype=q.dtype))
