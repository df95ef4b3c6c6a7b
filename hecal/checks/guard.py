r"""Which reading of the data fits: the convention guard behind ``hecal.calibrate``.

The most reported hand-eye mistake is a pose stack passed inverted (OpenCV wants
``T_gripper_base`` in its robot slot for eye-to-hand, a camera driver reports ``T_target_cam``
instead of ``T_cam_target``) or the wrong setup (eye-in-hand for eye-to-hand); close behind come
files read with the wrong units or quaternion order, and the two files exchanged. Such data still
give a closed-form answer, just a wrong one. Each reading of the same measurements is a
different equation (robot poses ``R_i``, sensor poses ``S_i`` as passed, the setup's map
``(A, B) = map(R, S)`` applied after the reading's change):

=============================================  ==============================================
reading (kind)                                 poses the setup's map is applied to
=============================================  ==============================================
as given (convention)                          ``(R_i, S_i)``
robot / sensor / both inverted (convention)    ``(R_i^-1, S_i)``, ``(R_i, S_i^-1)``,
                                               ``(R_i^-1, S_i^-1)``
robot and sensor swapped (swap)                ``(S_i, R_i)``
robot / sensor / both translations in mm       ``t / 1000`` on that stack (a file in mm read as
                                               m), units
robot / sensor translations in m, read as mm   ``1000 t`` on that stack (a file in m read as
                                               mm), units
robot / sensor / both quaternions wxyz / xyzw  each rotation rebuilt from the four numbers of
                                               its quaternion read in the other order (absolute
                                               poses only), quaternion
=============================================  ==============================================

Inverting both sides maps ``A X = Z B`` to ``A^-1 Z = X B^-1``: the same fit with X and Z
exchanged. So the four convention readings form two classes the data can tell apart, {as given,
both inverted} and {robot inverted, sensor inverted}: when the second class fits, either stack
may be the inverted one (for eye-to-hand input, that is also "the setup is eye-in-hand"), and the
message names both. Each reading is scored by the whitened residuals of its closed form (Shah for
absolute poses, Park for motions; the noise model of the problem, or unit weights with unknown
noise): under the stated model ``chi2 / dof`` is about 1, a wrong reading makes it orders of
magnitude larger. :meth:`Diagnosis.alternative` is the best reading outside the data's own class
that fits :data:`FACTOR` times better. Dividing translations by 1000 shrinks any translation misfit
a millionfold, outliers and a poor closed form included, so a units reading counts only where its
translation rows stay at the noise (their chi2 above its ``P_SHRINK`` quantile): translations
really in mm do.

The swap is the exception. ``A_i X = Z B_i`` with the stacks exchanged is ``B_i X^-1 = Z^-1 A_i``
(and the like for every setup): the same equation, so the two readings fit the geometry exactly
equally and differ only in which stack the noise model is attached to. No factor of 100 can
appear, and a closed form's chi-square (inflated by its unweighted fit) cannot tell; the swap's
row is in the table for reference, and ``hecal.calibrate`` decides it from the maximum-likelihood
fits of both (:func:`swapped_problem`), where the data can tell: when the noise of the two stacks
differs enough for the lever arm of ``X`` to show it, and no other reading of the noise (either
stack's noise in its other frame) fits as well. With equal noise on both, or unknown noise, no fit
can.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hecal.closed_form import axxb, axzb
from hecal.ml import losses
from hecal.ml.padding import pad_measurements
from hecal.problem import Problem, build
from hecal.setups import ARGUMENTS
from robocal.programs import persistent_jit
from robocal.se3 import numpy_inverse

__all__ = [
    "Reading",
    "Diagnosis",
    "Hypothesis",
    "diagnose",
    "READINGS",
    "HYPOTHESES",
    "reading_poses",
    "swapped_problem",
]

#: the convention readings of a pair of pose stacks: (name, robot inverted, sensor inverted)
READINGS: tuple[tuple[str, bool, bool], ...] = (
    ("as given", False, False),
    ("robot poses inverted", True, False),
    ("sensor poses inverted", False, True),
    ("both inverted", True, True),
)

#: the readings that fit exactly as the data as given do (A X = Z B and A^-1 Z = X B^-1)
GIVEN_CLASS = ("as given", "both inverted")

#: a reading fits far better than another when its chi2 is this many times smaller
FACTOR = 100.0
#: a units reading whose translation rows' chi2 has a lower-tail p-value below this does not fit
#: (:meth:`Diagnosis.alternative`): it shrinks the residuals instead
P_SHRINK = 1e-3


class Hypothesis(NamedTuple):
    """One reading of the passed stacks: what is changed before the setup's map.

    ``robot_scale`` / ``sensor_scale`` multiply the translations as passed; ``robot_quat`` /
    ``sensor_quat`` name the quaternion order a file really has when it was read in the other
    one (``None``: read right).
    """

    name: str
    kind: str  # "convention", "swap", "units" or "quaternion"
    robot_inverted: bool = False
    sensor_inverted: bool = False
    swapped: bool = False
    robot_scale: float = 1.0
    sensor_scale: float = 1.0
    robot_quat: str | None = None
    sensor_quat: str | None = None


def _hypotheses() -> tuple[Hypothesis, ...]:
    out = [Hypothesis(name, "convention", ri, si) for name, ri, si in READINGS]
    out.append(Hypothesis("robot and sensor swapped", "swap", swapped=True))
    for who, key in (("robot", "robot_scale"), ("sensor", "sensor_scale")):
        out.append(Hypothesis(f"{who} translations in mm", "units", **{key: 1e-3}))
        out.append(Hypothesis(f"{who} translations in m, read as mm", "units", **{key: 1e3}))
    # Both files in mm (one units option for both, as on the command line) scale the whole
    # geometry: it still fits, but the translation residuals are 1000 times the stated noise.
    out.append(Hypothesis("both translations in mm", "units", robot_scale=1e-3, sensor_scale=1e-3))
    for order, other in (("wxyz", "xyzw"), ("xyzw", "wxyz")):
        for who, kw in (
            ("robot", {"robot_quat": order}),
            ("sensor", {"sensor_quat": order}),
            ("both", {"robot_quat": order, "sensor_quat": order}),
        ):
            out.append(
                Hypothesis(f"{who} quaternions {order}, read as {other}", "quaternion", **kw)
            )
    return tuple(out)


#: every reading the guard scores, in the order of its table's ties
HYPOTHESES: tuple[Hypothesis, ...] = _hypotheses()
_BY_NAME = {h.name: h for h in HYPOTHESES}


class Reading(NamedTuple):
    """One reading of the data and how its closed form fits (``chi2_dof`` ~ 1 under the model)."""

    name: str
    robot_inverted: bool
    sensor_inverted: bool
    chi2_dof: float
    rms_rotation_deg: float
    rms_translation_mm: float
    kind: str = "convention"
    #: chi2 of the translation rows alone (the first three whitened rows of each pose, by the
    #: Cholesky factor's order: translation first) per their ``3 N - p / 2`` degrees of freedom
    chi2_translation_dof: float = float("nan")


class Diagnosis(NamedTuple):
    """The readings of the data, best first, and the verdict (``dof_translation``: the degrees
    of freedom of each reading's translation rows)."""

    setup: str
    readings: tuple[Reading, ...]
    noise_known: bool
    dof_translation: int = 1

    @property
    def best(self) -> Reading:
        return self.readings[0]

    def given(self) -> Reading:
        return next(r for r in self.readings if r.name == "as given")

    def reading(self, name: str) -> Reading:
        """The row of the reading ``name`` (one of :data:`HYPOTHESES`)."""
        return next(r for r in self.readings if r.name == name)

    def inverted_fits(self) -> bool:
        """The one-side-inverted class fits and the data as given do not."""
        g, b = self.given(), self.best
        return (b.robot_inverted != b.sensor_inverted) and b.chi2_dof * FACTOR < g.chi2_dof

    def alternative(self) -> Reading | None:
        """The best reading outside the data's own class (:data:`GIVEN_CLASS`) and other than
        the swap, when its ``chi2`` is :data:`FACTOR` times below that of the data as given;
        else ``None``. A units reading must also leave its translation rows at the noise
        (:func:`_shrinks`): dividing every translation by 1000 shrinks any translation misfit
        (outliers included) a millionfold, which is no fit."""
        g = self.given()
        for r in self.readings:
            if r.name in GIVEN_CLASS or r.kind == "swap":
                continue
            if _shrinks(r, self.noise_known, self.dof_translation):
                continue
            return r if r.chi2_dof * FACTOR < g.chi2_dof else None
        return None

    def __str__(self) -> str:
        unit = "chi2/dof" if self.noise_known else "cost/dof (unit weights)"
        rows = [f"setup {self.setup}: readings of the data, best first ({unit}, RMS residuals)"]
        for r in self.readings:
            note = (
                "  (fits only by shrinking the translations)"
                if _shrinks(r, self.noise_known, self.dof_translation)
                else ""
            )
            rows.append(
                f"  {r.name:38s} {r.chi2_dof:12.4g}   {r.rms_rotation_deg:9.4f} deg "
                f"{r.rms_translation_mm:10.3f} mm{note}"
            )
        return "\n".join(rows)


@persistent_jit
def _score_absolute(A, B, noise, w):
    """Closed form (Shah) and residuals of ``A_i X = Z B_i`` for a stack of padded readings."""

    def one(A, B):
        X, Z = axzb.solve(A, B, "shah", weights=w)
        e = losses.absolute_residuals(X, Z, A, B)
        r = losses.whitened_residuals(jnp.zeros(12, A.dtype), X, Z, A, B, noise).reshape(-1, 6)
        # the first three whitened rows are the translation's alone (Cholesky, translation first)
        return jnp.sum(w * jnp.sum(r**2, -1)), jnp.sum(w * jnp.sum(r[:, :3] ** 2, -1)), e

    return jax.vmap(one)(A, B)


@persistent_jit
def _score_motions(A, B, noise, w):
    def one(A, B):
        X = axxb.solve(A, B, "park")  # the padding is identity motions: they add nothing
        e = losses.motion_residuals(X, A, B)
        r = losses.whitened_residuals(jnp.zeros(6, A.dtype), X, None, A, B, noise).reshape(-1, 6)
        return jnp.sum(w * jnp.sum(r**2, -1)), jnp.sum(w * jnp.sum(r[:, :3] ** 2, -1)), e

    return jax.vmap(one)(A, B)


#: the compiled programs of the guard (one per size bucket of ``hecal.ml.padding``)
PROGRAMS = (_score_absolute, _score_motions)


def _shrinks(r: Reading, noise_known: bool, dof_translation: int) -> bool:
    """Whether a units reading fits only by shrinking every translation residual: its
    translation rows far below their distribution (lower-tail p-value under :data:`P_SHRINK`),
    as translation outliers or a poorly fitted closed form divided by 1000 give, where
    translations really in mm fit at the noise. (Unknown noise: never; the table leaves out
    the one units reading that shrinks everything, "both translations in mm".)"""
    if r.kind != "units" or not noise_known:
        return False
    from scipy.special import chdtr  # the chi-square distribution function

    return bool(chdtr(dof_translation, r.chi2_translation_dof * dof_translation) < P_SHRINK)


def _hypotheses_of(problem: Problem) -> tuple[Hypothesis, ...]:
    # the quaternion readings rebuild a file's rotations; motions were not read from one
    return tuple(h for h in HYPOTHESES if problem.absolute or h.kind != "quaternion")


def _requat(T: np.ndarray, order: str) -> np.ndarray:
    """Poses whose rotations were built from quaternions in ``order`` read in the other order,
    rebuilt in ``order``: the four numbers of the file (``q`` and ``-q`` give one rotation, so
    the sign the reader chose does not matter), read as they were meant."""
    from hecal.data.io import matrix_to_quat, quat_to_matrix

    read = "xyzw" if order == "wxyz" else "wxyz"
    out = np.array(T, dtype=np.float64)
    out[..., :3, :3] = quat_to_matrix(matrix_to_quat(out[..., :3, :3], read), order)
    return out


def _map(setup: str, R: np.ndarray, S: np.ndarray):
    if setup in ("eye_to_hand", "motions"):
        return R, S
    if setup == "eye_in_hand":
        return R, numpy_inverse(S)
    return S, numpy_inverse(R)  # robot_world


def _apply(h: Hypothesis, setup: str, R: np.ndarray, S: np.ndarray):
    """``(A, B)`` of the reading ``h`` of the passed stacks ``R`` (robot), ``S`` (sensor)."""
    R, S = np.array(R), np.array(S)
    if h.robot_quat is not None:
        R = _requat(R, h.robot_quat).astype(R.dtype)
    if h.sensor_quat is not None:
        S = _requat(S, h.sensor_quat).astype(S.dtype)
    R[..., :3, 3] *= h.robot_scale
    S[..., :3, 3] *= h.sensor_scale
    R = numpy_inverse(R) if h.robot_inverted else R
    S = numpy_inverse(S) if h.sensor_inverted else S
    if h.swapped:
        R, S = S, R
    return _map(setup, R, S)


def reading_poses(problem: Problem, name: str):
    """``(A, B)`` (numpy ``(N, 4, 4)``) of ``problem``'s poses under the reading ``name``."""
    return _apply(_BY_NAME[name], problem.setup, problem.T_robot, problem.T_sensor)


def swapped_problem(problem: Problem) -> Problem:
    """``problem`` with its two stacks exchanged: the first as the sensor's, the second as the
    robot's, the stated noise kept with its roles (its A part is the robot's, now the second
    stack's). Its maximum-likelihood fit against ``problem``'s is how ``hecal.calibrate``
    tells swapped inputs (module docstring)."""
    return build(
        problem.setup,
        np.asarray(problem.T_sensor),
        np.asarray(problem.T_robot),
        problem.stated_noise,
    )


def diagnose_problem(problem: Problem) -> Diagnosis:
    """:func:`diagnose` of a built problem (the noise model of its ``A``, ``B`` for every
    reading: the orders of magnitude between readings do not depend on propagating it exactly)."""
    hyps = _hypotheses_of(problem)
    R, S = np.asarray(problem.T_robot), np.asarray(problem.T_sensor)
    n = problem.n
    # padded to a size bucket (hecal.ml.padding): one compiled score for nearby numbers of poses
    stacks = [_apply(h, problem.setup, R, S) for h in hyps]
    A, B = np.stack([a for a, _ in stacks]), np.stack([b for _, b in stacks])
    # the noise and weights padded once; every reading's stacks the same way, at once
    _, _, noise, w = pad_measurements(A[0], B[0], problem.noise, np.ones(n, A.dtype))
    m = w.shape[0] - n
    if m:
        if problem.absolute:  # copies of the first measurement at weight zero
            fill_A, fill_B = A[:, :1], B[:, :1]
        else:  # identity motions, which the closed forms of motions leave out
            fill_A = fill_B = np.broadcast_to(np.eye(4, dtype=A.dtype), (len(hyps), 1, 4, 4))
        A = np.concatenate([A, np.repeat(fill_A, m, axis=1)], axis=1)
        B = np.concatenate([B, np.repeat(fill_B, m, axis=1)], axis=1)
    score = _score_absolute if problem.absolute else _score_motions
    chi2, chi2_t, e = score(jnp.asarray(A), jnp.asarray(B), noise, jnp.asarray(w))
    chi2, chi2_t = np.asarray(chi2, np.float64), np.asarray(chi2_t, np.float64)
    e = np.asarray(e, np.float64)[:, :n]
    p = 12 if problem.absolute else 6
    dof = max(6 * problem.n - p, 1)
    dof_t = max(3 * problem.n - p // 2, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        rot = np.rad2deg(np.sqrt(np.mean(np.sum(e[..., 3:] ** 2, -1), -1)))
        tr = 1e3 * np.sqrt(np.mean(np.sum(e[..., :3] ** 2, -1), -1))
    rows = [
        Reading(
            h.name,
            h.robot_inverted,
            h.sensor_inverted,
            float(c / dof),
            float(r),
            float(t),
            h.kind,
            float(ct / dof_t),
        )
        for h, c, ct, r, t in zip(hyps, chi2, chi2_t, rot, tr, strict=True)
    ]
    known = not bool(problem.noise.is_unspecified)
    if not known:
        # both files' translations scaled is the same geometry, scaled: with unit weights it
        # only shrinks the translation residuals, so it would top the table of any data
        rows = [r for r in rows if r.name != "both translations in mm"]
    order = {h.name: k for k, h in enumerate(hyps)}
    # readings that fit only by shrinking the translations rank after those that fit
    rows.sort(
        key=lambda r: (
            _shrinks(r, known, dof_t),
            np.nan_to_num(r.chi2_dof, nan=np.inf),
            order[r.name],
        )
    )
    return Diagnosis(problem.setup, tuple(rows), known, dof_t)


def diagnose(robot_poses, sensor_poses, setup: str = "eye_to_hand", noise=None) -> Diagnosis:
    """How each reading of the two pose stacks fits (see the module docstring).

    ``robot_poses``, ``sensor_poses``: ``(N, 4, 4)`` as you would pass them to the builder of
    ``setup`` (``hecal.eye_to_hand``, ...).
    ``setup``: one of ``hecal.setups.SETUPS``.
    ``noise``: the ``NoiseModel`` of the poses as passed, or ``None`` (unit weights).

    Returns a :class:`Diagnosis`: ``str()`` of it is the table; ``inverted_fits()`` says whether
    the data fit only with one stack inverted, ``alternative()`` names any reading that fits
    far better than the data as given.
    """
    return diagnose_problem(build(setup, robot_poses, sensor_poses, noise))


def _fit_words(r: Reading) -> str:
    return (
        f"chi2/dof {r.chi2_dof:.3g}, {r.rms_rotation_deg:.3g} deg / {r.rms_translation_mm:.3g} mm"
    )


def convention_message(diag: Diagnosis, reading: Reading | None = None) -> str:
    """The explanation of a diagnosis in which only ``reading`` (default: the best) fits: a
    one-side-inverted reading, wrong units or a wrong quaternion order, each with its fix."""
    b = diag.best if reading is None else reading
    g = diag.given()
    head = (
        f"the data do not fit the {diag.setup} reading ({_fit_words(g)} RMS residual) but fit "
        f"with the reading {b.name} ({_fit_words(b)})"
    )
    tail = " (hecal.diagnose(...) prints the table of readings.)"
    if b.kind == "units":
        return f"{head}: {_units_fix(_BY_NAME[b.name], diag.setup)}.{tail}"
    if b.kind == "quaternion":
        return f"{head}: {_quaternion_fix(_BY_NAME[b.name], diag.setup)}.{tail}"
    robot, sensor = ARGUMENTS[diag.setup]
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
    return f"{head}: {fix}.{tail}"


def _stacks(setup: str, robot: bool, sensor: bool) -> str:
    robot_name, sensor_name = ARGUMENTS[setup]
    names = [f"the robot poses ({robot_name})"] * robot + [
        f"the sensor poses ({sensor_name})"
    ] * sensor
    return " and ".join(names)


def _units_fix(h: Hypothesis, setup: str) -> str:
    scale = h.robot_scale if h.robot_scale != 1.0 else h.sensor_scale
    which = _stacks(setup, h.robot_scale != 1.0, h.sensor_scale != 1.0)
    if scale < 1.0:
        return (
            f"the translations of {which} look like millimetres read as metres (1000 times too "
            "large). Give every pose in metres: read the file with units='mm' "
            "(hecal.data.io.read_pose_csv / read_pose_json / read_pose_numpy; hecal calibrate "
            "--units mm, which applies to both files), or divide those translations by 1000"
        )
    return (
        f"the translations of {which} look like metres read as millimetres (1000 times too "
        "small). Give every pose in metres: read that file with units='m' (the default), or "
        "multiply those translations by 1000"
    )


def _quaternion_fix(h: Hypothesis, setup: str) -> str:
    order = h.robot_quat or h.sensor_quat
    read = "xyzw" if order == "wxyz" else "wxyz"
    first = "scalar first" if order == "wxyz" else "scalar last"
    which = _stacks(setup, h.robot_quat is not None, h.sensor_quat is not None)
    return (
        f"the rotations of {which} fit when their quaternions are read as {order} ({first}) "
        f"instead of {read}: read the file with quat_order='{order}' (hecal.data.io.read_pose_csv; "
        f"hecal calibrate --quat-order {order}, which applies to both files)"
    )


def swap_message(setup: str, chi2_given: float, chi2_swapped: float, dof: int) -> str:
    """The explanation of a maximum-likelihood fit that holds only with the two stacks
    exchanged (:func:`swapped_problem`), with the fix."""
    robot, sensor = ARGUMENTS[setup]
    return (
        f"the data fit their noise model only with the robot and sensor poses swapped: the "
        f"maximum-likelihood chi2 is {chi2_given:.4g} as given and {chi2_swapped:.4g} swapped, "
        f"for {dof} degrees of freedom (the two readings are the same equation with X and Z "
        "inverted; only the noise model, whose A part is the robot's and B part the sensor's, "
        f"tells them apart). Swap the two arguments: {robot} (robot) first, {sensor} (sensor) "
        "second (hecal calibrate: exchange the --robot and --tracker files); or, if the files "
        "are right, check that the noise model's A part is the robot's and its B part the "
        "sensor's."
    )
