"""Noise model of the measured poses: rotation and translation standard deviations on A and B.

Convention (the same as ``hecal.data.synthetic``): every measured pose is the true pose perturbed
on the right by a zero-mean Gaussian tangent vector in jaxlie order (translation first),

    A_k = A_k_true @ exp(a_k),   a_k ~ N(0, Sigma_A_k),   Sigma_A_k = diag(trans_A^2 I3, rot_A^2 I3)
    B_k = B_k_true @ exp(b_k),   b_k ~ N(0, Sigma_B_k),   Sigma_B_k = diag(trans_B^2 I3, rot_B^2 I3)

so the translation noise is expressed in the measured frame (the tool frame of ``A_k = T_r_h``,
the marker frame of ``B_k = T_c_e``). Standard deviations are in radians and metres, scalars or one
value per measurement (shape ``(N,)``). Full per-measurement 6x6 covariances can be given instead
(``NoiseModel.from_covariances``), e.g. for a pose stack that was inverted before use
(``inverted``: ``B^-1 = B_true^-1 exp(-Ad_B b)``).

A model whose standard deviations are all zero means *unknown noise*: the losses then weight
rotation (rad) and translation (m) residuals equally and ``hecal.calibrate`` estimates one common
variance factor from the residuals (the classic ``s^2 = 2 cost / (M - p)``).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float

__all__ = ["NoiseModel", "inverted", "FRAMES"]

#: frames a noise model can be stated in: ``"pose"``, the right perturbation
#: ``T exp(xi)`` (in the frame of the measured object: the gripper for ``T_base_gripper``, the
#: target for ``T_cam_target``); ``"reference"``, the left perturbation ``exp(eta) T`` (in the
#: frame the pose is expressed in: the base, the camera). ``hecal.Problem``'s builders turn a
#: ``"reference"`` model into the right perturbation, pose by pose.
FRAMES = ("pose", "reference")

# Standard deviations above these are almost certainly given in degrees / millimetres.
_MAX_ROT_STD = 1.0  # rad
_MAX_TRANS_STD = 1.0  # m
# Above these the value is legal but unusual for a pose sensor; warn.
_WARN_ROT_STD = 0.2  # rad (about 11 deg)
_WARN_TRANS_STD = 0.05  # m


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


class NoiseModel(eqx.Module):
    """Standard deviations (rad, m) of the right perturbation of each measured pose.

    ``rot_A``, ``trans_A`` apply to the robot poses ``A`` and ``rot_B``, ``trans_B`` to the tracker
    poses ``B``; each is a scalar or an array of shape ``(N,)`` (one value per measurement).
    ``cov_A``, ``cov_B`` (optional, shape ``(N, 6, 6)`` or ``(6, 6)``, jaxlie order) replace the
    diagonal covariance built from the standard deviations when given.

    Construction validates concrete values (negative, NaN, implausible units raise ``ValueError``);
    ``check(n)`` validates the shapes against the number of measurements at the user boundary.
    """

    rot_A: Float[Array, "*N"]
    trans_A: Float[Array, "*N"]
    rot_B: Float[Array, "*N"]
    trans_B: Float[Array, "*N"]
    cov_A: Float[Array, "*N 6 6"] | None = None
    cov_B: Float[Array, "*N 6 6"] | None = None
    frame_A: str = eqx.field(static=True, default="pose")
    frame_B: str = eqx.field(static=True, default="pose")

    def __init__(
        self,
        rot_A=0.0,
        trans_A=0.0,
        rot_B=0.0,
        trans_B=0.0,
        cov_A=None,
        cov_B=None,
        frame_A: str = "pose",
        frame_B: str = "pose",
    ):
        # Keep the caller's floating dtype (float32 stays float32); ints become default floats.
        def as_float(v):
            v = jnp.asarray(v)
            return v if jnp.issubdtype(v.dtype, jnp.floating) else v.astype(float)

        self.rot_A = as_float(rot_A)
        self.trans_A = as_float(trans_A)
        self.rot_B = as_float(rot_B)
        self.trans_B = as_float(trans_B)
        self.cov_A = None if cov_A is None else as_float(cov_A)
        self.cov_B = None if cov_B is None else as_float(cov_B)
        self.frame_A = frame_A
        self.frame_B = frame_B

    def __check_init__(self):
        for name in ("frame_A", "frame_B"):
            if getattr(self, name) not in FRAMES:
                raise ValueError(
                    f"NoiseModel.{name} = {getattr(self, name)!r}; use 'pose' (the right "
                    "perturbation, in the measured pose's own frame) or 'reference' (the frame "
                    "the pose is expressed in, e.g. the camera's for T_cam_target)."
                )
        for name in ("rot_A", "trans_A", "rot_B", "trans_B"):
            v = getattr(self, name)
            if not _is_concrete(v):
                continue
            a = np.asarray(v)
            if a.ndim > 1:
                raise ValueError(
                    f"NoiseModel.{name}: expected a scalar or one value per measurement (shape "
                    f"(N,)), got shape {a.shape}."
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"NoiseModel.{name} contains NaN or infinity: {a}.")
            if np.any(a < 0):
                raise ValueError(
                    f"NoiseModel.{name} must be a standard deviation >= 0, got {a.min()}."
                )
            is_rot = name.startswith("rot")
            hard = _MAX_ROT_STD if is_rot else _MAX_TRANS_STD
            soft = _WARN_ROT_STD if is_rot else _WARN_TRANS_STD
            unit, other = ("rad", "degrees") if is_rot else ("m", "millimetres")
            if np.any(a > hard):
                raise ValueError(
                    f"NoiseModel.{name} = {a.max()} {unit} is not a plausible standard deviation; "
                    f"was it given in {other}? Pass radians and metres "
                    f"(e.g. np.deg2rad(...) or mm / 1000)."
                )
            if np.any(a > soft):
                warnings.warn(
                    f"NoiseModel.{name} = {a.max()} {unit} is unusually large for a pose sensor; "
                    f"check that it is not in {other}.",
                    stacklevel=3,
                )
        for name in ("cov_A", "cov_B"):
            c = getattr(self, name)
            if c is None or not _is_concrete(c):
                continue
            c = np.asarray(c)
            if c.shape[-2:] != (6, 6) or c.ndim > 3:
                raise ValueError(
                    f"NoiseModel.{name}: expected shape (6, 6) or (N, 6, 6), got {c.shape}."
                )
            if not np.all(np.isfinite(c)):
                raise ValueError(f"NoiseModel.{name} contains NaN or infinity.")
            sym = np.abs(c - np.swapaxes(c, -1, -2)).max()
            eig = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2)))
            if sym > 1e-8 * max(1.0, np.abs(c).max()) or eig.min() < -1e-12 * max(1.0, eig.max()):
                raise ValueError(
                    f"NoiseModel.{name} must be symmetric positive semi-definite "
                    f"(asymmetry {sym:.2e}, smallest eigenvalue {eig.min():.2e})."
                )

    # ---------------------------------------------------------------- queries (jit friendly)

    @classmethod
    def from_covariances(cls, cov_A=None, cov_B=None) -> NoiseModel:
        """Noise given by full 6x6 covariances (jaxlie order) per measurement; ``None`` = exact."""
        return cls(
            cov_A=jnp.zeros((6, 6)) if cov_A is None else cov_A,
            cov_B=jnp.zeros((6, 6)) if cov_B is None else cov_B,
        )

    @classmethod
    def per_axis(
        cls,
        trans_A=(0.0, 0.0, 0.0),
        rot_A=(0.0, 0.0, 0.0),
        trans_B=(0.0, 0.0, 0.0),
        rot_B=(0.0, 0.0, 0.0),
        frame_A: str = "pose",
        frame_B: str = "pose",
    ) -> NoiseModel:
        """Standard deviations per axis (m, rad; 3 values each, or a scalar), in ``frame_A`` /
        ``frame_B`` (``FRAMES``): e.g. an RGB-D camera with 1 mm lateral and 3 mm depth noise,
        ``per_axis(trans_B=(1e-3, 1e-3, 3e-3), rot_B=2e-3, frame_B="reference")``."""

        def cov(trans, rot):
            sd = np.concatenate([np.broadcast_to(trans, (3,)), np.broadcast_to(rot, (3,))])
            return np.diag(np.asarray(sd, dtype=float) ** 2)

        return cls(
            cov_A=cov(trans_A, rot_A), cov_B=cov(trans_B, rot_B), frame_A=frame_A, frame_B=frame_B
        )

    def side_covariances(self, which: str, n: int, dtype=None) -> Float[Array, "n 6 6"]:
        """The ``(n, 6, 6)`` covariances of side ``which`` (``"A"`` or ``"B"``) in its own
        frame (``frame_A`` / ``frame_B``), whatever that frame is. A numpy array for a concrete
        model (no program compiled per ``n`` at the data boundary), a jax one under tracing."""
        xp = self._namespace()
        dtype = jax.dtypes.canonicalize_dtype(
            dtype or jnp.result_type(self.rot_A, self.trans_A, self.rot_B, self.trans_B)
        )
        full = getattr(self, f"cov_{which}")
        if full is not None:
            return xp.broadcast_to(xp.asarray(full, dtype), (n, 6, 6))
        rot = xp.broadcast_to(xp.asarray(getattr(self, f"rot_{which}"), dtype), (n,))
        trans = xp.broadcast_to(xp.asarray(getattr(self, f"trans_{which}"), dtype), (n,))
        var = xp.concatenate(
            [xp.repeat(trans[:, None] ** 2, 3, axis=1), xp.repeat(rot[:, None] ** 2, 3, axis=1)],
            axis=1,
        )
        return var[:, :, None] * xp.eye(6, dtype=dtype)

    def _namespace(self):
        """numpy when every field is concrete, jax.numpy under tracing."""
        fields = (self.rot_A, self.trans_A, self.rot_B, self.trans_B, self.cov_A, self.cov_B)
        return jnp if any(isinstance(v, jax.core.Tracer) for v in fields) else np

    def _require_pose_frames(self):
        if self.frame_A != "pose" or self.frame_B != "pose":
            raise ValueError(
                "this NoiseModel is stated in the poses' reference frames (frame_A / frame_B = "
                "'reference'); it needs the poses to become the right perturbation the "
                "estimators use: build the problem with hecal.eye_in_hand / eye_to_hand / "
                "robot_world(..., noise=...), which convert it."
            )

    @property
    def is_unspecified(self) -> jax.Array:
        """True (a traced bool under tracing) when every standard deviation is zero and no
        covariance is given."""
        xp = self._namespace()
        total = sum(
            xp.sum(xp.asarray(v)) for v in (self.rot_A, self.trans_A, self.rot_B, self.trans_B)
        )
        for c in (self.cov_A, self.cov_B):
            if c is not None:
                total = total + xp.sum(xp.abs(xp.asarray(c)))
        return total == 0

    def covariances(
        self, n: int, dtype=None
    ) -> tuple[Float[Array, "n 6 6"], Float[Array, "n 6 6"]]:
        """Per-measurement covariances ``(Sigma_A, Sigma_B)`` of the right perturbations, each of
        shape ``(n, 6, 6)``."""
        self._require_pose_frames()
        return self.side_covariances("A", n, dtype), self.side_covariances("B", n, dtype)

    def std_diagonals(self, n: int) -> tuple[Float[Array, "n 6"], Float[Array, "n 6"]]:
        """Per-measurement standard deviations along the 6 tangent axes, ``(std_A, std_B)``."""
        SA, SB = self.covariances(n)
        return (
            jnp.sqrt(jnp.diagonal(SA, axis1=-2, axis2=-1)),
            jnp.sqrt(jnp.diagonal(SB, axis1=-2, axis2=-1)),
        )

    # ---------------------------------------------------------------- boundary check

    def check(self, n: int, need_full_rank: bool = True) -> NoiseModel:
        """Validate against ``n`` measurements (user boundary, concrete values only).

        Raises ``ValueError`` if a per-measurement field does not have ``n`` entries, or (with
        ``need_full_rank``) if the model is partly zero in a way that makes the residual
        covariance singular (e.g. rotation noise but no translation noise anywhere): give a
        nonzero translation std on A or B, or use an all-zero model for unknown noise.
        """
        for name in ("rot_A", "trans_A", "rot_B", "trans_B"):
            a = np.asarray(getattr(self, name))
            if a.ndim == 1 and a.shape[0] != n:
                raise ValueError(
                    f"NoiseModel.{name} has {a.shape[0]} values but there are {n} measurements; "
                    "give a scalar or exactly one value per measurement."
                )
        for name in ("cov_A", "cov_B"):
            c = getattr(self, name)
            if c is not None and np.ndim(c) == 3 and np.shape(c)[0] != n:
                raise ValueError(
                    f"NoiseModel.{name} has {np.shape(c)[0]} covariances but there are {n} "
                    "measurements; give one (6, 6) matrix or exactly one per measurement."
                )
        if need_full_rank and not bool(self.is_unspecified):
            SA, SB = (np.asarray(s, dtype=np.float64) for s in self.covariances(n, jnp.float64))
            # Ad_{X^-1} (SA) Ad^T + SB is PD for every X iff SB + (rotated SA) is; the
            # sufficient per-block test: each measurement needs translation and rotation
            # noise from A or B.
            for k in range(n):
                for blk, label in ((slice(0, 3), "translation"), (slice(3, 6), "rotation")):
                    ev_b = np.linalg.eigvalsh(SB[k, blk, blk]).min()
                    ev_a = np.linalg.eigvalsh(SA[k, blk, blk]).min()
                    if ev_a <= 0 and ev_b <= 0:
                        raise ValueError(
                            f"NoiseModel: measurement {k} has no {label} noise on A nor on B, so "
                            "its residual covariance is singular and the likelihood undefined. "
                            f"Give a nonzero {label} std (rot_* in rad, trans_* in m) on A or B, "
                            "or NoiseModel() (all zero) for unknown noise."
                        )
        return self


def inverted(noise_cov: Float[Array, "N 6 6"], T: Float[Array, "N 4 4"]) -> Float[Array, "N 6 6"]:
    """Covariance of the right perturbation of ``T^-1`` given that of ``T`` (both jaxlie order).

    ``(T exp(xi))^-1 = T^-1 exp(-Ad_T xi)``, so ``Sigma' = Ad_T Sigma Ad_T^T``.
    Use with ``NoiseModel.from_covariances`` when a pose stack is inverted before calibration
    (OpenCV's target-to-camera poses for eye-in-hand, for example).
    """
    Ad = jax.vmap(lambda m: jaxlie.SE3.from_matrix(m).adjoint())(jnp.asarray(T))
    return Ad @ noise_cov @ jnp.swapaxes(Ad, -1, -2)
