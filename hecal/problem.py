r"""A calibration problem: the poses as measured, the setup, and the noise carried through it.

Every estimator works on ``A_i X = Z B_i`` (absolute poses) or ``A_k X = X B_k`` (motions),
with right-perturbation noise on ``A`` and ``B`` (``hecal.ml.noise``). What a user measures is
something else: robot poses ``T_base_gripper`` and sensor poses ``T_cam_target`` (or
``T_cam_world``), whose noise was characterised on *those* poses. A :class:`Problem` keeps both:

* ``T_robot``, ``T_sensor`` and ``stated_noise``: exactly what was passed (the A part of the
  ``NoiseModel`` applies to the first argument, the robot, and the B part to the second, the
  sensor, whatever the setup);
* ``A``, ``B`` and ``noise``: what the estimators use, after the inversions the setup takes.

Each inversion maps the noise exactly: ``(T exp(xi))^-1 = T^-1 exp(-Ad_T xi)``, so the covariance of
the right perturbation of ``T^-1`` is ``Ad_T Sigma Ad_T^T`` (``hecal.ml.noise.inverted``). For
``eye_in_hand`` this matters: ``B = T_cam_target^-1`` and the inversion moves rotation noise into
translation through the lever arm of the target (1-3 m for a camera), which an isotropic noise
model on ``B`` would get wrong.

================  ==========================  ===========================  ======================
builder           (A_i, B_i)                  X                            Z
================  ==========================  ===========================  ======================
``eye_in_hand``   ``T_base_gripper``,         ``T_gripper_cam``            ``T_base_target``
                  ``T_cam_target^-1``         (OpenCV ``cam2gripper``)
``eye_to_hand``   ``T_base_gripper``,         ``T_gripper_target``         ``T_base_cam``
                  ``T_cam_target``            (the knee rig: ``T_h_e``)    (``T_r_c``)
``robot_world``   ``T_cam_world``,            ``T_world_base``             ``T_cam_gripper``
                  ``T_base_gripper^-1``       (OpenCV ``base2world``)      (OpenCV ``gripper2cam``)
``from_motions``  motions ``A_ij``, ``B_ij``  the X of ``A_ij X = X B_ij``  (none)
================  ==========================  ===========================  ======================

OpenCV's ``calibrateHandEye`` wants ``T_gripper_base`` in its robot slot for eye-to-hand; here the
robot poses are always the forward kinematics ``T_base_gripper`` (``hecal.calibrate`` notices the
other reading and says so: ``hecal.diagnose``).

Noise stated in the frame the pose is expressed in (a camera's depth noise along its optical
axis: ``NoiseModel.per_axis(..., frame_B="reference")``) is a left perturbation,
``exp(eta) T = T exp(Ad_{T^-1} eta)``; the builders turn it into the right perturbation with
``Ad_{T^-1}``, pose by pose.
"""

from __future__ import annotations

from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from hecal.data.timing import TIME_MODELS, TimeModel, build_time_model, unobservable_reason
from hecal.ml.noise import NoiseModel, inverted
from hecal.setups import ARGUMENTS, FRAMES, SETUP, SETUPS, setup_poses
from robocal import lie
from robocal.se3 import numpy_inverse

__all__ = [
    "Problem",
    "eye_in_hand",
    "eye_to_hand",
    "robot_world",
    "from_motions",
    "from_streams",
]

#: the largest translation (m) a pose may have: farther than any Earth-fixed coordinate (ECEF
#: radii are 6.4e6 m, UTM northings below 1e7 m); beyond it a value is corrupt (the 1e308 of a
#: damaged file overflows in the first product the solvers form) or in the wrong units
MAX_TRANSLATION = 1e8


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_magnitudes(T: np.ndarray, name: str) -> None:
    """Refuse poses whose translation exceeds :data:`MAX_TRANSLATION` or whose inverse (what
    the setups form) is not finite, naming the array and the first such pose (``ValueError``)."""
    T = np.asarray(T)
    with np.errstate(over="ignore", invalid="ignore"):
        big = np.abs(T[..., :3, 3]).max(axis=-1) > MAX_TRANSLATION
        bad = big | ~np.isfinite(numpy_inverse(T)).all(axis=(-2, -1))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        t = T[idx][:3, 3]
        raise ValueError(
            f"{name}: pose {idx} has translation {t.tolist()} m, beyond {MAX_TRANSLATION:.0e} m "
            "(farther than any Earth-fixed coordinate; its products overflow): a corrupt value "
            "or the wrong units. Remove or re-measure that pose."
        )


def working_dtype() -> np.dtype:
    """The floating dtype calibrations run in: float64 with ``jax_enable_x64``, else float32."""
    return np.dtype(jax.dtypes.canonicalize_dtype(np.float64))


def _promote(T: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Poses in ``dtype``. Poses of a narrower dtype (a float32 file under float64) are validated
    at their own precision (``robocal.lie.pose_tolerance``: 1e-4 for float32), so their rotations
    are projected onto SO(3) and their bottom rows set exactly: a change within that tolerance,
    and the working precision's checks and solvers then see exact rigid transforms."""
    if T.dtype == dtype:
        return T
    narrower = np.finfo(T.dtype).eps > np.finfo(dtype).eps
    T = T.astype(np.float64 if narrower else dtype)
    if narrower:
        U, _, Vt = np.linalg.svd(T[..., :3, :3])
        d = np.sign(np.linalg.det(U @ Vt))
        U[..., :, 2] *= d[..., None]
        T[..., :3, :3] = U @ Vt
        T[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return T.astype(dtype)


def _promote_noise(noise: NoiseModel, dtype: np.dtype) -> NoiseModel:
    """``noise`` with every floating field in ``dtype`` (``noise`` itself when it already is):
    a float32 model in a float64 calibration would give the solvers mixed structures."""
    fields = ("rot_A", "trans_A", "rot_B", "trans_B", "cov_A", "cov_B")
    values = {k: getattr(noise, k) for k in fields}
    if all(v is None or np.dtype(v.dtype) == dtype for v in values.values()):
        return noise
    # scalars as Python floats: weakly typed, as NoiseModel(rot_A=1e-4) has them, so that the
    # programs compiled for such a model serve this one
    cast = {
        k: None if v is None else (float(v) if np.ndim(v) == 0 else np.asarray(v, dtype))
        for k, v in values.items()
    }
    return NoiseModel(**cast, frame_A=noise.frame_A, frame_B=noise.frame_B)


@final
class Problem(eqx.Module):
    """Measured poses, their setup and noise, and the ``(A, B, noise)`` the estimators use.

    Build it with :func:`eye_in_hand`, :func:`eye_to_hand`, :func:`robot_world`,
    :func:`from_motions` or :func:`from_streams`; see the module docstring for the conventions.

    Attributes:
        A, B: ``(N, 4, 4)`` poses of ``A_i X = Z B_i`` (or motions of ``A_k X = X B_k``).
        noise: the noise on ``A`` and ``B`` (propagated through the setup's inversions).
        T_robot, T_sensor: the poses as passed to the builder.
        stated_noise: the noise as passed (A part: ``T_robot``, B part: ``T_sensor``).
        setup: one of ``SETUPS`` (static).
        t: ``(N,)`` robot-clock time of each pair (s) when built from streams, else ``None``.
        time_offset: sensor clock minus robot clock (s) used to pair streams, else ``None``.
        timing: the ``hecal.data.timing.TimeModel`` of a problem built with a time model (its
            ``A``, ``B`` are the pairs at the model's start), else ``None``.
    """

    A: Float[Array, "N 4 4"]
    B: Float[Array, "N 4 4"]
    noise: NoiseModel
    T_robot: Float[Array, "N 4 4"]
    T_sensor: Float[Array, "N 4 4"]
    stated_noise: NoiseModel
    setup: str = eqx.field(static=True)
    t: Float[Array, " N"] | None = None
    time_offset: float | None = eqx.field(static=True, default=None)
    timing: TimeModel | None = None

    def __check_init__(self):
        if self.setup not in SETUPS:
            raise ValueError(f"unknown setup {self.setup!r}; expected one of {', '.join(SETUPS)}.")
        if not all(_concrete(a) for a in (self.A, self.B)):
            return
        names = ARGUMENTS[self.setup]
        A, B = lie.check_pose_pairs(
            self.A, self.B, min_count=2 if self.setup == "motions" else 3, names=names
        )
        check_magnitudes(A, f"A ({names[0]} in the {self.setup} setup)")
        check_magnitudes(B, f"B ({names[1]} in the {self.setup} setup)")
        if np.ndim(self.A) != 3:
            raise ValueError(
                f"a Problem holds one calibration, poses of shape (N, 4, 4); got "
                f"{np.shape(self.A)}. For batches use the array layer "
                "(hecal.ml.refine.refine_batch)."
            )
        n = np.shape(self.A)[0]
        if all(_concrete(v) for v in jax.tree.leaves(self.noise)):
            self.noise.check(n)

    # ------------------------------------------------------------------------------ queries

    @property
    def n(self) -> int:
        """Number of pose pairs (or motion pairs)."""
        return int(self.A.shape[0])

    @property
    def absolute(self) -> bool:
        """``A_i X = Z B_i`` on absolute poses (every setup but ``"motions"``)."""
        return self.setup != "motions"

    @property
    def frames(self) -> tuple[str, str | None]:
        """Names of the frames of ``X`` and ``Z``, e.g. ``("T_gripper_target", "T_base_cam")``."""
        return FRAMES[self.setup]

    def pose_covariances(self):
        """``(cov_A, cov_B)``, each ``(N, 6, 6)``: the covariances of the right perturbations of
        ``A`` and ``B`` under :attr:`noise` (rad^2, m^2); ``(None, None)`` for unknown noise."""
        if bool(self.noise.is_unspecified):
            return None, None
        return self.noise.covariances(self.n, self.A.dtype)

    def subset(self, keep) -> Problem:
        """The problem restricted to the pose pairs where ``keep`` (bool ``(N,)`` or indices)."""
        idx = np.arange(self.n)[np.asarray(keep)]
        return build(
            self.setup,
            np.asarray(self.T_robot)[idx],
            np.asarray(self.T_sensor)[idx],
            _subset_noise(self.stated_noise, idx, self.n),
            t=None if self.t is None else np.asarray(self.t)[idx],
            time_offset=self.time_offset,
            timing=None if self.timing is None else self.timing.subset(idx),
        )

    def with_noise(self, noise: NoiseModel | None) -> Problem:
        """The same poses under another stated noise model."""
        return build(
            self.setup,
            self.T_robot,
            self.T_sensor,
            noise,
            t=self.t,
            time_offset=self.time_offset,
            timing=self.timing,
        )


def _subset_noise(noise: NoiseModel, idx: np.ndarray, n: int) -> NoiseModel:
    """The noise model of the measurements ``idx`` (per-measurement fields indexed)."""

    def sub(v, per_ndim):
        if v is None:
            return None
        v = np.asarray(v)
        return v[idx] if v.ndim == per_ndim and v.shape[0] == n else v

    return NoiseModel(
        rot_A=sub(noise.rot_A, 1),
        trans_A=sub(noise.trans_A, 1),
        rot_B=sub(noise.rot_B, 1),
        trans_B=sub(noise.trans_B, 1),
        cov_A=sub(noise.cov_A, 3),
        cov_B=sub(noise.cov_B, 3),
        frame_A=noise.frame_A,
        frame_B=noise.frame_B,
    )


# ---------------------------------------------------------------------------- noise propagation


def _side(noise: NoiseModel, which: str, T: np.ndarray) -> NoiseModel | np.ndarray:
    """One side's noise on the poses ``T`` as passed, as the right perturbation: either the
    scalar form (``NoiseModel`` fields kept, cheap shared whitening) or ``(N, 6, 6)``."""
    frame = getattr(noise, f"frame_{which}")
    full = getattr(noise, f"cov_{which}")
    if frame == "pose" and full is None:
        return None  # the scalar form applies as it is
    n = T.shape[0]
    S = np.asarray(noise.side_covariances(which, n, np.float64))
    if frame == "reference":  # exp(eta) T = T exp(Ad_{T^-1} eta)
        S = np.asarray(inverted(S, lie.inverse(jnp.asarray(T, jnp.float64))))
    return S


def _sym(S):
    S = np.asarray(S)
    return 0.5 * (S + np.swapaxes(S, -1, -2))


def _propagate(setup: str, T_robot: np.ndarray, T_sensor: np.ndarray, noise: NoiseModel):
    """The noise on ``(A, B)`` of ``setup`` from the noise stated on ``(T_robot, T_sensor)``."""
    if bool(noise.is_unspecified):
        return NoiseModel()
    dtype = T_robot.dtype
    n = T_robot.shape[0]

    def full(which, T):
        S = _side(noise, which, T)
        return np.asarray(noise.side_covariances(which, n, np.float64)) if S is None else S

    poses = {"robot": ("A", T_robot), "sensor": ("B", T_sensor)}
    kw = {}
    for out, (source, inverse) in (("A", SETUP[setup].A), ("B", SETUP[setup].B)):
        which, T = poses[source]
        if inverse:  # a right perturbation of T^-1 is Ad_T of the left one (module docstring)
            kw[f"cov_{out}"] = _sym(inverted(full(which, T), T.astype(np.float64))).astype(dtype)
            continue
        S = _side(noise, which, T)
        kw[f"rot_{out}"] = getattr(noise, f"rot_{which}")
        kw[f"trans_{out}"] = getattr(noise, f"trans_{which}")
        kw[f"cov_{out}"] = None if S is None else _sym(S).astype(dtype)
    as_measured = SETUP[setup].A == ("robot", False) and SETUP[setup].B == ("sensor", False)
    if as_measured and kw["cov_A"] is None and kw["cov_B"] is None:
        return noise  # both poses taken as they are, and neither side changes: nothing to carry
    return NoiseModel(**kw)


# ------------------------------------------------------------------------------------ builders


def build(setup, T_robot, T_sensor, noise=None, t=None, time_offset=None, timing=None) -> Problem:
    """The :class:`Problem` of ``setup`` from the poses and noise as measured (validated).

    Refused with ``ValueError`` naming the argument and the first bad pose: NaN or infinity, a
    translation beyond :data:`MAX_TRANSLATION`, a rotation that is not one. Poses and noise are
    then converted to :func:`working_dtype` (float32 input calibrates in float64 under
    ``jax_enable_x64``: :func:`_promote`)."""
    if setup not in SETUPS:
        raise ValueError(f"unknown setup {setup!r}; expected one of {', '.join(SETUPS)}.")
    names = ARGUMENTS[setup]
    T_robot, T_sensor = lie.check_pose_pairs(
        T_robot, T_sensor, min_count=2 if setup == "motions" else 3, names=names
    )
    for T, name in zip((T_robot, T_sensor), names, strict=True):
        check_magnitudes(T, name)
    # every pose and the noise in the working dtype: float32 input with x64 on would otherwise
    # meet float64 noise and tolerances deep inside the solvers
    dtype = working_dtype()
    T_robot, T_sensor = _promote(T_robot, dtype), _promote(T_sensor, dtype)
    noise = NoiseModel() if noise is None else noise
    if not isinstance(noise, NoiseModel):
        raise TypeError(
            f"noise must be a hecal.NoiseModel, got {type(noise).__name__}: e.g. "
            "hecal.NoiseModel(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=5e-3) (rad, m; A = "
            f"{names[0]}, B = {names[1]})."
        )
    noise = _promote_noise(noise, dtype)
    if T_robot.ndim == 3:
        noise.check(T_robot.shape[0], need_full_rank=False)
    A, B = setup_poses(setup, T_robot, T_sensor, numpy_inverse)
    prop = _propagate(setup, T_robot, T_sensor, noise) if T_robot.ndim == 3 else noise
    return Problem(
        A=jnp.asarray(A),
        B=jnp.asarray(B),
        noise=prop,
        T_robot=jnp.asarray(T_robot),
        T_sensor=jnp.asarray(T_sensor),
        stated_noise=noise,
        setup=setup,
        t=None if t is None else jnp.asarray(t),
        time_offset=time_offset,
        timing=timing,
    )


def eye_in_hand(
    T_base_gripper: Float[Array, "N 4 4"],
    T_cam_target: Float[Array, "N 4 4"],
    noise: NoiseModel | None = None,
) -> Problem:
    """Camera on the gripper, target fixed in the world.

    ``T_base_gripper``: robot forward kinematics (OpenCV ``R_gripper2base, t_gripper2base``).
    ``T_cam_target``: the target seen by the camera (OpenCV ``R_target2cam, t_target2cam``).
    ``noise``: ``NoiseModel`` whose A part is the noise of ``T_base_gripper`` and B part that of
    ``T_cam_target``, as measured (rad, m); ``None`` = unknown noise.

    ``A = T_base_gripper``, ``B = T_cam_target^-1`` with the noise of ``B`` propagated through
    the inversion; ``X = T_gripper_cam`` (OpenCV's ``cam2gripper``), ``Z = T_base_target``.
    """
    return build("eye_in_hand", T_base_gripper, T_cam_target, noise)


def eye_to_hand(
    T_base_gripper: Float[Array, "N 4 4"],
    T_cam_target: Float[Array, "N 4 4"],
    noise: NoiseModel | None = None,
) -> Problem:
    """Camera (tracker) fixed in the world, target (marker cluster) on the gripper: the knee rig.

    ``T_base_gripper``: robot forward kinematics ``T_r_h`` (not OpenCV's ``T_gripper_base``).
    ``T_cam_target``: the marker cluster seen by the tracker, ``T_c_e``.
    ``noise``: A part on ``T_base_gripper``, B part on ``T_cam_target`` (rad, m).

    ``A = T_base_gripper``, ``B = T_cam_target`` unchanged: ``X = T_gripper_target``
    (``T_h_e``), ``Z = T_base_cam`` (``T_r_c``).
    """
    return build("eye_to_hand", T_base_gripper, T_cam_target, noise)


def robot_world(
    T_base_gripper: Float[Array, "N 4 4"],
    T_cam_world: Float[Array, "N 4 4"],
    noise: NoiseModel | None = None,
) -> Problem:
    """OpenCV's robot-world / hand-eye problem (``cv2.calibrateRobotWorldHandEye``).

    ``T_base_gripper``: robot forward kinematics (OpenCV passes its inverse, ``R_base2gripper``).
    ``T_cam_world``: the world target seen by the camera (OpenCV ``R_world2cam``).
    ``noise``: A part on ``T_base_gripper``, B part on ``T_cam_world`` (rad, m).

    ``A = T_cam_world``, ``B = T_base_gripper^-1`` (OpenCV's own A and B, the robot's noise
    propagated through the inversion): ``X = T_world_base`` (``base2world``) and
    ``Z = T_cam_gripper`` (``gripper2cam``).
    """
    return build("robot_world", T_base_gripper, T_cam_world, noise)


def from_motions(
    A: Float[Array, "K 4 4"], B: Float[Array, "K 4 4"], noise: NoiseModel | None = None
) -> Problem:
    """``A_k X = X B_k`` on given motion pairs (robot motions ``A_k``, sensor motions ``B_k``).

    Each pair is treated as an independent measurement with the noise model's covariance. For
    motions derived from absolute poses, build the absolute problem instead (the motions share
    poses and are correlated; ``hecal.ml.losses`` explains why the absolute form is exact ML).
    """
    return build("motions", A, B, noise)


def from_streams(
    t_robot,
    T_base_gripper,
    t_sensor,
    T_sensor,
    setup: str = "eye_to_hand",
    noise: NoiseModel | None = None,
    time_offset: float | str | None = None,
    max_gap: float | None = None,
    *,
    time_model: str | None = None,
    on_unobservable: str = "raise",
) -> Problem:
    """Pair two timestamped pose streams and build the problem of ``setup``.

    Without ``time_model`` the robot stream is interpolated on SE(3) (geodesic,
    ``hecal.data.pairing.pair_streams``) at each sensor sample with ``time_offset`` taken as known.
    With ``time_model="offset"`` or ``"offset+drift"`` the faster stream is interpolated by a C1
    spline at the slower stream's corrected instants and ``hecal.calibrate`` estimates the offset
    (and the drift) with X and Z (``hecal.data.timing``); ``time_offset`` is then the start.

    ``t_robot``, ``T_base_gripper``: robot times (s, robot clock) and forward kinematics.
    ``t_sensor``, ``T_sensor``: sensor times (s, sensor clock) and poses (``T_cam_target`` or
    ``T_cam_world``).
    ``time_offset``: sensor clock minus robot clock, in s: an event at robot time ``t`` is
    stamped ``t + time_offset`` by the sensor, so sensor sample ``t_s`` is paired with
    the robot at ``t_s - time_offset``. ``"auto"`` estimates it by cross-correlating
    angular speeds (``hecal.data.pairing.estimate_time_offset``, whose own offset has the
    opposite sign: it is what is added to sensor stamps). Default: 0 without a time
    model, ``"auto"`` with one.
    ``max_gap``: robot gaps longer than this (s) are not interpolated across.
    ``time_model``: ``None`` (the offset is known), ``"offset"`` or ``"offset+drift"``
    (``hecal.data.timing.TIME_MODELS``): estimated by ``hecal.calibrate``, whose
    ``Estimate`` carries ``time_offset``, ``clock_drift`` and their standard deviations. The
    sensor stamps an event at robot time ``t`` as ``t + offset + drift (t - t_robot[0])``.
    ``on_unobservable``: with a time model, data that cannot determine the offset (stop-and-go,
    constant angular speed: ``hecal.data.timing.unobservable_reason``) raise
    ``hecal.TimingNotObservableError`` naming the reason (``"raise"``), or, with
    ``"fix"`` and a numeric ``time_offset``, are paired at that offset, kept fixed
    (``time_model`` of the estimate ``"fixed"``), with a ``hecal.NotIdentifiableWarning``.
    """
    from hecal.data.pairing import estimate_time_offset, pair_streams
    from hecal.errors import NotIdentifiableWarning, TimingNotObservableError

    if time_model is None:
        time_offset = 0.0 if time_offset is None else time_offset
    elif time_offset is None:
        time_offset = "auto"
    if isinstance(time_offset, str) and time_offset != "auto":
        raise ValueError(f"time_offset={time_offset!r}: give seconds or 'auto'.")
    if time_model is None:
        if time_offset == "auto":
            # estimate_time_offset's offset is added to the sensor stamps: minus ours
            time_offset = -float(
                estimate_time_offset(t_robot, T_base_gripper, t_sensor, T_sensor).offset
            )
        paired = pair_streams(
            t_robot,
            T_base_gripper,
            t_sensor,
            T_sensor,
            time_offset=-float(time_offset),
            max_gap=max_gap,
        )
        return build(setup, paired.A, paired.B, noise, t=paired.t, time_offset=float(time_offset))

    if time_model not in TIME_MODELS:
        raise ValueError(f"time_model={time_model!r}; use None or one of {', '.join(TIME_MODELS)}.")
    if setup not in SETUPS or setup == "motions":
        raise ValueError(
            f"setup={setup!r} with a time model: the time model pairs absolute poses; use one of "
            "eye_in_hand, eye_to_hand, robot_world."
        )
    if on_unobservable not in ("raise", "fix"):
        raise ValueError(f"on_unobservable={on_unobservable!r}; use 'raise' or 'fix'.")
    auto = time_offset == "auto"
    if on_unobservable == "fix" and auto:
        raise ValueError(
            "on_unobservable='fix' needs the offset to fix: pass time_offset=<seconds> (sensor "
            "clock minus robot clock) instead of 'auto'."
        )
    noise_for_test = NoiseModel() if noise is None else noise
    reason = None
    if auto:
        # Before the cross-correlation: a flat angular speed leaves it nothing to align, and
        # stop-and-go data nothing to determine; the sensor stamps stand for the pair instants
        # here (the offset is what is not known yet).
        reason = unobservable_reason(t_robot, T_base_gripper, t_sensor, noise_for_test)
        if reason is None:
            time_offset = -float(
                estimate_time_offset(t_robot, T_base_gripper, t_sensor, T_sensor).offset
            )
    if reason is None:
        model = build_time_model(
            t_robot,
            T_base_gripper,
            t_sensor,
            T_sensor,
            time_model,
            float(time_offset),
            max_gap=max_gap,
            noise=noise,
        )
        t_pairs = np.asarray(_robot_times_jit(model, model.params(*model.start)))
        reason = unobservable_reason(
            t_robot, T_base_gripper, t_pairs, noise_for_test, check_speed=False
        )
    if reason is not None:
        kind, why = reason
        if on_unobservable == "raise":
            raise TimingNotObservableError(
                f"hecal.from_streams: {why}. Record motion that speeds up and slows down while "
                "both streams sample it, or fix the offset at a known value: "
                "time_offset=<seconds>, on_unobservable='fix'.",
                kind=kind,
            )
        import warnings

        warnings.warn(
            f"hecal.from_streams: {why}; the time offset is fixed at the given "
            f"{1e3 * float(time_offset):.3f} ms (not estimated).",
            NotIdentifiableWarning,
            stacklevel=2,
        )
        model = build_time_model(
            t_robot,
            T_base_gripper,
            t_sensor,
            T_sensor,
            "fixed",
            float(time_offset),
            max_gap=max_gap,
            noise=noise,
        ).fixed(why)
    phi = model.params(*model.start)
    T_r, T_s = (np.asarray(T) for T in _streams_jit(model, phi))
    return build(
        setup,
        T_r,
        T_s,
        noise,
        t=np.asarray(_robot_times_jit(model, phi)),
        time_offset=float(time_offset),
        timing=model,
    )


# one compiled program per shape, where op-by-op dispatch would compile every small op
_streams_jit = jax.jit(lambda model, phi: model.streams(phi))
_robot_times_jit = jax.jit(lambda model, phi: model.robot_times(phi))
