r"""Inverse kinematics by damped least squares, and the reachability filter of pose planning.

For a target ``T_base_frame`` (m) the joint angles minimise the pose error of the frame,

    r(q) = log( T_target^-1 T_base_frame(q) ),   q* = argmin_q 1/2 |r(q)|^2

by damped least squares (Wampler 1986; Nakamura & Hanafusa 1986): with the frame's geometric
Jacobian ``J`` (``dynid.dynamics.kernels.jacobian_single``, base axes) and the error twist ``e``
(translation m, rotation rad, base axes), ``dq = J^T (J J^T + lambda^2 I)^-1 e``, a fixed number
of steps under ``lax.scan`` (a few seconds to compile, where optimistix's Levenberg-Marquardt
under ``vmap`` took about a minute on the 2-core machines). Started from one nominal posture
``q0`` for every target, the solution stays on that posture's branch (elbow, wrist), which is
what a rig whose workspace is a few degrees about one posture needs; a target whose error stays
above the tolerance is *unreachable from that posture*, which is not the same as unreachable
(another branch may reach it).

Revolute angles are then wrapped by multiples of 2 pi towards the middle of their range (the
same pose) before the joint limits are checked.

:class:`Reachability` is the filter :func:`hecal.planning.workspace.candidate_poses` takes: poses
in, one reason per pose out (``""``: reachable within the limits).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float

from dynid.dynamics.kernels import forward_kinematics_single, jacobian_single

__all__ = ["IKResult", "inverse_kinematics", "Reachability"]

#: pose error below which a target counts as reached (m for translation, rad for rotation)
TOLERANCE = 1e-6
#: damping lambda of the least-squares steps (m and rad weigh alike: a TX90 reaches ~1 m)
DAMPING = 1e-3
#: the largest joint step of one iteration (rad)
MAX_STEP = 0.2
#: targets solved per compiled call
CHUNK = 64


class IKResult(NamedTuple):
    """Joint angles of each target and how well they reach it.

    ``q (M, n)`` (rad; revolute angles wrapped towards the middle of their range),
    ``translation_error (M,)`` (m) and ``rotation_error (M,)`` (rad) of the frame at ``q``,
    ``reached (M,)`` (both below the tolerance), ``within_limits (M,)``.
    """

    q: Float[np.ndarray, "M n"]
    translation_error: Float[np.ndarray, " M"]
    rotation_error: Float[np.ndarray, " M"]
    reached: Bool[np.ndarray, " M"]
    within_limits: Bool[np.ndarray, " M"]


def _frame_pose(robot, q, link: int, T_lf):
    return forward_kinematics_single(robot, q)[link] @ T_lf


def _pose_error(T_target, T):
    """``(p_target - p, log(R_target R^T))`` in base axes (m, rad): the twist that takes the
    frame to the target, the error the geometric Jacobian's rows are in."""
    w = jaxlie.SO3.from_matrix(T_target[:3, :3] @ T[:3, :3].T).log()
    return jnp.concatenate([T_target[:3, 3] - T[:3, 3], w])


def _solve_one(robot, T_target, q0, link, T_lf, steps: int):
    def step(q, _):
        e = _pose_error(T_target, _frame_pose(robot, q, link, T_lf))
        J = jacobian_single(robot, q, link, T_lf)
        # damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e, the step clipped to
        # MAX_STEP rad so that a far target cannot throw the arm onto another branch
        dq = J.T @ jnp.linalg.solve(J @ J.T + DAMPING**2 * jnp.eye(6, dtype=J.dtype), e)
        dq = dq * jnp.minimum(1.0, MAX_STEP / jnp.maximum(jnp.linalg.norm(dq), 1e-30))
        return q + dq, None

    q, _ = jax.lax.scan(step, q0, None, length=steps)
    e = _pose_error(T_target, _frame_pose(robot, q, link, T_lf))
    return q, jnp.linalg.norm(e[:3]), jnp.linalg.norm(e[3:])


@eqx.filter_jit
def _solve(robot, T_targets, q0, link, T_lf, steps: int):
    return jax.vmap(_solve_one, in_axes=(None, 0, None, None, None, None))(
        robot, T_targets, q0, link, T_lf, steps
    )


def inverse_kinematics(
    robot,
    T_base_frame: Float[Array, "M 4 4"],
    q0: Float[Array, " n"],
    frame: str | int = "flange",
    tolerance: float = TOLERANCE,
    steps: int = 40,
) -> IKResult:
    """Joint angles that put ``frame`` of ``robot`` (a ``dynid.Robot``) at each target.

    ``robot``: the model, e.g. ``dynid.models.tx90()``.
    ``T_base_frame``: ``(M, 4, 4)`` targets in the robot's base (root link) frame, m.
    ``q0``: ``(n,)`` the nominal posture every solve starts from (rad).
    ``frame``: a link or extra frame of the robot (``"flange"``, ``"tool0"``, a link index).
    ``tolerance``: the largest translation (m) and rotation (rad) error of a reached target.
    ``steps``: damped least-squares iterations (fixed: one compiled program).

    Returns :class:`IKResult`.
    """
    from robocal.lie import check_poses

    T = check_poses(T_base_frame, "T_base_frame").reshape(-1, 4, 4).astype(np.float64)
    q0 = np.asarray(q0, dtype=np.float64).reshape(-1)
    if q0.shape != (robot.n_joints,):
        raise ValueError(
            f"q0 has {q0.size} angles but {robot.name} has {robot.n_joints} joints: give the "
            "nominal posture, one angle per joint (rad)."
        )
    link, T_lf = robot.link_index(frame)
    if link < 0:
        raise ValueError(f"frame {frame!r} is fixed to the base: it cannot be moved.")
    T_lf = jnp.eye(4) if T_lf is None else jnp.asarray(T_lf, jnp.float64)
    # fixed chunks of CHUNK targets (the last padded with copies): one compiled program for any M
    M = T.shape[0]
    Tp = np.concatenate([T, np.repeat(T[:1], -M % CHUNK, axis=0)])
    parts = [
        _solve(robot, jnp.asarray(Tp[i : i + CHUNK]), jnp.asarray(q0), link, T_lf, steps)
        for i in range(0, len(Tp), CHUNK)
    ]
    q, e_t, e_r = (np.concatenate([np.asarray(p[k]) for p in parts])[:M] for k in range(3))
    q = np.array(q)
    lower, upper = np.asarray(robot.lower), np.asarray(robot.upper)
    revolute = ~np.asarray(robot.prismatic)
    mid = np.where(np.isfinite(lower + upper), 0.5 * (lower + upper), 0.0)
    wrapped = q - 2 * np.pi * np.round((q - mid) / (2 * np.pi))
    q = np.where(revolute, wrapped, q)
    within = np.all((q >= lower) & (q <= upper), axis=1)
    e_t, e_r = np.asarray(e_t), np.asarray(e_r)
    return IKResult(
        q=q,
        translation_error=e_t,
        rotation_error=e_r,
        reached=(e_t <= tolerance) & (e_r <= tolerance),
        within_limits=within,
    )


class Reachability:
    """The reachability filter of ``hecal.planning.workspace.candidate_poses``: a pose is reachable
    when :func:`inverse_kinematics` from ``q0`` reaches it within the joint limits (shrunk by
    ``margin`` rad at both ends).

    ``reasons(T)`` (also the call) gives ``""`` or ``"unreachable: ..."`` / ``"joint limit:
    ..."`` per pose; ``last`` keeps the :class:`IKResult` of the last call (the joint angles of
    the accepted poses, to command the robot).
    """

    def __init__(self, robot, q0, frame: str | int = "flange", margin: float = 0.0, **ik):
        if not margin >= 0:
            raise ValueError(f"margin = {margin!r} rad: a distance from the joint limits, >= 0.")
        self.robot, self.q0, self.frame, self.margin, self.ik = robot, q0, frame, margin, ik
        self.last: IKResult | None = None

    def __call__(self, T_base_gripper) -> list[str]:
        return self.reasons(T_base_gripper)

    def reasons(self, T_base_gripper) -> list[str]:
        """Why each pose is not reachable (``""`` where it is)."""
        res = inverse_kinematics(self.robot, T_base_gripper, self.q0, self.frame, **self.ik)
        self.last = res
        lower = np.asarray(self.robot.lower) + self.margin
        upper = np.asarray(self.robot.upper) - self.margin
        names = self.robot.joint_names
        out = []
        for k in range(len(res.q)):
            if not res.reached[k]:
                out.append(
                    f"unreachable: inverse kinematics from the nominal posture leaves "
                    f"{1e3 * res.translation_error[k]:.3g} mm / "
                    f"{np.degrees(res.rotation_error[k]):.3g} deg"
                )
                continue
            q = res.q[k]
            bad = np.where((q < lower) | (q > upper))[0]
            if bad.size:
                j = int(bad[0])
                side, lim = ("below", lower[j]) if q[j] < lower[j] else ("above", upper[j])
                out.append(
                    f"joint limit: {names[j]} at {q[j]:.3f} rad, {side} its limit {lim:.3f} rad"
                    + (f" (margin {self.margin:.3g} rad)" if self.margin else "")
                )
                continue
            out.append("")
        return out
