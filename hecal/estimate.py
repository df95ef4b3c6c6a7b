r"""The one result type of every hand-eye estimator: :class:`Estimate`.

Single problems (``hecal.calibrate``, ``hecal.ml.refine.refine_arrays``), batches under ``jax.vmap``
(``hecal.ml.refine.refine_fast``, ``hecal.ml.refine.refine_batch``), the command line and the
sweeps all return it. Fields a path does not compute are ``None`` (the batched path has no
covariance); every other field means the same everywhere:

* ``X``, ``Z`` (``None`` for ``A_k X = X B_k``): the estimate;
* ``covariance``: of ``delta`` in ``T_true = T_est @ exp(delta)``, 6x6 (X) or 12x12 (X then Z),
  each block in jaxlie order (translation m, rotation rad); ``+inf`` along unobservable
  directions (``hecal.ml.bound.covariance_from_information``);
* ``converged``: the solver met its tolerance (the first-order test of
  ``hecal.ml.refine.first_order_stationary`` at its result), nothing else: identifiability is
  ``identifiable``, goodness of fit is ``chi2``;
* ``identifiable`` / ``rank`` / ``null_space``: how well the data determine the unknowns
  (``hecal.ml.bound``'s rank test on the information matrix);
* ``cost`` ``= 0.5 |r|^2`` of the whitened residuals ``r`` (``residuals``, ``(6 N,)``);
* ``sigma2``: the variance factor applied to the covariance (1 for a known noise model);
* ``inliers``: the measurements used; ``num_steps``: solver iterations;
* ``time_offset`` (s), ``clock_drift`` (dimensionless) for a problem built from two streams with
  a time model (``hecal.data.timing``: the sensor stamps an event at robot time ``t`` as
  ``t + time_offset + clock_drift (t - t_robot[0])``), with ``joint_covariance`` of
  ``(delta, time_offset, clock_drift)`` (14x14, or 13x13 for the offset alone) and ``time_model``;
  ``covariance`` is then its ``(X, Z)`` block, the marginal that includes the timing's
  uncertainty. ``None`` on problems without a time model.

``chi2`` (``= |r|^2``) against ``dof = 6 n_inliers - p`` degrees of freedom is the consistency
of the data with the stated noise: under the model it is chi-square distributed, so
``chi2_pvalue`` far below 1e-3 says the noise model, the conventions or the data are wrong
(``hecal.diagnose`` tells which).
"""

from __future__ import annotations

import json

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

__all__ = ["Estimate", "describe_directions", "TIME_NAMES", "ESTIMATE_FORMAT"]

_NAMES = ("t_x", "t_y", "t_z", "r_x", "r_y", "r_z")
#: the time parameters after X and Z in a joint null space or covariance
TIME_NAMES = ("time_offset", "clock_drift")
#: the format tag of :meth:`Estimate.to_json`
ESTIMATE_FORMAT = "hecal.Estimate/1"
#: how the covariance in :meth:`Estimate.to_dict` is laid out
COVARIANCE_LAYOUT = (
    "delta = (delta_X, delta_Z), each (translation m, rotation rad), T_true = T_est @ exp(delta)"
)


def _transform_entry(T, cov6, frame: str) -> dict:
    """One unknown as plain data: the matrix (m), its translation (mm) and rotation vector (deg),
    and their standard deviations from the 6x6 covariance block."""
    from robocal.se3 import rotation_vectors

    sd = np.sqrt(np.clip(np.diag(cov6), 0.0, None))
    return {
        "frame": frame,
        "matrix": np.asarray(T).tolist(),
        "translation_mm": (1e3 * np.asarray(T)[:3, 3]).tolist(),
        "rotation_vector_deg": np.rad2deg(rotation_vectors(np.asarray(T)[:3, :3])).tolist(),
        "std_translation_mm": (1e3 * sd[:3]).tolist(),
        "std_rotation_deg": np.rad2deg(sd[3:]).tolist(),
    }


def _residual_summary(X, Z, A, B) -> dict:
    """RMS and largest rotation (deg) and translation (mm) of ``e_k = log((Z B_k)^-1 A_k X)``
    (``log(B_k^-1 X^-1 A_k X)`` for motions)."""
    from hecal.ml.losses import numpy_residuals

    e = numpy_residuals(X, Z, A, B)
    rot = np.rad2deg(np.linalg.norm(e[:, 3:], axis=1))
    tr = 1e3 * np.linalg.norm(e[:, :3], axis=1)
    return {
        "rms_rotation_deg": float(np.sqrt(np.mean(rot**2))),
        "rms_translation_mm": float(np.sqrt(np.mean(tr**2))),
        "max_rotation_deg": float(rot.max()),
        "max_translation_mm": float(tr.max()),
    }


def describe_directions(null_space: np.ndarray, n_null: int, p: int) -> str:
    """The first ``n_null`` columns of ``null_space`` in words (``"+1.00 X.t_z, ..."``); ``p``
    above 12 appends the time parameters (:data:`TIME_NAMES`) after X and Z."""
    blocks = ["X"] if p == 6 else ["X", "Z"]
    labels = [f"{b}.{nm}" for b in blocks for nm in _NAMES] + list(TIME_NAMES[: max(p - 12, 0)])
    out = []
    for j in range(n_null):
        v = np.asarray(null_space)[:, j]
        comps = [f"{v[i]:+.2f} {labels[i]}" for i in np.argsort(-np.abs(v))[:3] if abs(v[i]) > 0.1]
        out.append("(" + ", ".join(comps) + ")")
    return "; ".join(out)


class Estimate(eqx.Module):
    """X (and Z) with their covariance and the solver's report; see the module docstring."""

    X: Float[Array, "*batch 4 4"]
    Z: Float[Array, "*batch 4 4"] | None
    converged: Bool[Array, "*batch"]
    identifiable: Bool[Array, "*batch"]
    rank: Int[Array, "*batch"]
    cost: Float[Array, "*batch"]
    num_steps: Int[Array, "*batch"]
    dof: Int[Array, "*batch"]
    sigma2: Float[Array, "*batch"]
    covariance: Float[Array, "*batch p p"] | None = None
    null_space: Float[Array, "*batch p p"] | None = None
    residuals: Float[Array, "*batch M"] | None = None
    inliers: Bool[Array, "*batch N"] | None = None
    time_offset: Float[Array, "*batch"] | None = None
    clock_drift: Float[Array, "*batch"] | None = None
    joint_covariance: Float[Array, "*batch q q"] | None = None
    time_model: str | None = eqx.field(static=True, default=None)

    @property
    def chi2(self) -> Float[Array, "*batch"]:
        """``|r|^2`` of the whitened residuals at the estimate."""
        return 2.0 * self.cost

    def chi2_pvalue(self) -> np.ndarray:
        """Probability of a chi-square at least this large under the stated noise model."""
        from scipy.special import chdtrc  # chi2.sf, without importing scipy.stats (0.4 s)

        return chdtrc(np.asarray(self.dof), np.asarray(self.chi2))

    def unobservable(self) -> str:
        """The directions the data leave undetermined, in words (``""`` when identifiable)."""
        if self.null_space is None or np.ndim(self.rank) > 0:
            raise ValueError("unobservable() describes one problem with its null space.")
        p = int(np.shape(self.null_space)[-1])
        return describe_directions(np.asarray(self.null_space), p - int(self.rank), p)

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of ``delta`` (m, rad), the covariance's diagonal square roots."""
        if self.covariance is None:
            raise ValueError("this estimate has no covariance (the batched path skips it).")
        return np.sqrt(np.diagonal(np.asarray(self.covariance), axis1=-2, axis2=-1))

    @property
    def time_offset_std(self) -> np.ndarray:
        """Standard deviation of ``time_offset`` (s); 0 where the model fixes it."""
        return self._time_std(0)

    @property
    def clock_drift_std(self) -> np.ndarray:
        """Standard deviation of ``clock_drift`` (dimensionless); 0 where the model fixes it."""
        return self._time_std(1)

    def to_dict(self, problem) -> dict:
        """The estimate of one ``problem`` (the ``hecal.Problem`` it was calibrated on) as plain
        data: the solver's report, the chi-square test, ``transforms`` (X and Z in the frames of
        the problem's setup, ``hecal.setups``: the matrix in m, translation in mm, rotation vector
        in deg, and their standard deviations), the covariance (:data:`COVARIANCE_LAYOUT`) and the
        residuals' RMS and largest values (deg, mm). The body of ``hecal calibrate``'s JSON."""
        from hecal.setups import FRAMES

        if np.ndim(self.cost) > 0:
            raise ValueError("to_dict describes one problem; index a batched estimate first.")
        cov = np.asarray(self.covariance, dtype=np.float64)
        X, Z = np.asarray(self.X), None if self.Z is None else np.asarray(self.Z)
        fX, fZ = FRAMES[problem.setup]
        transforms = {"X": _transform_entry(X, cov[:6, :6], fX)}
        if Z is not None:
            transforms["Z"] = _transform_entry(Z, cov[6:12, 6:12], fZ)
        identifiable = bool(np.asarray(self.identifiable))
        return {
            "converged": bool(np.asarray(self.converged)),
            "identifiable": identifiable,
            "rank": int(np.asarray(self.rank)),
            "unobservable": "" if identifiable else self.unobservable(),
            "chi2": float(self.chi2),
            "dof": int(self.dof),
            "chi2_pvalue": float(self.chi2_pvalue()),
            "transforms": transforms,
            "covariance": cov.tolist(),
            "covariance_layout": COVARIANCE_LAYOUT,
            "residuals": _residual_summary(X, Z, np.asarray(problem.A), np.asarray(problem.B)),
        }

    def to_json(self, problem) -> str:
        """:meth:`to_dict` as JSON, with its format (:data:`ESTIMATE_FORMAT`) and setup."""
        d = {"format": ESTIMATE_FORMAT, "setup": problem.setup, **self.to_dict(problem)}
        return json.dumps(d, indent=1)

    def _time_std(self, j: int) -> np.ndarray:
        if self.time_model is None:
            raise ValueError(
                "this estimate has no time model: build the problem with "
                "hecal.from_streams(..., time_model='offset+drift')."
            )
        if self.joint_covariance is None:
            return np.zeros(np.shape(self.cost))
        C = np.asarray(self.joint_covariance)
        p = 12 if self.Z is not None else 6
        if p + j >= C.shape[-1]:
            return np.zeros(np.shape(self.cost))
        return np.sqrt(C[..., p + j, p + j])
