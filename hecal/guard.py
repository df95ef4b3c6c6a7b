r"""Which reading of the data fits: the convention guard behind ``hecal.calibrate``.

The most reported hand-eye mistake is a pose stack passed inverted (OpenCV wants
``T_gripper_base`` in its robot slot for eye-to-hand, a camera driver reports ``T_target_cam``
instead of ``T_cam_target``) or the wrong setup (eye-in-hand for eye-to-hand). Such data still
give a closed-form answer, just a wrong one. Each reading of the same measurements is a
different equation:

=====================  ==========================================
reading                equation (robot poses ``R_i``, sensor ``S_i``, setup maps as given)
=====================  ==========================================
as given               ``A(R_i, S_i) X = Z B(R_i, S_i)``
robot inverted         the setup's map applied to ``(R_i^-1, S_i)``
sensor inverted        the setup's map applied to ``(R_i, S_i^-1)``
both inverted          the setup's map applied to ``(R_i^-1, S_i^-1)``
=====================  ==========================================

Inverting both sides maps ``A X = Z B`` to ``A^-1 Z = X B^-1``: the same fit with X and Z
exchanged. So the four readings form two classes the data can tell apart, {as given, both
inverted} and {robot inverted, sensor inverted}: when the second class fits, either stack may be
the inverted one (for eye-to-hand input, that is also "the setup is eye-in-hand"), and the message
names both. Each reading is scored by the whitened residuals of its closed form (Shah for
absolute poses, Park for motions; the noise model of the problem, or unit weights with unknown
noise): under the stated model ``chi2 / dof`` is about 1, a wrong convention makes it orders of
magnitude larger.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import axxb, axzb, losses
from .padding import pad_measurements
from .problem import ARGUMENTS, Problem, build
from .programs import persistent_jit
from .se3 import numpy_inverse

__all__ = ["Reading", "Diagnosis", "diagnose", "READINGS"]

#: the readings of a pair of pose stacks: (name, robot inverted, sensor inverted)
READINGS: tuple[tuple[str, bool, bool], ...] = (
    ("as given", False, False),
    ("robot poses inverted", True, False),
    ("sensor poses inverted", False, True),
    ("both inverted", True, True),
)

#: a reading fits far better than another when its chi2 is this many times smaller
FACTOR = 100.0


class Reading(NamedTuple):
    """One reading of the data and how its closed form fits (``chi2_dof`` ~ 1 under the model)."""

    name: str
    robot_inverted: bool
    sensor_inverted: bool
    chi2_dof: float
    rms_rotation_deg: float
    rms_translation_mm: float


class Diagnosis(NamedTuple):
    """The readings of the data, best first, and the verdict."""

    setup: str
    readings: tuple[Reading, ...]
    noise_known: bool

    @property
    def best(self) -> Reading:
        return self.readings[0]

    def given(self) -> Reading:
        return next(r for r in self.readings if r.name == "as given")

    def inverted_fits(self) -> bool:
        """The one-side-inverted class fits and the data as given do not."""
        g, b = self.given(), self.best
        return (b.robot_inverted != b.sensor_inverted) and b.chi2_dof * FACTOR < g.chi2_dof

    def __str__(self) -> str:
        unit = "chi2/dof" if self.noise_known else "cost/dof (unit weights)"
        rows = [f"setup {self.setup}: readings of the data, best first ({unit}, RMS residuals)"]
        for r in self.readings:
            rows.append(
                f"  {r.name:22s} {r.chi2_dof:12.4g}   {r.rms_rotation_deg:9.4f} deg "
                f"{r.rms_translation_mm:10.3f} mm"
            )
        return "\n".join(rows)


@persistent_jit
def _score_absolute(A, B, noise, w):
    """Closed form (Shah) and residuals of ``A_i X = Z B_i`` for a stack of padded readings."""

    def one(A, B):
        X, Z = axzb.solve(A, B, "shah", weights=w)
        e = losses.absolute_residuals(X, Z, A, B)
        r = losses.whitened_residuals(jnp.zeros(12, A.dtype), X, Z, A, B, noise)
        return jnp.sum(w * jnp.sum(r.reshape(-1, 6) ** 2, -1)), e

    return jax.vmap(one)(A, B)


@persistent_jit
def _score_motions(A, B, noise, w):
    def one(A, B):
        X = axxb.solve(A, B, "park")  # the padding is identity motions: they add nothing
        e = losses.motion_residuals(X, A, B)
        r = losses.whitened_residuals(jnp.zeros(6, A.dtype), X, None, A, B, noise)
        return jnp.sum(w * jnp.sum(r.reshape(-1, 6) ** 2, -1)), e

    return jax.vmap(one)(A, B)


def _readings_of(problem: Problem):
    """``(A, B)`` stacks ``(4, N, 4, 4)`` of the four readings, in the setup's own map (numpy:
    no compilation per number of poses)."""
    R, S = np.asarray(problem.T_robot), np.asarray(problem.T_sensor)
    As, Bs = [], []
    for _, ri, si in READINGS:
        Rr = numpy_inverse(R) if ri else R
        Sr = numpy_inverse(S) if si else S
        if problem.setup in ("eye_to_hand", "motions"):
            A, B = Rr, Sr
        elif problem.setup == "eye_in_hand":
            A, B = Rr, numpy_inverse(Sr)
        else:
            A, B = Sr, numpy_inverse(Rr)
        As.append(A)
        Bs.append(B)
    return np.stack(As), np.stack(Bs)


def diagnose_problem(problem: Problem) -> Diagnosis:
    """:func:`diagnose` of a built problem (the noise model of its ``A``, ``B`` for every
    reading: the orders of magnitude between readings do not depend on propagating it exactly)."""
    A, B = _readings_of(problem)
    n = problem.n
    # padded to a size bucket (hecal.padding): one compiled score for nearby numbers of poses
    padded = [
        pad_measurements(a, b, problem.noise, np.ones(n, a.dtype), not problem.absolute)
        for a, b in zip(A, B, strict=True)
    ]
    A, B = np.stack([q[0] for q in padded]), np.stack([q[1] for q in padded])
    noise, w = padded[0][2], padded[0][3]
    score = _score_absolute if problem.absolute else _score_motions
    chi2, e = score(jnp.asarray(A), jnp.asarray(B), noise, jnp.asarray(w))
    chi2, e = np.asarray(chi2, np.float64), np.asarray(e, np.float64)[:, :n]
    p = 12 if problem.absolute else 6
    dof = max(6 * problem.n - p, 1)
    rot = np.rad2deg(np.sqrt(np.mean(np.sum(e[..., 3:] ** 2, -1), -1)))
    tr = 1e3 * np.sqrt(np.mean(np.sum(e[..., :3] ** 2, -1), -1))
    rows = [
        Reading(name, ri, si, float(c / dof), float(r), float(t))
        for (name, ri, si), c, r, t in zip(READINGS, chi2, rot, tr, strict=True)
    ]
    rows.sort(
        key=lambda r: (
            np.nan_to_num(r.chi2_dof, nan=np.inf),
            READINGS.index((r.name, r.robot_inverted, r.sensor_inverted)),
        )
    )
    return Diagnosis(problem.setup, tuple(rows), not bool(problem.noise.is_unspecified))


def diagnose(robot_poses, sensor_poses, setup: str = "eye_to_hand", noise=None) -> Diagnosis:
    """How each reading of the two pose stacks fits (see the module docstring).

    Args:
        robot_poses, sensor_poses: ``(N, 4, 4)`` as you would pass them to the builder of
            ``setup`` (``hecal.eye_to_hand``, ...).
        setup: one of ``hecal.problem.SETUPS``.
        noise: the ``NoiseModel`` of the poses as passed, or ``None`` (unit weights).

    Returns a :class:`Diagnosis`: ``str()`` of it is the table; ``inverted_fits()`` says whether
    the data fit only with one stack inverted.
    """
    return diagnose_problem(build(setup, robot_poses, sensor_poses, noise))


def convention_message(diag: Diagnosis) -> str:
    """The explanation of a diagnosis in which only a one-side-inverted reading fits."""
    robot, sensor = ARGUMENTS[diag.setup]
    g, b = diag.given(), diag.best
    fix = {
        "eye_to_hand": (
            f"the robot poses look like T_gripper_base (OpenCV's convention for eye-to-hand): "
            f"pass {robot} (their inverse); or the sensor is on the gripper (hecal.eye_in_hand)"
        ),
        "eye_in_hand": (
            f"the sensor poses look like T_target_cam (the camera in the target's frame): pass "
            f"{sensor} (their inverse); or the sensor is fixed and the target on the gripper "
            "(hecal.eye_to_hand); or the robot poses are T_gripper_base: pass their inverse"
        ),
        "robot_world": (
            f"the robot poses look like T_gripper_base (OpenCV's base2gripper): pass {robot}; or "
            f"the sensor poses are T_world_cam: pass {sensor}"
        ),
        "motions": "one of the two motion stacks is inverted (A_ij^-1 instead of A_ij): invert it",
    }[diag.setup]
    return (
        f"the data do not fit the {diag.setup} reading (chi2/dof {g.chi2_dof:.3g}, RMS residual "
        f"{g.rms_rotation_deg:.3g} deg / {g.rms_translation_mm:.3g} mm) but fit with the reading "
        f"{b.name} (chi2/dof {b.chi2_dof:.3g}, "
        f"{b.rms_rotation_deg:.3g} deg / {b.rms_translation_mm:.3g} mm): {fix}. "
        "(hecal.diagnose(...) prints the table of readings.)"
    )
