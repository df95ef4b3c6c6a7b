"""Base (identifiable) parameters by Gautier's numerical method.

The regressor ``W (n x P)`` of a robot has linearly dependent columns: some parameters never act
on the torques (e.g. the inertia of link 1 about axes other than joint 1's), others only act in
fixed linear combinations (the mass of a distal link regroups with the inertia of the proximal
ones). Stacking ``W`` over random states in general position exposes exactly the dependencies
that hold for every state (Gautier, "Numerical calculation of the base inertial parameters of
robots", J. Robotic Systems 8(4), 1991):

1. Stack ``W_s`` over ``n_samples`` random states (uniform in the position limits, normal
   velocities and accelerations) and scale its columns to unit norm (columns that are zero are
   parameters with no effect at all).
2. The numerical rank ``b`` comes from a QR decomposition with column pivoting
   (``scipy.linalg.qr(..., pivoting=True)``): ``|R_kk| > tol |R_00|``.
3. The base set is the first ``b`` independent columns in parameter order (a QR without pivoting,
   Gautier's choice, so the result does not depend on the samples); the dependent columns satisfy
   ``W_d = W_b beta`` exactly, with ``beta`` from least squares on the stack.
4. ``p_base = K p`` with ``K = [1 beta]`` (in the base / dependent column positions), so that
   ``W_base K p = W p`` for every state, and the report writes each base parameter as the group
   ``p_b + sum_d beta_bd p_d``.

``include`` selects the parameter kinds that enter (``"inertial"``, ``"armature"``,
``"friction"``, ``"offset"``); columns that are left out do not appear in ``K``, and then
``W_base K p`` equals the torque of the included parameters only.

``static=True`` stacks states at rest (``qd = qdd = 0``): the regressor is then that of the
gravity torques, ``g(q) = W(q, 0, 0) p``, in which only each link's mass and first moment
``m c`` act (the inertia tensors and rotor inertias have no effect), so the base set is that of
the gravity subspace: what a quasi-static log determines (:mod:`dynid.identification.quasistatic`).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jaxtyping import Array, Float

from dynid.model.robot import Robot

__all__ = ["BaseParameters", "base_parameters", "random_states"]

KINDS = ("inertial", "armature", "friction", "offset")
_CHUNK = 8


class BaseParameters(eqx.Module):
    """The base parameters of a robot: count, names, the projection ``K`` and the groups."""

    robot: Robot
    projection: Float[Array, "b p"]
    indices: tuple[int, ...] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    groups: tuple[str, ...] = eqx.field(static=True)
    unidentifiable: tuple[str, ...] = eqx.field(static=True)
    regrouped: tuple[str, ...] = eqx.field(static=True)
    include: tuple[str, ...] = eqx.field(static=True)
    rank_tol: float = eqx.field(static=True)
    condition_number: float = eqx.field(static=True)
    static: bool = eqx.field(static=True, default=False)

    @property
    def count(self) -> int:
        return len(self.indices)

    @property
    def values(self) -> Float[Array, " b"]:
        """The base parameters of the robot's own parameter vector, ``K p``."""
        return self.projection @ self.robot.parameters

    def project(self, p) -> Float[Array, "... b"]:
        """``p_base = K p`` for a full parameter vector (or a batch of them, last axis)."""
        return jnp.asarray(p) @ self.projection.T

    def regressor(self, q, qd, qdd) -> Float[Array, "*N n b"]:
        """Base regressor ``W_base`` (the base columns of ``W``): ``W_base K p = W p``."""
        W = self.robot.regressor(q, qd, qdd)
        return W[..., jnp.asarray(self.indices)]

    def report(self) -> str:
        """Human-readable account: counts, unidentifiable parameters and the regrouped sets."""
        rest = ", at rest: gravity only" if self.static else ""
        lines = [
            f"Base parameters of {self.robot.name!r} ({', '.join(self.include)}{rest}): "
            f"{self.count} "
            f"of {len(self.robot.parameter_names)} "
            f"(rank tol {self.rank_tol:g}, condition number of the scaled stack "
            f"{self.condition_number:.3g})",
            "",
            f"No effect on any torque (unidentifiable, {len(self.unidentifiable)}):",
        ]
        lines += [f"  {n}" for n in self.unidentifiable] or ["  (none)"]
        lines += ["", f"Identifiable only in combination (regrouped, {len(self.regrouped)}):"]
        lines += [f"  {n}" for n in self.regrouped] or ["  (none)"]
        lines += ["", "Base parameters (p_base = K p):"]
        lines += [f"  [{k:2d}] {g}" for k, g in enumerate(self.groups)]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"BaseParameters({self.robot.name!r}, count={self.count})"


def random_states(robot: Robot, n_samples: int, seed: int = 0):
    """Random ``(q, qd, qdd)``: ``q`` uniform within the position limits (``[-pi, pi]`` where a
    limit is infinite), ``qd`` and ``qdd`` standard normal. Numpy float64 arrays ``(N, n)``."""
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    lo = np.where(np.isfinite(robot.lower), np.asarray(robot.lower), -np.pi)
    hi = np.where(np.isfinite(robot.upper), np.asarray(robot.upper), np.pi)
    q = rng.uniform(lo, hi, size=(n_samples, n))
    qd = rng.normal(size=(n_samples, n))
    qdd = rng.normal(size=(n_samples, n))
    return q, qd, qdd


def _format_group(base: str, coefs: Sequence[tuple[float, str]]) -> str:
    s = base
    for c, name in coefs:
        sign = "-" if c < 0 else "+"
        s += f" {sign} {abs(c):.6g} {name}"
    return s


def base_parameters(
    robot: Robot,
    n_samples: int = 100,
    seed: int = 0,
    tol: float = 1e-8,
    include: Sequence[str] = ("inertial",),
    static: bool = False,
) -> BaseParameters:
    """Numerical base parameters of ``robot`` (Gautier's QR method, see the module docstring).

    ``include``: the parameter kinds considered, any of ``"inertial"``, ``"armature"``,
    ``"friction"`` (viscous and Coulomb), ``"offset"``, or ``"all"``. ``static=True``: states
    at rest, the base parameters of the gravity torques alone (module docstring).
    """
    if isinstance(include, str):
        include = (include,)
    include = tuple(include)
    if include == ("all",):
        include = KINDS
    bad = [k for k in include if k not in KINDS]
    if bad:
        raise ValueError(f"include has unknown kinds {bad}; choose from {KINDS} or 'all'")
    if n_samples * robot.n_joints < robot.n_parameters:
        raise ValueError(
            f"n_samples={n_samples} gives {n_samples * robot.n_joints} equations for "
            f"{robot.n_parameters} parameters; use more samples"
        )
    kinds = robot.parameter_kinds()
    cols = np.flatnonzero(np.isin(kinds, include))
    names_all = robot.parameter_names
    n_samples = -(-int(n_samples) // _CHUNK) * _CHUNK  # round up to whole chunks
    q, qd, qdd = random_states(robot, n_samples, seed)
    if static:
        qd, qdd = np.zeros_like(qd), np.zeros_like(qdd)
    # fixed-size chunks: one compiled regressor serves every n_samples
    chunks = [
        robot.regressor(*(x[k : k + _CHUNK] for x in (q, qd, qdd)))
        for k in range(0, n_samples, _CHUNK)
    ]
    W = np.concatenate([np.asarray(c, np.float64) for c in chunks])
    Ws = W.reshape(-1, W.shape[-1])[:, cols]
    # in float32 (x64 disabled) the regressor carries ~1e-7 relative rounding: widen the rank
    # tolerance to a thousand ulps of the regressor's dtype
    eps = float(jnp.finfo(chunks[0].dtype).eps)
    tol = max(tol, 1e3 * eps)
    norms = np.linalg.norm(Ws, axis=0)
    zero = norms <= max(1e-10, 1e3 * eps) * norms.max()
    live = cols[~zero]
    A = Ws[:, ~zero] / norms[~zero]
    # rank from the pivoted QR (robust), base set from the unpivoted QR in parameter order
    _, R, piv = scipy.linalg.qr(A, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > tol * d[0]))
    _, R0 = scipy.linalg.qr(A, mode="economic")
    d0 = np.abs(np.diag(R0))
    sel = np.flatnonzero(d0 > tol * d[0])
    if sel.size != rank:
        # a near-tie made the ordered choice disagree with the rank: fall back to the pivots
        sel = np.sort(piv[:rank])
    dep = np.setdiff1d(np.arange(A.shape[1]), sel)
    # beta from the normal equations of the (column-scaled, well-conditioned) base block: small
    # Gram matrices instead of an SVD-based lstsq on the tall stack
    G = A.T @ A
    Gbb = G[np.ix_(sel, sel)]
    beta = scipy.linalg.solve(Gbb, G[np.ix_(sel, dep)], assume_a="pos")
    # back to unscaled parameters: W_d = W_b beta_u with beta_u = diag(1/n_b) beta diag(n_d)
    nb, nd = norms[~zero][sel], norms[~zero][dep]
    beta_u = beta * nd[None, :] / nb[:, None]
    beta_u[np.abs(beta) < 1e-9] = 0.0
    K = np.zeros((rank, robot.n_parameters))
    base_idx = live[sel]
    dep_idx = live[dep]
    K[np.arange(rank), base_idx] = 1.0
    K[:, dep_idx] = beta_u
    groups = []
    for k, b in enumerate(base_idx):
        coefs = [(beta_u[k, j], names_all[dep_idx[j]]) for j in range(dep.size) if beta_u[k, j]]
        groups.append(_format_group(names_all[b], coefs))
    ev = np.linalg.eigvalsh(Gbb)
    return BaseParameters(
        robot=robot,
        projection=jnp.asarray(K),
        indices=tuple(int(i) for i in base_idx),
        names=tuple(names_all[i] for i in base_idx),
        groups=tuple(groups),
        unidentifiable=tuple(names_all[i] for i in cols[zero]),
        regrouped=tuple(names_all[i] for i in dep_idx),
        include=include,
        rank_tol=tol,
        condition_number=float(np.sqrt(ev[-1] / ev[0])),
        static=bool(static),
    )
