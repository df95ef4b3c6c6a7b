"""Identification of the base dynamic parameters: OLS, weighted LS and physically consistent.

Model. For the samples ``s`` (rows of a preprocessed log) the joint torques are linear in the
parameters,

    tau_s = Phi(q_s, qd_s, qdd_s) beta,   Phi = [W_b, F(qd)],

where ``W_rb`` are the rigid-body and armature columns of the full regressor
(``dynid.Robot.regressor``: 10 inertial parameters per link, then the rotor inertia ``Ia`` of
each joint), whose base parameters are ``beta_rb = K_rb p_rb``
(Gautier's numerical base set, ``dynid.base_parameters``: ``W_rb p_rb = W_b K_rb p_rb`` on
every state, ``W_b`` the base columns of ``W_rb``) and ``F`` holds the friction columns of
:mod:`dynid.friction` (default: viscous ``qd``, smoothed Coulomb ``tanh(qd / eps)`` with
``eps = 0.01`` rad/s, and a constant offset per joint). The stacked system has ``M = T n`` rows
(sample-major: all joints of sample 1, then sample 2...).

Estimators.

- ``"ols"``: ``beta = argmin |Phi beta - tau|^2`` by QR. Covariance (Gautier 1991, and Swevers
  et al. 1997) ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (M - P)``; the relative standard
  deviation ``100 sigma_i / |beta_i|`` (%). This covariance assumes white, equal noise on every
  row; filtered and resampled data have correlated residuals, so treat it as a lower bound there.
- ``"wls"`` (Gautier, "Numerical calculation of the base inertial parameters of robots", 1991,
  and Gautier & Poignet 2001): two steps. OLS first, then each joint's rows weighted by
  ``1 / sigma_j`` with ``sigma_j^2 = |r_j|^2 / (T - P / n)`` from the OLS residuals of joint ``j``;
  covariance ``(Phi^T S^-1 Phi)^-1``, ``S = diag(sigma_j^2)``.
- ``"physical"``: maximum a-posteriori estimate of the *full* parameter vector over the
  log-Cholesky coordinates of :mod:`dynid.physical` (each pseudo-inertia ``U U^T`` is positive
  definite by construction; rotor inertia, viscous and Coulomb coefficients are ``softplus`` of free
  variables, hence positive), with the WLS weights:

      theta* = argmin  1/2 |S^-1/2 (Phi_full p(theta) - tau)|^2 + 1/2 |theta - theta_0|^2 / s_0^2.

  ``Phi_full = [W_rb, F]`` is linear in ``p``, so its normal equations ``G = Phi^T S^-1 Phi``,
  ``b = Phi^T S^-1 tau`` are formed once and factored ``G = R^T R`` (eigendecomposition); the
  Levenberg-Marquardt iterations (optimistix) then work on the small residual ``R p(theta) - z``
  (``P`` entries instead of ``M``). The prior term (``theta_0`` from the robot's own, e.g. CAD,
  parameters; ``s_0 = prior_std = 1``: a factor ``e`` in mass, a metre in centre of mass) fixes
  the directions the data do not see (the non-base combinations), and is negligible against the
  ``M ~ 10^4-10^5`` data rows elsewhere. Compare: Wensing, Kim and Slotine, RA-L 2018; Rucker and
  Wensing, RA-L 2022; Gaz et al., RA-L 2019 (penalty-based feasibility for the same Panda).

Excitation check. Before estimating, the base regressor of the given samples is column-scaled
and its singular values computed: a zero column or a singular value below ``rcond`` times the
largest (``sqrt(machine eps)`` by default) means some base parameters are not excited by these
samples, and :class:`NotExcitedError` (a ``ValueError``) names them.
"""

from __future__ import annotations

import functools
import json
import math
from typing import Any, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from . import physical
from .friction import NONNEGATIVE, FrictionModel, friction_model, friction_regressor
from .robot import Robot, regressor

__all__ = [
    "Identification",
    "IdentificationSetup",
    "NotExcitedError",
    "identify",
    "identification_setup",
    "identification_regressor",
    "least_squares_core",
    "relative_error",
    "rmse",
]

Method = Literal["ols", "wls", "physical"]
_DEBUG = False
_CHUNK = 2048  # samples per regressor call: fixed shapes, one compilation per robot


class NotExcitedError(ValueError):
    """The samples do not excite some base parameters (their names are in the message)."""


# --------------------------------------------------------------------------------------------
# The identification model: which columns, and the base reduction


class IdentificationSetup(eqx.Module):
    """What identification needs besides the data: the robot, the rigid-body base projection
    ``K_rb`` (``n_b x 11 n``: inertial then armature entries of the full vector), the base
    columns of the robot's regressor (``W_rb p_rb = W[:, base_columns] K_rb p_rb``) and the
    friction model. ``names`` are the base parameters' names (rigid-body base, then friction)."""

    robot: Robot
    K_rb: Float[Array, "b r"]
    base_columns: tuple[int, ...] = eqx.field(static=True)
    friction: FrictionModel = eqx.field(static=True)
    rb_names: tuple[str, ...] = eqx.field(static=True)

    @property
    def friction_names(self) -> tuple[str, ...]:
        cols = self.friction.columns
        return tuple(f"{jn}.{c}" for jn in self.robot.joint_names for c in cols)

    @property
    def names(self) -> tuple[str, ...]:
        return self.rb_names + self.friction_names

    @property
    def n_base(self) -> int:
        return len(self.rb_names) + len(self.friction_names)

    @property
    def full_names(self) -> tuple[str, ...]:
        """Names of the full vector of the physical estimate: inertial, armature, friction."""
        r = self.robot
        pn = r.parameter_names
        n = r.n_joints
        rb = tuple(pn[: 10 * n]) + tuple(pn[10 * n + 4 * j] for j in range(n))
        return rb + self.friction_names


def _rb_columns(n: int) -> np.ndarray:
    """Indices, in the robot's full vector, of the inertial (10 n) then armature (n) entries."""
    return np.concatenate([np.arange(10 * n), 10 * n + 4 * np.arange(n)])


def identification_setup(
    robot: Robot,
    friction: str | FrictionModel = "viscous+coulomb",
    eps: float = 0.01,
    offsets: bool = True,
    base=None,
) -> IdentificationSetup:
    """Build the identification model of ``robot`` (see the module docstring).

    ``base`` is the result of ``dynid.base_parameters(robot, include=("inertial", "armature"))``
    (computed here when ``None``); its base parameters that are inertial or armature entries
    make the rigid-body base set (friction and offsets come from the friction model instead).
    """
    if not isinstance(robot, Robot):
        raise TypeError(f"robot must be a dynid.Robot, got {type(robot).__name__}")
    model = friction_model(friction, eps=eps, offset=offsets)
    if base is None:
        from .base import base_parameters

        base = base_parameters(robot, include=("inertial", "armature"))
    K = np.asarray(base.projection, dtype=np.float64)
    n = robot.n_joints
    if K.shape[1] != 14 * n:
        raise ValueError(f"base projection has {K.shape[1]} columns, expected 14 n = {14 * n}")
    rb = _rb_columns(n)
    idx = np.asarray(base.indices)
    rows = np.nonzero(np.isin(idx, rb))[0]
    K_rb = K[np.ix_(rows, rb)]
    names = tuple(np.asarray(base.names)[rows].tolist())
    dtype = robot.T_parent_joint.dtype
    return IdentificationSetup(
        robot, jnp.asarray(K_rb, dtype), tuple(int(i) for i in idx[rows]), model, names
    )


@functools.partial(jax.jit, static_argnames=("model",))
def _phi_chunk(robot, q, qd, qdd, model):
    n = q.shape[-1]
    W = regressor(robot, q, qd, qdd)
    F = friction_regressor(qd, model)
    return jnp.concatenate([W[..., jnp.asarray(_rb_columns(n))], F], axis=-1)


def _padded_length(T: int) -> int:
    # few distinct shapes: powers of two up to the chunk size, then whole chunks
    if T >= _CHUNK:
        return _CHUNK
    return max(64, 1 << (T - 1).bit_length())


def _base_selection(setup: IdentificationSetup) -> np.ndarray:
    """Positions of the base columns in the full identification regressor."""
    n = setup.robot.n_joints
    pos = {int(c): k for k, c in enumerate(_rb_columns(n))}
    rb = [pos[c] for c in setup.base_columns]
    return np.asarray(rb + list(range(11 * n, 11 * n + len(setup.friction_names))))


def identification_regressor(
    setup: IdentificationSetup, q, qd, qdd, full: bool = False
) -> Float[Array, "T n P"]:
    """``Phi (T, n, P)``: the base regressor (``full=False``, columns ``setup.names``) or the full
    one (``full=True``, columns ``setup.full_names``), computed in fixed-size chunks (one
    compilation serves every sample count)."""
    q, qd, qdd = (jnp.asarray(x) for x in (q, qd, qdd))
    T = q.shape[0]
    L = _padded_length(T)
    out = []
    for s in range(0, T, L):
        k = min(L, T - s)

        def take(x, s=s, k=k):
            x = x[s : s + k]
            return jnp.concatenate([x, jnp.repeat(x[-1:], L - k, 0)]) if k < L else x

        out.append(_phi_chunk(setup.robot, take(q), take(qd), take(qdd), setup.friction)[:k])
    Phi = jnp.concatenate(out, axis=0)
    return Phi if full else Phi[..., jnp.asarray(_base_selection(setup))]


# --------------------------------------------------------------------------------------------
# Least squares core (pure, vmappable)


class LeastSquares(NamedTuple):
    """``beta``, its covariance, per-joint residual std and the residuals ``(T, n)``."""

    beta: Array
    covariance: Array
    residual_std: Array
    residuals: Array


def least_squares_core(
    Phi: Float[Array, "T n P"], tau: Float[Array, "T n"], weights: Float[Array, " n"] | None = None
) -> LeastSquares:
    """(Weighted) least squares of ``tau = Phi beta`` by QR; pure JAX, vmappable over ``tau``.

    ``weights`` (``1 / sigma_j`` per joint) given: rows of joint ``j`` are scaled by it and the
    covariance is ``(Phi^T S^-1 Phi)^-1`` (known variances, Gautier's WLS); otherwise
    ``sigma^2 (Phi^T Phi)^-1`` with ``sigma^2 = |r|^2 / (T n - P)``.
    """
    T, n, P = Phi.shape
    w = jnp.ones(n, Phi.dtype) if weights is None else weights
    A = (Phi * w[None, :, None]).reshape(T * n, P)
    y = (tau * w[None, :]).reshape(T * n)
    Q, R = jnp.linalg.qr(A)
    beta = jax.scipy.linalg.solve_triangular(R, Q.T @ y, lower=False)
    Rinv = jax.scipy.linalg.solve_triangular(R, jnp.eye(P, dtype=R.dtype), lower=False)
    unscaled = Rinv @ Rinv.T
    r = tau - jnp.einsum("tnp,p->tn", Phi, beta)
    dof = T * n - P
    if weights is None:
        cov = unscaled * (jnp.sum(r * r) / dof)
    else:
        cov = unscaled
    residual_std = jnp.sqrt(jnp.sum(r * r, axis=0) / (dof / n))
    return LeastSquares(beta, cov, residual_std, r)


def _condition_number(Phi: Array) -> float:
    s = jnp.linalg.svd(Phi.reshape(-1, Phi.shape[-1]), compute_uv=False)
    return float(s[0] / s[-1])


def _check_excitation(Phi: Array, names: tuple[str, ...], rcond: float | None) -> None:
    A = np.asarray(Phi, dtype=np.float64).reshape(-1, Phi.shape[-1])
    eps = float(jnp.finfo(Phi.dtype).eps)
    rcond = math.sqrt(eps) if rcond is None else rcond
    norms = np.linalg.norm(A, axis=0)
    scale = max(norms.max(), np.finfo(np.float64).tiny)
    zero = norms <= rcond * scale
    if zero.any():
        bad = [names[i] for i in np.nonzero(zero)[0]]
        raise NotExcitedError(
            f"the samples do not excite {len(bad)} base parameter(s): {', '.join(bad)} (their "
            "regressor columns vanish on this data). Move those joints (at non-zero velocity for "
            "friction terms), e.g. with a trajectory from dynid.optimize_excitation, or identify "
            "with a model that leaves them out (friction='none', offsets=False)."
        )
    As = A / norms
    _, s, Vt = np.linalg.svd(As, full_matrices=False)
    small = s <= rcond * s[0]
    if small.any():
        bad: list[str] = []
        groups = []
        for v in Vt[small]:
            idx = np.nonzero(np.abs(v) > 0.1 * np.abs(v).max())[0]
            groups.append(" + ".join(f"{v[i]:+.2f} {names[i]}" for i in idx))
            bad += [names[i] for i in idx if names[i] not in bad]
        raise NotExcitedError(
            f"the samples do not excite {int(small.sum())} combination(s) of base parameters "
            f"(scaled regressor condition number {s[0] / s[-1]:.3g} > 1 / rcond = {1 / rcond:.3g})"
            f"; involved: {', '.join(bad)}. Directions not seen: {'; '.join(groups)}. Use a "
            "richer trajectory (dynid.optimize_excitation) or more samples."
        )


# --------------------------------------------------------------------------------------------
# Physically consistent estimate


def _split_full(setup: IdentificationSetup):
    n = setup.robot.n_joints
    m = len(setup.friction.columns)
    nonneg = np.array([c in NONNEGATIVE for c in setup.friction.columns] * n)
    return n, m, nonneg


def full_from_theta(setup: IdentificationSetup, theta: Array) -> Array:
    """The full physical vector ``[pi (10 n), Ia (n), friction (n m)]`` of coordinates ``theta``."""
    n, m, nonneg = _split_full(setup)
    pi = physical.log_cholesky_to_inertial(theta[: 10 * n].reshape(n, 10)).reshape(-1)
    ia = physical.softplus(theta[10 * n : 11 * n])
    fr = theta[11 * n :]
    fr = jnp.where(jnp.asarray(nonneg), physical.softplus(fr), fr)
    return jnp.concatenate([pi, ia, fr])


def theta_from_full(setup: IdentificationSetup, p: np.ndarray, floor: float = 1e-4) -> np.ndarray:
    """Coordinates of a full vector; non-PD bodies are first moved to the nearest PD
    pseudo-inertia (eigenvalues clipped at ``1e-6`` of the largest) and non-positive
    coefficients raised to ``floor``."""
    n, m, nonneg = _split_full(setup)
    p = np.asarray(p, dtype=np.float64)
    J = np.asarray(physical.pseudo_inertia(p[: 10 * n].reshape(n, 10)))
    w, V = np.linalg.eigh(J)
    w = np.maximum(w, 1e-6 * np.maximum(w[:, -1:], 1e-9))
    J = np.einsum("bij,bj,bkj->bik", V, w, V)
    pi = np.asarray(physical.inertial_from_pseudo_inertia(J))
    lc = np.asarray(physical.inertial_to_log_cholesky(pi)).reshape(-1)
    ia = np.asarray(physical.softplus_inverse(np.maximum(p[10 * n : 11 * n], floor)))
    fr = p[11 * n :].copy()
    fr[nonneg] = np.asarray(physical.softplus_inverse(np.maximum(fr[nonneg], floor)))
    return np.concatenate([lc, ia, fr])


def _factor_normal_equations(G: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R, z`` with ``|R p - z|^2 = p^T G p - 2 b^T p + const`` on the range of ``G``."""
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    keep = w > 1e-13 * w.max()
    Vk, wk = V[:, keep], w[keep]
    R = np.sqrt(wk)[:, None] * Vk.T
    z = (Vk.T @ b) / np.sqrt(wk)
    return R, z


class _PhysicalProblem(NamedTuple):
    R: Array
    z: Array
    theta0: Array
    prior_std: Array


def _physical_residual(theta, args):
    setup, prob = args
    p = full_from_theta(setup, theta)
    return jnp.concatenate([prob.R @ p - prob.z, (theta - prob.theta0) / prob.prior_std])


def _positive_mask(setup: IdentificationSetup) -> np.ndarray:
    """Entries of theta that pass through softplus (armature, viscous, Coulomb)."""
    n, m, nonneg = _split_full(setup)
    return np.concatenate([np.zeros(10 * n, bool), np.ones(n, bool), nonneg])


@eqx.filter_jit
def _lm_block(setup, prob, theta, tol, block):
    """``block`` Levenberg-Marquardt steps from ``theta``, then the projected Newton decrement.

    optimistix stops on small steps in both ``theta`` and every residual entry; a coefficient
    that the data push to zero (``softplus(raw) -> 0``, ``raw -> -inf``) keeps taking ever
    smaller steps and never meets that test. The decrement ``g_F^T H_FF^-1 g_F`` over the free
    entries (all but the positive ones already near zero with the gradient pointing outward, a
    KKT condition) is the cost decrease a Newton step could still bring.
    """
    solver = optx.LevenbergMarquardt(rtol=tol, atol=tol)
    sol = optx.least_squares(
        _physical_residual,
        solver,
        theta,
        args=(setup, prob),
        max_steps=block,
        throw=False,
    )
    th = sol.value
    r = _physical_residual(th, (setup, prob))
    J = jax.jacfwd(_physical_residual)(th, (setup, prob))
    g = J.T @ r
    H = J.T @ J
    pos = jnp.asarray(_positive_mask(setup))
    at_bound = pos & (jax.nn.sigmoid(th) < 1e-2) & (g > 0)
    free = ~at_bound
    Hf = jnp.where(free[:, None] & free[None, :], H, jnp.eye(H.shape[0], dtype=H.dtype))
    gf = jnp.where(free, g, 0.0)
    dec = gf @ jnp.linalg.solve(Hf, gf)
    ok = sol.result == optx.RESULTS.successful
    return th, ok, sol.stats["num_steps"], dec, 0.5 * (r @ r), J


#: cost units are whitened squared torque / 2 (one unit = one standard deviation in
#: log-posterior terms): a change below this is statistically irrelevant
COST_TOL = 1e-2


def _solve_physical(setup, prob, theta, tol, max_steps, block=25):
    """LM in blocks of ``block`` steps until converged or out of steps.

    Converged: optimistix's own test, or a projected Newton decrement below :data:`COST_TOL`,
    or a block of ``block`` steps that lowers the cost by less than :data:`COST_TOL`. The last
    case is the common one on real data: when least squares is not physical, the constrained
    optimum lies on the boundary of the PD cone, which the log-Cholesky chart puts at infinity
    (only the prior keeps it finite), and LM approaches it with ever smaller gains; once those
    gains are far below one standard deviation of the data the estimate is done.
    Returns ``(theta, converged, steps, J)``."""
    steps = 0
    last = np.inf
    while True:
        theta, ok, k, dec, cost, J = _lm_block(setup, prob, theta, tol, block)
        steps += int(k)
        cost = float(cost)
        if _DEBUG:
            print("LM block", steps, bool(ok), float(dec), cost)
        converged = bool(ok) or float(dec) < COST_TOL or last - cost < COST_TOL
        if converged or steps >= max_steps:
            return theta, converged, steps, J
        last = cost


# --------------------------------------------------------------------------------------------
# The result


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
    * ``converged``/``n_steps``: the Levenberg-Marquardt status (``None`` for least squares).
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

    @property
    def base_names(self) -> tuple[str, ...]:
        return self.setup.names

    @property
    def relative_std(self) -> Array:
        """Gautier's relative standard deviation of each base parameter, in %."""
        sd = jnp.sqrt(jnp.clip(jnp.diag(self.base_covariance), 0.0))
        return 100.0 * sd / jnp.abs(self.base_parameters)

    @property
    def friction(self) -> FrictionModel:
        return self.setup.friction

    def predict(self, q, qd, qdd) -> Float[Array, "T n"]:
        """Joint torques ``Phi_base(q, qd, qdd) beta`` for states ``(T, n)`` (or ``(n,)``)."""
        q, qd, qdd = _check_states(self.setup.robot, q=q, qd=qd, qdd=qdd)
        single = q.shape[0] == 1 and np.ndim(qd) == 1
        Phi = identification_regressor(self.setup, q, qd, qdd)
        out = jnp.einsum("tnp,p->tn", Phi, self.base_parameters.astype(Phi.dtype))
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
        n, m, _ = _split_full(s)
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
        }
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
        )


# --------------------------------------------------------------------------------------------
# Boundary checks


def _check_states(robot: Robot, **arrays) -> tuple[Array, ...]:
    n = robot.n_joints
    out = []
    T = None
    for name, x in arrays.items():
        if x is None:
            raise ValueError(
                f"samples have no {name}: pass preprocessed samples (dynid.preprocess(log)) "
                "with q, qd, qdd and tau"
            )
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(robot.T_parent_joint.dtype)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != n:
            raise ValueError(
                f"{name} has shape {tuple(x.shape)} but {robot.name!r} has {n} joints "
                f"({', '.join(robot.joint_names)}): expected (T, {n}) (a joint-count mismatch: "
                "is this the log of another robot?)"
            )
        if T is not None and x.shape[0] != T:
            raise ValueError(f"{name} has {x.shape[0]} samples, the others {T}")
        T = x.shape[0]
        finite = np.isfinite(np.asarray(x))
        if not finite.all():
            rows = np.unique(np.nonzero(~finite)[0])
            raise ValueError(
                f"{name} holds NaN or inf in {rows.size} samples (first: sample {rows[0]}); "
                "drop or repair them (dynid.preprocess interpolates gaps) before identifying"
            )
        out.append(x)
    return tuple(out)


def _sample_arrays(samples) -> tuple[Any, Any, Any, Any]:
    try:
        return samples.q, samples.qd, samples.qdd, samples.tau
    except AttributeError:
        raise TypeError(
            "samples must have q, qd, qdd and tau arrays (T, n), e.g. dynid.preprocess(log); a "
            f"raw JointLog has no accelerations. Got {type(samples).__name__}."
        ) from None


# --------------------------------------------------------------------------------------------
# Public entry point


def identify(
    robot: Robot,
    samples,
    method: Method = "wls",
    friction: str | FrictionModel = "viscous+coulomb",
    eps: float = 0.01,
    offsets: bool = True,
    base=None,
    setup: IdentificationSetup | None = None,
    initial=None,
    prior_std: float = 1.0,
    rcond: float | None = None,
    max_steps: int = 100,
    progress: bool = False,
) -> Identification:
    """Identify the base parameters of ``robot`` from ``samples`` (see the module docstring).

    ``samples`` has ``q, qd, qdd, tau`` arrays ``(T, n)`` (``dynid.preprocess(log)``).
    ``method``: ``"ols"``, ``"wls"`` (default) or ``"physical"``. ``friction``, ``eps`` (rad/s,
    the Coulomb smoothing ``tanh(qd / eps)``) and ``offsets`` choose the friction columns
    (:mod:`dynid.friction`). ``base``: a precomputed ``dynid.base_parameters(robot)``;
    ``setup``: a precomputed :func:`identification_setup` (overrides friction/eps/offsets/base).
    For ``"physical"``: ``initial`` a full vector ``[pi (10 n), Ia (n), friction]`` to start
    from (default: the robot's inertials and armature, the friction of the least-squares
    estimate), ``prior_std`` the prior's width in log-Cholesky coordinates, ``max_steps`` the
    Levenberg-Marquardt budget. Raises ``ValueError`` for wrong shapes, NaN, and
    :class:`NotExcitedError` for data that leave base parameters unexcited.
    """
    if method not in ("ols", "wls", "physical"):
        raise ValueError(f"method must be 'ols', 'wls' or 'physical', got {method!r}")
    if setup is None:
        setup = identification_setup(robot, friction, eps=eps, offsets=offsets, base=base)
    elif setup.robot.n_joints != robot.n_joints:
        raise ValueError("setup was built for another robot")
    q, qd, qdd, tau = _check_states(
        robot, **dict(zip(("q", "qd", "qdd", "tau"), _sample_arrays(samples), strict=True))
    )
    T, n = q.shape
    P = setup.n_base
    if T * n <= P + n:
        raise ValueError(
            f"{T} samples x {n} joints = {T * n} equations for {P} base parameters: need more "
            "samples than parameters (and many more for a useful estimate)"
        )
    bar = _progress(progress, 4 if method == "physical" else 3)
    Phi_full = identification_regressor(setup, q, qd, qdd, full=True)
    Phi = Phi_full[..., jnp.asarray(_base_selection(setup))]
    bar("regressor")
    _check_excitation(Phi, setup.names, rcond)
    cond = _condition_number(Phi)
    ols = least_squares_core(Phi, tau)
    bar("least squares")
    if method == "ols":
        bar("done")
        return Identification(
            setup, "ols", ols.beta, ols.covariance, setup.names, ols.beta, ols.covariance,
            ols.residual_std, jnp.ones(n, Phi.dtype), cond, T,
        )  # fmt: skip
    w = 1.0 / jnp.maximum(ols.residual_std, jnp.finfo(Phi.dtype).tiny)
    wls = least_squares_core(Phi, tau, weights=w)
    bar("weighted least squares")
    if method == "wls":
        return Identification(
            setup, "wls", wls.beta, wls.covariance, setup.names, wls.beta, wls.covariance,
            wls.residual_std, w, cond, T,
        )  # fmt: skip
    return _identify_physical(
        setup, Phi_full, tau, w, wls, cond, initial, prior_std, max_steps, bar
    )


def _identify_physical(setup, Phi_f, tau, w, wls, cond, initial, prior_std, max_steps, bar):
    T, n = tau.shape
    A = np.asarray((Phi_f * w[None, :, None]).reshape(T * n, -1), dtype=np.float64)
    y = np.asarray((tau * w[None, :]).reshape(-1), dtype=np.float64)
    G, b = A.T @ A, A.T @ y
    R, z = _factor_normal_equations(G, b)
    if initial is None:
        initial = _default_initial(setup, np.asarray(wls.beta, dtype=np.float64))
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != (len(setup.full_names),):
        raise ValueError(
            f"initial has shape {initial.shape}, expected ({len(setup.full_names)},): "
            "[10 inertial per link, Ia per joint, friction coefficients per joint]"
        )
    dtype = Phi_f.dtype
    theta0 = jnp.asarray(theta_from_full(setup, initial), dtype)
    prob = _PhysicalProblem(
        jnp.asarray(R, dtype), jnp.asarray(z, dtype), theta0, jnp.asarray(prior_std, dtype)
    )
    eps = float(jnp.finfo(dtype).eps)
    tol = max(1e-10, 10 * eps)
    theta, ok, steps, J = _solve_physical(setup, prob, theta0, tol, max_steps)
    bar("physical (Levenberg-Marquardt)")
    p = full_from_theta(setup, theta)
    # Laplace covariance on theta pushed through p(theta) and the base projection.
    Jn = np.asarray(J, dtype=np.float64)
    cov_theta = np.linalg.pinv(Jn.T @ Jn)
    Jp = np.asarray(jax.jacfwd(lambda t: full_from_theta(setup, t))(theta), dtype=np.float64)
    cov_p = Jp @ cov_theta @ Jp.T
    Kf = _full_to_base(setup)
    beta = Kf @ np.asarray(p, dtype=np.float64)
    r = np.asarray(tau) - np.einsum("tnp,p->tn", np.asarray(Phi_f), np.asarray(p))
    resid_std = np.sqrt(np.sum(r * r, axis=0) / (T - len(setup.names) / n))
    return Identification(
        setup=setup,
        method="physical",
        parameters=p,
        covariance=jnp.asarray(cov_p, dtype),
        names=setup.full_names,
        base_parameters=jnp.asarray(beta, dtype),
        base_covariance=jnp.asarray(Kf @ cov_p @ Kf.T, dtype),
        residual_std=jnp.asarray(resid_std, dtype),
        joint_weights=w,
        condition_number=cond,
        n_samples=T,
        converged=bool(ok),
        n_steps=int(steps),
    )


def _default_initial(setup: IdentificationSetup, beta: np.ndarray) -> np.ndarray:
    """The robot's inertials; its armature, or the least-squares one where ``Ia_j`` is a base
    parameter of its own; the least-squares friction. Positive entries start at >= 10 % of the
    median magnitude of their kind, where softplus still has slope (a start at ~0 would freeze)."""
    robot = setup.robot
    n = robot.n_joints
    n_rb = len(setup.rb_names)
    ia = np.asarray(robot.armature, dtype=np.float64).copy()
    K = np.asarray(setup.K_rb, dtype=np.float64)
    for k, c in enumerate(setup.base_columns):
        j = (c - 10 * n) // 4
        if c >= 10 * n and np.count_nonzero(K[k]) == 1 and ia[j] <= 0:
            ia[j] = beta[k]
    fr = beta[n_rb:].copy()
    _, m, nonneg = _split_full(setup)
    ia = _raise_floor(ia)
    for c in range(m):
        sel = (np.arange(n * m) % m == c) & nonneg
        if sel.any():
            fr[sel] = _raise_floor(fr[sel])
    p_rb = np.asarray(robot.parameters, dtype=np.float64)[_rb_columns(n)]
    p_rb[10 * n :] = ia
    p_cad = np.concatenate([p_rb, fr])
    # Move the prior values by the least change that reproduces the least-squares base
    # parameters (a null-space-minimal correction); theta_from_full then clips the result to
    # the nearest PD pseudo-inertias. This starts LM next to the optimum when LS is nearly
    # physical, and keeps the unidentifiable combinations at their prior values.
    Kf = _full_to_base(setup)
    p_ls = p_cad + np.linalg.pinv(Kf) @ (beta - Kf @ p_cad)
    p_ls[10 * n : 11 * n] = _raise_floor(p_ls[10 * n : 11 * n])
    frl = p_ls[11 * n :]
    for c in range(m):
        sel = (np.arange(n * m) % m == c) & nonneg
        if sel.any():
            frl[sel] = _raise_floor(frl[sel])
    return p_ls


def _raise_floor(x: np.ndarray) -> np.ndarray:
    mag = np.median(np.abs(x)) if np.any(x != 0) else 1e-2
    return np.maximum(x, 0.1 * max(mag, 1e-6))


def _full_to_base(setup: IdentificationSetup) -> np.ndarray:
    """``K_full`` with ``beta = K_full [p_rb, friction]`` (rigid-body block, identity after)."""
    K_rb = np.asarray(setup.K_rb, dtype=np.float64)
    nf = len(setup.friction_names)
    out = np.zeros((K_rb.shape[0] + nf, K_rb.shape[1] + nf))
    out[: K_rb.shape[0], : K_rb.shape[1]] = K_rb
    out[K_rb.shape[0] :, K_rb.shape[1] :] = np.eye(nf)
    return out


def _progress(enabled: bool, total: int):
    if not enabled:
        return lambda stage: None
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc="identify", unit="stage")

    def step(stage: str):
        bar.set_postfix_str(stage)
        bar.update(1)
        if bar.n >= bar.total:
            bar.close()

    return step


# --------------------------------------------------------------------------------------------
# Figures of merit


def rmse(predicted, measured) -> np.ndarray:
    """Per-joint root-mean-square error (N m)."""
    e = np.asarray(predicted) - np.asarray(measured)
    return np.sqrt(np.mean(e * e, axis=0))


def relative_error(predicted, measured) -> float:
    """``|tau_pred - tau_meas|_F / |tau_meas|_F`` over all samples and joints."""
    e = np.asarray(predicted) - np.asarray(measured)
    return float(np.linalg.norm(e) / np.linalg.norm(np.asarray(measured)))
