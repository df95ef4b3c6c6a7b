"""The result of an identification: :class:`Identification` (estimate, covariances, figures of
merit, what the posterior needs), with its predictions, its physical robot and its JSON form."""

from __future__ import annotations

import json
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from dynid.identification.overfitting import CrossValidation
from dynid.identification.residual import ResidualFit
from dynid.identification.selection import Selection
from dynid.identification.setup import (
    IdentificationSetup,
    StaticModel,
    check_sample_states,
    full_layout,
    identification_regressor,
    static_regressor,
)
from dynid.model.friction import FrictionModel
from dynid.model.robot import Robot
from robocal.lsq import NormalEquations

__all__ = ["Identification"]

# optional arrays of the result, stored in its JSON when present
_OPTIONAL = ("log_noise_std", "log_offsets", "log_offsets_std", "drive_gains", "drive_gains_std")


class Identification(eqx.Module):
    """An identified model.

    * ``parameters``, ``covariance``, ``names``: the estimate. For ``"ols"``/``"wls"`` the base
      parameters; for ``"physical"`` the full physical vector (``setup.full_names``: 10 inertial
      per link, rotor inertia per joint, friction per joint) with its Laplace covariance.
    * ``base_parameters``, ``base_covariance``, ``base_names``: the base parameters for every
      method (for ``"physical"``: ``K`` times the physical vector).
    * ``relative_std`` (% per base parameter, ``100 sigma_i / |beta_i|``), ``residual_std``
      (per joint, N m, on the identification samples), ``condition_number`` (of the base
      regressor on those samples), ``joint_weights`` (``1 / sigma_j`` used by WLS/physical).
    * ``converged``/``n_steps``: for ``"physical"``, whether the certified sub-optimality
      ``duality_gap`` (whitened cost units,
      :func:`dynid.identification.physical_fit.solve_physical`) is below
      :data:`dynid.identification.physical_fit.COST_TOL`, and the Newton steps taken;
      ``active_constraints`` names the physical-consistency constraints the optimum lies on (a
      body's pseudo-inertia at a rank limit, a coefficient at 0). ``None`` for least squares.
    * ``normal_equations``: for ``"physical"``, the weighted normal equations of the full
      regressor on the identification samples (``Phi^T S^-1 Phi``, ``Phi^T S^-1 tau``, float64),
      from which the estimate was computed and on which :func:`dynid.identification_posterior`
      samples; ``None`` for least squares.
    * ``residual``: the residual model fitted beside the rigid body (``identify(...,
      residual=dynid.HighOrderResidual())``, :mod:`dynid.identification.residual`), ``None``
      without one. When ``residual.helps`` the estimate above is the joint fit's and :meth:`predict`
      adds the residual; otherwise the estimate is the rigid body's alone and the residual is left
      out.
    * Several logs (``identify(robot, [samples_1, ...])``): ``log_noise_std (L, n)`` (N m) the
      noise of each log and joint that weighted its rows (``"wls"``/``"physical"``);
      ``log_offsets``/``log_offsets_std (L, k)`` with ``log_offsets=True``: the torque offset
      of each log for the ``k`` offset parameters (the base parameters hold log 1's, which
      :meth:`predict` uses). ``None`` for one log. ``residual_std`` pools the logs.
    * ``drive_gains``/``drive_gains_std (n,)`` (N m / A at the motor): for logs of currents
      (``identify(..., currents=True)``), the gains used (known: std 0) or identified with a
      known payload. ``None`` for torque logs.
    * ``covariance_kind``: how ``covariance``/``base_covariance`` account for the residuals:
      ``"hac"`` (``"ols"``/``"wls"`` by default: correlated in time, as resampling and filtering
      make them; :func:`robocal.hac.hac_covariance`, Parzen bandwidth ``hac_bandwidth`` samples)
      or ``"white"`` (independent residuals; the physical estimate's Laplace covariance, the
      residual model's and the drive gains' fits).
    * ``selection``: for ``identify(robot, log)`` of a raw :class:`dynid.JointLog`, the cutoff,
      Coulomb smoothing and friction model chosen by blocked cross-validation on the log
      (:class:`dynid.identification.selection.Selection`: every candidate's score, the choice);
      ``None`` when preprocessed samples were given.
    * ``cross_validation``: whether the estimate overfits its log, by blocked cross-validation
      (:class:`dynid.identification.overfitting.CrossValidation`: held-out against in-sample RMS
      error per joint, the spread of each parameter over the folds against its law under the noise
      model, the share of the noise the fit absorbs, the verdict ``.overfit``). ``None`` when turned
      off (``identify(..., cv_folds=0)``), with a residual model in use (its own held-out
      figures are in ``residual``), for identified drive gains and for a log without time.
    * A log without time (:func:`dynid.identify_static`, ``setup.static`` set): the base
      parameters are the gravity base, the friction (Coulomb on the friction state, offsets)
      and ``inertia.kappa`` when asked for; :meth:`predict` and :meth:`predict_std` take the
      positions alone, ``predict(q)`` of rows in time order (the friction state and the
      differences of each row come from its neighbours:
      :func:`dynid.identification.setup.static_regressor`).
    """

    setup: IdentificationSetup
    method: str = eqx.field(static=True)
    parameters: Array
    covariance: Array
    names: tuple[str, ...] = eqx.field(static=True)
    base_parameters: Array
    base_covariance: Array
    residual_std: Array
    joint_weights: Array
    condition_number: float = eqx.field(static=True)
    n_samples: int = eqx.field(static=True)
    converged: bool | None = eqx.field(static=True, default=None)
    n_steps: int | None = eqx.field(static=True, default=None)
    active_constraints: tuple[str, ...] | None = eqx.field(static=True, default=None)
    duality_gap: float | None = eqx.field(static=True, default=None)
    normal_equations: NormalEquations | None = None
    residual: ResidualFit | None = None
    log_noise_std: Array | None = None
    log_offsets: Array | None = None
    log_offsets_std: Array | None = None
    drive_gains: Array | None = None
    drive_gains_std: Array | None = None
    covariance_kind: str = eqx.field(static=True, default="white")
    hac_bandwidth: float | None = eqx.field(static=True, default=None)
    selection: Selection | None = eqx.field(static=True, default=None)
    cross_validation: CrossValidation | None = eqx.field(static=True, default=None)

    @property
    def base_names(self) -> tuple[str, ...]:
        """Names of the base parameters (``setup.names``)."""
        return self.setup.names

    @property
    def relative_std(self) -> Array:
        """Gautier's relative standard deviation of each base parameter, in %."""
        sd = jnp.sqrt(jnp.clip(jnp.diag(self.base_covariance), 0.0))
        return 100.0 * sd / jnp.abs(self.base_parameters)

    @property
    def friction(self) -> FrictionModel:
        """The friction model of the identification (``setup.friction``)."""
        return self.setup.friction

    @property
    def uses_residual(self) -> bool:
        """Whether predictions include a residual model (one was fitted and it helps)."""
        return self.residual is not None and self.residual.helps

    def _static_rows(self, q, qd, qdd):
        # a log without time: the regressor of the position sequence alone
        if qd is not None or qdd is not None:
            raise ValueError(
                "a quasi-static identification predicts from positions alone: predict(q) with "
                "the rows (T, n) in time order, no qd or qdd"
            )
        return static_regressor(self.setup, q)

    def predict(self, q, qd=None, qdd=None) -> Float[Array, "T n"]:
        """Joint torques ``Phi_base(q, qd, qdd) beta`` (plus the residual ``r(q, qd)`` when
        :attr:`uses_residual`) for states ``(T, n)`` (or ``(n,)``), N m. For a log without
        time (``setup.static``): ``predict(q)``, positions ``(T, n)`` in time order."""
        if self.setup.static is not None:
            Phi = self._static_rows(q, qd, qdd)
            return jnp.einsum("tnp,p->tn", Phi, self.base_parameters.astype(Phi.dtype))
        single = np.ndim(q) == 1  # before the check, which makes every input (T, n)
        q, qd, qdd = check_sample_states(self.setup.robot, q=q, qd=qd, qdd=qdd)
        Phi = identification_regressor(self.setup, q, qd, qdd)
        out = jnp.einsum("tnp,p->tn", Phi, self.base_parameters.astype(Phi.dtype))
        if self.uses_residual:
            out = out + self.residual.torque(q, qd).astype(out.dtype)
        return out[0] if single else out

    def predict_std(self, q, qd=None, qdd=None) -> Float[Array, "T n"]:
        """Predictive standard deviation (N m) of a *measured* torque at states ``(T, n)``:
        ``sqrt(a^T C a + sigma_j^2)`` with ``a`` the sample's regressor row, ``C`` the
        covariance of the estimate and ``sigma_j`` the noise of joint ``j`` (``residual_std``).
        With a residual in use, ``a`` and ``C`` include its weights (their joint Gaussian
        posterior, :mod:`dynid.identification.residual`). The Gaussian interval ``predict +- 1.96
        std`` is the 95 % predictive interval. ``C`` accounts for the residuals' correlation in time
        where :attr:`covariance_kind` is ``"hac"``; ``sigma_j`` is one sample's noise (a single
        measured torque), and the intervals of neighbouring samples are correlated. For a log
        without time (``setup.static``): ``predict_std(q)``, positions in time order."""
        single = np.ndim(q) == 1 and self.setup.static is None
        if self.setup.static is not None:
            Phi = self._static_rows(q, qd, qdd)
        else:
            q, qd, qdd = check_sample_states(self.setup.robot, q=q, qd=qd, qdd=qdd)
            Phi = identification_regressor(self.setup, q, qd, qdd)
        dt = Phi.dtype
        if self.uses_residual:
            var = self.residual.predictive_variance(Phi, self.residual.features(q, qd))
        else:
            C = self.base_covariance.astype(dt)
            var = jnp.einsum("tjp,pq,tjq->tj", Phi, C, Phi) + self.residual_std.astype(dt) ** 2
        out = jnp.sqrt(jnp.clip(var, 0.0))
        return out[0] if single else out

    def physical_robot(self) -> Robot:
        """For ``"physical"``: the robot with the identified full parameters (Coulomb term
        ``tanh(qd / eps)``; only the viscous, Coulomb and offset terms of the friction model are
        representable in a :class:`Robot`)."""
        if self.method != "physical":
            raise ValueError(
                "only a physical identification has full parameters; base parameters of "
                f"{self.method!r} do not determine a robot (use method='physical')"
            )
        s = self.setup
        n, m, _ = full_layout(s)
        p = np.asarray(self.parameters)
        fr = p[11 * n :].reshape(n, m)
        cols = s.friction.columns
        joint = np.zeros((n, 4))
        joint[:, 0] = p[10 * n : 11 * n]
        for k, name in enumerate(("viscous", "coulomb", "offset")):
            if name in cols:
                joint[:, 1 + k] = fr[:, cols.index(name)]
        full = np.concatenate([p[: 10 * n], joint.reshape(-1)])
        return s.robot.with_parameters(full).with_friction_eps(s.friction.eps)

    def summary(self) -> str:
        """A table of the base parameters with their relative standard deviation."""
        rel = np.asarray(self.relative_std)
        lines = [
            f"{self.method} identification: {len(self.base_names)} base parameters, "
            f"{self.n_samples} samples, condition number {self.condition_number:.4g}"
        ]
        for nm, v, r in zip(self.base_names, np.asarray(self.base_parameters), rel, strict=True):
            lines.append(f"  {nm:40s} {v: .6g}  ({r:.3g} %)")
        lines.append(
            "  residual std per joint (N m): "
            + " ".join(f"{x:.4g}" for x in np.asarray(self.residual_std))
        )
        if self.cross_validation is not None:
            lines.append("  " + self.cross_validation.summary())
        return "\n".join(lines)

    # ---------------------------------------------------------------- JSON
    def to_json(self) -> str:
        """Everything but the robot (store its URDF beside: :meth:`from_json` takes it)."""
        f = lambda x: np.asarray(x, dtype=np.float64).tolist()  # noqa: E731
        d: dict[str, Any] = {
            "format": "dynid.Identification/1",
            "method": self.method,
            "robot": self.setup.robot.name,
            "joint_names": list(self.setup.robot.joint_names),
            "friction": self.setup.friction.to_dict(),
            "base_names": list(self.base_names),
            "rb_names": list(self.setup.rb_names),
            "K_rb": f(self.setup.K_rb),
            "base_columns": list(self.setup.base_columns),
            "names": list(self.names),
            "parameters": f(self.parameters),
            "covariance": f(self.covariance),
            "base_parameters": f(self.base_parameters),
            "base_covariance": f(self.base_covariance),
            "relative_std": f(self.relative_std),
            "residual_std": f(self.residual_std),
            "joint_weights": f(self.joint_weights),
            "condition_number": self.condition_number,
            "n_samples": self.n_samples,
            "converged": self.converged,
            "n_steps": self.n_steps,
            "active_constraints": None
            if self.active_constraints is None
            else list(self.active_constraints),
            "duality_gap": self.duality_gap,
            "covariance_kind": self.covariance_kind,
            "hac_bandwidth": self.hac_bandwidth,
        }
        if self.setup.static is not None:
            d["static"] = self.setup.static.to_dict()
        if self.normal_equations is not None:
            d["normal_equations"] = {k: f(v) for k, v in self.normal_equations._asdict().items()}
        if self.residual is not None:
            d["residual"] = self.residual.to_dict()
        if self.selection is not None:
            d["selection"] = self.selection.to_dict()
        if self.cross_validation is not None:
            d["cross_validation"] = self.cross_validation.to_dict()
        for k in _OPTIONAL:
            if getattr(self, k) is not None:
                d[k] = f(getattr(self, k))
        return json.dumps(d, indent=1)

    @classmethod
    def from_json(cls, text: str, robot: Robot) -> Identification:
        """Rebuild from :meth:`to_json` output and the same robot (joint names are checked)."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"not a dynid identification JSON: {e}") from None
        if not isinstance(d, dict) or d.get("format") != "dynid.Identification/1":
            raise ValueError("not a dynid identification JSON (missing format tag)")
        if tuple(d["joint_names"]) != tuple(robot.joint_names):
            raise ValueError(
                f"the parameters were identified for joints {d['joint_names']}, but the robot "
                f"has {list(robot.joint_names)}: pass the URDF they were identified with"
            )
        dtype = robot.T_parent_joint.dtype
        K_rb = np.asarray(d["K_rb"], dtype=np.float64)
        model = FrictionModel.from_dict(d["friction"])
        setup = IdentificationSetup(
            robot,
            jnp.asarray(K_rb, dtype),
            tuple(int(i) for i in d["base_columns"]),
            model,
            tuple(d["rb_names"]),
            None if d.get("static") is None else StaticModel.from_dict(d["static"]),
        )
        a = lambda k: jnp.asarray(np.asarray(d[k], dtype=np.float64), dtype)  # noqa: E731
        return cls(
            setup=setup,
            method=d["method"],
            parameters=a("parameters"),
            covariance=a("covariance"),
            names=tuple(d["names"]),
            base_parameters=a("base_parameters"),
            base_covariance=a("base_covariance"),
            residual_std=a("residual_std"),
            joint_weights=a("joint_weights"),
            condition_number=float(d["condition_number"]),
            n_samples=int(d["n_samples"]),
            converged=d["converged"],
            n_steps=d["n_steps"],
            active_constraints=None
            if d.get("active_constraints") is None
            else tuple(d["active_constraints"]),
            duality_gap=d.get("duality_gap"),
            covariance_kind=d.get("covariance_kind", "white"),
            hac_bandwidth=d.get("hac_bandwidth"),
            normal_equations=_normal_equations_from_json(d.get("normal_equations")),
            residual=None
            if d.get("residual") is None
            else ResidualFit.from_dict(d["residual"], dtype),
            selection=None if d.get("selection") is None else Selection.from_dict(d["selection"]),
            cross_validation=None
            if d.get("cross_validation") is None
            else CrossValidation.from_dict(d["cross_validation"]),
            **{k: a(k) for k in _OPTIONAL if k in d},
        )


def _normal_equations_from_json(d: dict | None) -> NormalEquations | None:
    if d is None:
        return None
    return NormalEquations(*(np.asarray(d[k], dtype=np.float64) for k in NormalEquations._fields))
