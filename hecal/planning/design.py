r"""Pose planning: choose the robot poses that make X (and Z) best determined.

Given candidate robot poses ``T_base_gripper`` (what the robot can reach and the tracker can
see, e.g. from :func:`hecal.planning.workspace.candidate_poses`), a prior estimate of ``X`` and
``Z`` and the noise model, :func:`plan_poses` picks ``n`` of them that minimise a criterion of the
predicted covariance, the inverse of the Fisher information of ``hecal.ml.bound`` (the Cramer-Rao
bound, attained to first order by the ML estimate of ``hecal.calibrate``).

Information
-----------
The sensor pose each candidate would give is predicted from the prior (``T_cam_target =
Z^-1 T_base_gripper X`` for eye-to-hand); the problem builder of the setup carries the noise
through its inversions, and :func:`hecal.ml.bound.information_factors` gives each candidate's
whitened Jacobian ``W_c`` (6 x p, p = 12 for X and Z). Poses are independent measurements, so
a set ``S`` has the information ``F_S = F_0 + sum_{c in S} W_c^T W_c`` (``F_0``: the poses already
taken): adding a pose is an exact rank-6 update. Every greedy step evaluates
``F + W_c^T W_c`` for all candidates at once (``jax.vmap``) and inverts it by Cholesky; at
p = 12 that costs what Woodbury's 6 x 6 form costs and never cancels.

Until the poses determine X and Z, ``F`` is singular; the criteria are evaluated on
``F + R`` with ``R = 1e-8 diag(mean_c W_c^T W_c)`` (a prior worth 10^-8 of an average pose, so
unit-free). The first picks are then those that open new directions, as they should; the
standard deviations reported are those of ``F`` itself
(``hecal.ml.bound.covariance_from_information``:
``+inf`` along unobservable directions).

Criteria (of the covariance ``C`` of ``of="X"``, the 6 x 6 block of X, or ``of="XZ"``, all 12;
expressed in mm and deg so that the unit-dependent ones weigh 1 mm like 1 deg):

* ``"d"``: ``log det C`` (D-optimal; unit-free up to a constant);
* ``"a"``: ``trace C`` (mm^2 + deg^2);
* ``"e"``: ``lambda_max(C)``;
* ``"rotation"``: trace of X's rotation block (deg^2); ``"translation"``: of X's translation
  block (mm^2);
* ``"balanced"``: both blocks of X at once, unit-free (a standardised maximin criterion; Dette
  1997, *J. R. Stat. Soc. B* 59, 97-110; Atkinson, Donev & Tobias 2007, ch. 21):

      max( tr C_rot / (b_rot tr*_rot),  tr C_trans / (b_trans tr*_trans) ),

  ``tr*`` the trace of the planner's own plan for that block alone (``"rotation"``,
  ``"translation"``: the same ``n``, taken poses and exchange) and ``b = balance`` (1, 1 by
  default). Minimising it maximises the smaller of the two A-efficiencies ``tr* / tr C``
  (relative to what the planner achieves for each block alone). In a small workspace the two
  pull apart: X's translation is determined through the spread of the rotations (its error, in
  the gripper's frame, is that of Z's translation at the flange, seen through ``R_i - R_j``; to
  first order ``tr C_trans >= 9 sigma_t^2 / (2 n theta^2)``, ``theta`` the cone's half-angle and
  ``sigma_t^2`` the robot's plus the tracker's translation variance per pose), so its best plan
  puts every pose on the cone's edge, some at the box's centre, while the rotation's best plan
  also puts every pose at a corner of the box. ``balance=(1.1, 1)`` puts translation first:
  rotation's trace binds only above 1.1 times its own best (times translation's ratio).

Greedy selection, then optionally Fedorov's exchange (Fedorov 1972; Atkinson, Donev & Tobias,
*Optimum Experimental Designs*, 2007, ch. 12): swap a chosen pose for an unchosen one while that
lowers the criterion, until no single swap does. For ``"d"`` with ``of="XZ"``,
``log det(F + R)`` is monotone submodular in the set, so greedy attains at least ``1 - 1/e`` of the
best achievable gain over ``log det(F_0 + R)`` (Nemhauser, Wolsey & Fisher 1978). The other
criteria have no such guarantee and one exchange can stop at a local optimum; with ``restarts``
the exchange also starts from that many random ``n``-subsets (``numpy.random.default_rng(seed)``)
and the best swap-optimal plan is kept.

Stopping rule: with ``target_std=(rot, trans)`` (rad, m) poses are added until the worst
direction of X's rotation, ``sqrt(lambda_max(C_rot))``, and of its translation reach the
target, or until ``n`` poses (or the candidates) are used up; the plan then names the direction
that stays weak, in the frame X maps from (the gripper's for eye-to-hand).

References: Yang, Rebello & Waslander 2023 (next-best hand-eye pose by information gain);
Kalibr's information-theoretic data selection (Maye, Furgale & Siegwart 2013).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from hecal.ml.bound import covariance_from_information, information_factors
from hecal.ml.noise import NoiseModel
from hecal.ml.padding import bucket
from hecal.problem import build
from hecal.setups import FRAMES
from robocal import lie

__all__ = [
    "CRITERIA",
    "PLANNING_SETUPS",
    "Plan",
    "plan_poses",
    "expected_sensor_poses",
    "candidate_information",
    "criterion_value",
    "weak_direction",
]

CRITERIA: tuple[str, ...] = ("d", "a", "e", "rotation", "translation", "balanced")
#: setups whose poses can be planned (absolute poses; a motion pair is not a robot pose)
PLANNING_SETUPS: tuple[str, ...] = ("eye_to_hand", "eye_in_hand", "robot_world")
#: the regulariser R = REGULARISER * diag(mean candidate information) (module docstring)
REGULARISER = 1e-8
#: the criterion must fall by this fraction of its magnitude for a swap to count (rounding)
EXCHANGE_RTOL = 1e-10
_MM, _DEG = 1e3, float(np.rad2deg(1.0))
_AXES = ("x", "y", "z")


class Plan(eqx.Module):
    """The poses :func:`plan_poses` chose, with the predicted uncertainty after each.

    Attributes:
        indices: ``(n,)`` into the candidates, in the order taken (after exchange, the swapped
            pose sits where the one it replaced was).
        std: ``(n, p)`` predicted standard deviations (m, rad) of ``delta`` (X then Z, each
            translation then rotation; ``hecal.Estimate.covariance``'s layout) after each added
            pose, the poses already taken included; ``+inf`` while a direction is unobservable.
        criterion: ``(n,)`` the criterion (of the regularised information) after each pose.
        information: ``(p, p)`` Fisher information of the taken and planned poses.
        covariance: ``(p, p)`` its inverse (``+inf`` along unobservable directions).
        reached: with ``target_std``, whether the target was reached, else ``None``.
        message: the plan in words (with ``target_std``: how many poses, or the weak direction).
        weak: the weakest direction of X in words (``weak_direction``).
        reference: with ``"balanced"``, its divisors ``(b_rot tr*_rot, b_trans tr*_trans)``
            (deg^2, mm^2; module docstring), else ``None``.
    """

    indices: Int[np.ndarray, " n"]
    std: Float[np.ndarray, "n p"]
    criterion: Float[np.ndarray, " n"]
    information: Float[np.ndarray, "p p"]
    covariance: Float[np.ndarray, "p p"]
    reached: bool | None = eqx.field(static=True)
    message: str = eqx.field(static=True)
    weak: str = eqx.field(static=True)
    criterion_name: str = eqx.field(static=True)
    of: str = eqx.field(static=True)
    reference: tuple[float, float] | None = eqx.field(static=True, default=None)

    @property
    def n(self) -> int:
        """Number of planned poses."""
        return int(len(self.indices))

    @property
    def std_X(self) -> Float[np.ndarray, "n 6"]:
        """Predicted standard deviations of X after each pose (m, rad)."""
        return self.std[:, :6]


# ------------------------------------------------------------------------------- information


def expected_sensor_poses(
    setup: str, T_base_gripper: Float[Array, "M 4 4"], X: Float[Array, "4 4"], Z
) -> Float[Array, "M 4 4"]:
    """The sensor poses the robot poses would give under ``(X, Z)`` (no noise).

    ``eye_to_hand``: ``T_cam_target = Z^-1 T_base_gripper X``; ``eye_in_hand``:
    ``T_cam_target = (Z^-1 T_base_gripper X)^-1``; ``robot_world``: ``T_cam_world =
    Z T_base_gripper^-1 X^-1`` (the frames of ``hecal.problem``'s table).
    """
    T = jnp.asarray(T_base_gripper)
    X, Z = jnp.asarray(X, T.dtype), jnp.asarray(Z, T.dtype)
    if setup == "eye_to_hand":
        return lie.inverse(Z) @ T @ X
    if setup == "eye_in_hand":
        return lie.inverse(lie.inverse(Z) @ T @ X)
    if setup == "robot_world":
        return Z @ lie.inverse(T) @ lie.inverse(X)
    raise ValueError(f"setup={setup!r}: poses can be planned for {', '.join(PLANNING_SETUPS)}.")


_factors_jit = jax.jit(information_factors)


def candidate_information(
    T_base_gripper: Float[Array, "M 4 4"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"],
    noise: NoiseModel,
    setup: str = "eye_to_hand",
) -> Float[Array, "M 6 12"]:
    """Each robot pose's whitened Jacobian ``W_c``: the pose adds ``W_c^T W_c`` to the
    information on ``(X, Z)`` (``hecal.ml.bound.information_factors`` on the predicted poses,
    with the noise carried through the setup's inversions by its problem builder).

    The poses are padded to ``hecal.ml.padding.bucket(M)`` with copies of the first, and the noise
    passed as full covariances, so that one compiled program serves every setup, noise model
    and nearby number of candidates (a compilation costs seconds; the padding rows are cut off).
    """
    T = np.asarray(T_base_gripper)
    M = T.shape[0]
    T_in = np.concatenate([T, np.repeat(T[:1], bucket(M) - M, axis=0)])
    T_sensor = np.asarray(expected_sensor_poses(setup, T_in, X, Z))
    problem = build(setup, T_in, T_sensor, noise)
    dtype = problem.A.dtype
    SA, SB = problem.noise.covariances(T_in.shape[0], dtype)
    W = _factors_jit(
        problem.A,
        problem.B,
        jnp.asarray(X, dtype),
        jnp.asarray(Z, dtype),
        NoiseModel.from_covariances(SA, SB),
    )
    return W[:M]


# --------------------------------------------------------------------------------- criteria


def _block(of: str, criterion: str) -> tuple[np.ndarray, np.ndarray]:
    """Indices into theta and their unit scales (mm, deg) for a criterion."""
    if criterion == "rotation":
        return np.arange(3, 6), np.full(3, _DEG)
    if criterion == "translation":
        return np.arange(0, 3), np.full(3, _MM)
    idx = np.arange(6 if of == "X" else 12)
    scale = np.tile(np.r_[np.full(3, _MM), np.full(3, _DEG)], len(idx) // 6)
    return idx, scale


def criterion_value(
    covariance: Float[Array, "p p"],
    criterion: str = "d",
    of: str = "X",
    reference: Float[Array, " 2"] | None = None,
) -> Float[Array, ""]:
    """The criterion of a (finite) covariance in m / rad, evaluated in mm / deg (module
    docstring); ``"balanced"`` needs ``reference``, its divisors (deg^2, mm^2)."""
    if criterion == "balanced":
        if reference is None:
            raise ValueError(
                "criterion 'balanced' needs reference=(rotation deg^2, translation mm^2), the "
                "traces it divides by (Plan.reference)."
            )
        rot = criterion_value(covariance, "rotation", of)
        trans = criterion_value(covariance, "translation", of)
        return jnp.maximum(rot / reference[0], trans / reference[1])
    idx, scale = _block(of, criterion)
    C = covariance[jnp.ix_(idx, idx)] * jnp.outer(scale, scale)
    if criterion == "d":
        return jnp.linalg.slogdet(C)[1]
    if criterion == "e":
        return jnp.linalg.eigvalsh(0.5 * (C + C.T))[-1]
    return jnp.trace(C)


def _regularised_covariance(F):
    L = jnp.linalg.cholesky(0.5 * (F + F.T))
    Linv = jax.scipy.linalg.solve_triangular(L, jnp.eye(F.shape[0], dtype=F.dtype), lower=True)
    return Linv.T @ Linv


def _scores(F, W, available, reference, criterion: str, of: str):
    """The criterion after adding each candidate to the (regularised) information ``F``;
    ``+inf`` where a candidate is not available (``reference``: of ``"balanced"``, traced so
    that one program serves every reference)."""

    def one(Wc):
        return criterion_value(_regularised_covariance(F + Wc.T @ Wc), criterion, of, reference)

    return jnp.where(available, jax.vmap(one)(W), jnp.inf)


_scores_jit = jax.jit(_scores, static_argnames=("criterion", "of"))


def _scores_padded(F, W, available, criterion, of, reference=None):
    """:func:`_scores` on the candidates padded to ``bucket(M)`` (unavailable), one program per
    bucket."""
    M = W.shape[0]
    m = bucket(M) - M
    Wp = jnp.concatenate([W, jnp.repeat(W[:1], m, axis=0)])
    avail = np.concatenate([np.asarray(available, bool), np.zeros(m, bool)])
    ref = jnp.ones(2, F.dtype) if reference is None else jnp.asarray(reference, F.dtype)
    return _scores_jit(F, Wp, jnp.asarray(avail), ref, criterion, of)[:M]


# ------------------------------------------------------------------------------ the stopping rule


def _frame_words(setup: str) -> str:
    """The frame X maps from, in words: ``T_gripper_target`` -> ``"the gripper's"``."""
    return f"the {FRAMES[setup][0].split('_')[1]}'s"


def _axis_words(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= 0.9:
        return f"{_AXES[k]} axis"
    return "axis (" + ", ".join(f"{c:+.2f}" for c in v) + ")"


def weak_direction(
    information: Float[np.ndarray, "p p"], X: Float[np.ndarray, "4 4"], setup: str
) -> tuple[float, float, tuple]:
    """X's worst rotation and translation standard deviations (rad, m: ``sqrt(lambda_max)``
    of each 3 x 3 block of the covariance, ``+inf`` when the information leaves a direction of X
    undetermined) and their directions ``(rotation, translation, frame words)``, unit vectors in
    the frame X maps from (the gripper's for eye-to-hand).

    ``delta`` perturbs X on the right (in the target's frame for eye-to-hand); ``R_X`` takes
    its directions to the frame X maps from (``R exp(w) = exp(R_X w) R``).
    """
    c = covariance_from_information(jnp.asarray(information))
    C = np.asarray(c.covariance, dtype=np.float64)[:6, :6]
    R = np.asarray(X, dtype=np.float64)[:3, :3]
    null = np.asarray(c.null_space)[:6, : int(np.shape(information)[0]) - int(c.rank)]
    out = {}
    for blk, kind in ((slice(3, 6), "rotation"), (slice(0, 3), "translation")):
        S = C[blk, blk]
        if np.all(np.isfinite(S)):
            lam, V = np.linalg.eigh(0.5 * (S + S.T))
            out[kind] = (float(np.sqrt(max(lam[-1], 0.0))), V[:, -1])
            continue
        # the null direction with the largest part in this block (it couples X with Z)
        parts = null[blk]
        k = int(np.argmax(np.linalg.norm(parts, axis=0)))
        out[kind] = (np.inf, parts[:, k] / np.linalg.norm(parts[:, k]))
    dirs = []
    for kind in ("rotation", "translation"):
        v = R @ out[kind][1]
        dirs.append(v if v[np.argmax(np.abs(v))] > 0 else -v)
    return out["rotation"][0], out["translation"][0], (dirs[0], dirs[1], _frame_words(setup))


def _deg(s: float) -> str:
    return "unobservable" if not np.isfinite(s) else f"{np.rad2deg(s):.3g} deg"


def _mm(s: float) -> str:
    return "unobservable" if not np.isfinite(s) else f"{1e3 * s:.3g} mm"


def _weak_words(s_rot, s_tr, dirs, target) -> str:
    v_rot, v_tr, where = dirs
    rot = f"rotation about {where} {_axis_words(v_rot)} ({_deg(s_rot)})"
    tr = f"translation along {where} {_axis_words(v_tr)} ({_mm(s_tr)})"
    if not np.isfinite(s_rot) and not np.isfinite(s_tr):
        return f"{rot}; {tr}"
    if target is None:  # the weaker relative to 0.1 deg : 0.5 mm, the seed's aim
        target = (np.deg2rad(0.1), 0.5e-3)
    return rot if s_rot / target[0] >= s_tr / target[1] else tr


# ------------------------------------------------------------------------------------ checks


def _check_target(target_std):
    if target_std is None:
        return None
    try:
        rot, trans = (float(v) for v in target_std)
    except (TypeError, ValueError):
        raise ValueError(
            f"target_std={target_std!r}: give (rotation rad, translation m), e.g. "
            "(np.deg2rad(0.1), 0.5e-3) for 0.1 deg and 0.5 mm."
        ) from None
    if not (rot > 0 and trans > 0 and np.isfinite(rot) and np.isfinite(trans)):
        raise ValueError(f"target_std={target_std!r}: both standard deviations must be > 0.")
    if rot > 0.2 or trans > 0.05:
        raise ValueError(
            f"target_std={target_std!r} is (rotation rad, translation m); {rot} rad / {trans} m "
            "is not a calibration target: was it given in deg / mm? Pass "
            "(np.deg2rad(deg), mm / 1000)."
        )
    return rot, trans


def _check_noise(noise):
    if not isinstance(noise, NoiseModel):
        raise TypeError(
            f"noise must be a hecal.NoiseModel, got {type(noise).__name__}: e.g. "
            "hecal.NoiseModel(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4) (rad, m)."
        )
    if bool(noise.is_unspecified):
        raise ValueError(
            "plan_poses needs the noise model (the information is in its units): give the "
            "standard deviations (rad, m) of the robot and tracker poses."
        )
    for name in ("rot_A", "trans_A", "rot_B", "trans_B", "cov_A", "cov_B"):
        v = getattr(noise, name)
        if v is not None and np.ndim(v) not in ((0,) if "cov" not in name else (2,)):
            raise ValueError(
                f"NoiseModel.{name} has one value per measurement; plan_poses needs one model "
                "for every pose (scalars, or a (6, 6) covariance)."
            )


def _check_indices(taken_idx, M):
    idx = np.asarray(taken_idx, dtype=int).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= M):
        raise ValueError(f"taken_indices must index the {M} candidates; got {idx.tolist()}.")
    return idx


# --------------------------------------------------------------------------------- the planner


def plan_poses(
    candidates: Float[Array, "M 4 4"],
    X: Float[Array, "4 4"],
    Z: Float[Array, "4 4"],
    noise: NoiseModel,
    n: int,
    setup: str = "eye_to_hand",
    criterion: str = "d",
    *,
    of: str = "X",
    taken: Float[Array, "K 4 4"] | None = None,
    exchange: bool = False,
    target_std: tuple[float, float] | None = None,
    max_exchange_passes: int = 20,
    restarts: int = 0,
    seed: int = 0,
    balance: tuple[float, float] = (1.0, 1.0),
) -> Plan:
    """Choose ``n`` of the candidate robot poses that minimise ``criterion`` of the predicted
    covariance of X (and Z); see the module docstring for the criteria and the method.

    ``candidates``: robot poses ``T_base_gripper`` (m) the robot can reach and the tracker see.
    ``X``, ``Z``: the prior estimate, in the frames of ``setup`` (``hecal.setups.FRAMES``).
    ``noise``: the ``hecal.NoiseModel`` of the robot (A part) and sensor (B part) poses, one
    model for every pose (rad, m).
    ``n``: the number of poses to plan (with ``target_std``: the most to plan).
    ``setup``: ``"eye_to_hand"`` (the knee rig), ``"eye_in_hand"`` or ``"robot_world"``.
    ``criterion``: one of ``CRITERIA``.
    ``of``: ``"X"`` (the criterion of X's covariance, Z a nuisance) or ``"XZ"`` (both).
    ``taken``: robot poses already taken (their information is the plan's start).
    ``exchange``: refine the greedy plan by Fedorov's exchange (no single swap improves it).
    ``target_std``: ``(rotation rad, translation m)``: stop when X's worst rotation and
    translation standard deviations reach them.
    ``restarts``: with ``exchange``, also exchange from this many random ``n``-subsets
    (``numpy.random.default_rng(seed)``) and keep the best (module docstring).
    ``balance``: ``(rotation, translation)`` of ``"balanced"``: how far each block's trace may
    rise over its own best, relatively (``(1.1, 1)``: translation first, rotation within
    10 %).

    Returns :class:`Plan`: the indices chosen, the predicted std after each pose, the information.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion={criterion!r}; use one of {', '.join(CRITERIA)}.")
    if of not in ("X", "XZ"):
        raise ValueError(f"of={of!r}; use 'X' (X's covariance, Z a nuisance) or 'XZ' (both).")
    if setup not in PLANNING_SETUPS:
        raise ValueError(f"setup={setup!r}; poses can be planned for {', '.join(PLANNING_SETUPS)}.")
    cand = lie.check_poses(candidates, "candidates")
    if cand.ndim != 3:
        raise ValueError(f"candidates: a stack of robot poses (M, 4, 4); got shape {cand.shape}.")
    M = cand.shape[0]
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be a positive int (the number of poses to plan), got {n!r}.")
    if n > M:
        raise ValueError(
            f"n = {n} poses asked for but there are only {M} candidates; generate more "
            "candidates (hecal.planning.workspace.candidate_poses) or plan fewer."
        )
    if not isinstance(restarts, int | np.integer) or restarts < 0:
        raise ValueError(f"restarts must be an int >= 0, got {restarts!r}.")
    if restarts and not exchange:
        raise ValueError("restarts are starts of the exchange: pass exchange=True with them.")
    try:
        balance = tuple(float(b) for b in balance)
    except (TypeError, ValueError):
        balance = ()
    if len(balance) != 2 or not all(np.isfinite(b) and b > 0 for b in balance):
        raise ValueError(
            f"balance={balance!r}: two factors > 0 (rotation, translation), e.g. (1.1, 1.0)."
        )
    X = lie.check_poses(X, "X")
    Z = lie.check_poses(Z, "Z")
    _check_noise(noise)
    target = _check_target(target_std)
    dtype = cand.dtype
    K = 0
    if taken is not None:
        taken = lie.check_poses(taken, "taken")
        taken = taken.reshape(-1, 4, 4).astype(dtype)
        K = taken.shape[0]
    allposes = cand if K == 0 else np.concatenate([taken, cand])
    W_all = candidate_information(allposes, X, Z, noise, setup)
    W_taken, W = W_all[:K], W_all[K:]
    p = W.shape[-1]
    G = jnp.einsum("mki,mkj->mij", W, W)  # each candidate's information
    R = REGULARISER * jnp.diag(jnp.diagonal(jnp.mean(G, axis=0)))
    F0 = jnp.einsum("mki,mkj->ij", W_taken, W_taken) if K else jnp.zeros((p, p), dtype)

    rest = (exchange, restarts, seed, max_exchange_passes)
    reference = None
    if criterion == "balanced":
        # each block's own best, by the same method, sets its scale (module docstring)
        best = [_select(F0, G, R, W, n, c, of, None, *rest)[1] for c in ("rotation", "translation")]
        reference = (balance[0] * best[0], balance[1] * best[1])
    chosen, _, reached, F = _select(
        F0, G, R, W, n, criterion, of, reference, *rest, target=target, X=X, setup=setup
    )
    # the per-pose figures of the plan, in its order
    Fk = F0
    crit_values, stds = [], []
    for j in chosen:
        Fk = Fk + G[j]
        crit_values.append(
            float(criterion_value(_regularised_covariance(Fk + R), criterion, of, reference))
        )
        stds.append(np.sqrt(np.diagonal(np.asarray(covariance_from_information(Fk).covariance))))
    cov = np.asarray(covariance_from_information(F).covariance)
    s_rot, s_tr, dirs = weak_direction(F, X, setup)
    weak = _weak_words(s_rot, s_tr, dirs, target)
    message = _message(len(chosen), K, s_rot, s_tr, weak, target, reached, M)
    return Plan(
        indices=np.asarray(chosen, dtype=int),
        std=np.stack(stds),
        criterion=np.asarray(crit_values),
        information=np.asarray(F),
        covariance=cov,
        reached=reached,
        message=message,
        weak=weak,
        criterion_name=criterion,
        of=of,
        reference=reference,
    )


def _greedy(F0, G, R, W, n, criterion, of, reference, target=None, X=None, setup=None):
    """Greedy selection: the best single addition at each step; with ``target``, stop at the
    first pose that reaches it. Returns ``(chosen, reached, F)``."""
    M = G.shape[0]
    chosen: list[int] = []
    reached = None
    F = F0
    for _ in range(n):
        available = np.ones(M, bool)
        available[chosen] = False
        s = _scores_padded(F + R, W, available, criterion, of, reference)
        j = int(jnp.argmin(s))
        chosen.append(j)
        F = F + G[j]
        if target is not None:
            s_rot, s_tr, _ = weak_direction(F, X, setup)
            if s_rot <= target[0] and s_tr <= target[1]:
                reached = True
                break
    if target is not None and reached is None:
        reached = False
    return chosen, reached, F


def _select(
    F0, G, R, W, n, criterion, of, reference, exchange, restarts, seed, max_passes, **target
):
    """Greedy, then (``exchange``) Fedorov's exchange from it and from ``restarts`` random
    ``n``-subsets, the best kept. Returns ``(chosen, criterion value, reached, F)``."""
    chosen, reached, F = _greedy(F0, G, R, W, n, criterion, of, reference, **target)
    value = float(criterion_value(_regularised_covariance(F + R), criterion, of, reference))
    if not exchange:
        return chosen, value, reached, F
    rng = np.random.default_rng(seed)
    starts = [chosen] + [
        [int(j) for j in rng.choice(G.shape[0], len(chosen), replace=False)]
        for _ in range(restarts)
    ]
    best = None
    for start in starts:
        c, Fc, v = _exchange(start, F0, G, R, W, criterion, of, reference, max_passes)
        if best is None or v < best[1]:
            best = (c, v, Fc)
    return best[0], best[1], reached, best[2]


def _exchange(chosen, F0, G, R, W, criterion, of, reference, max_passes):
    """Fedorov's exchange: the best single swap of each planned pose, while one improves.
    Returns ``(chosen, F, criterion value)``."""
    chosen = list(chosen)
    M = G.shape[0]
    F = F0 + sum(G[j] for j in chosen)
    current = float(criterion_value(_regularised_covariance(F + R), criterion, of, reference))
    for _ in range(max_passes):
        improved = False
        for pos in range(len(chosen)):
            F_minus = F - G[chosen[pos]]
            available = np.ones(M, bool)
            available[chosen] = False  # the pose itself stays out: keeping it is no swap
            s = _scores_padded(F_minus + R, W, available, criterion, of, reference)
            j = int(jnp.argmin(s))
            if float(s[j]) < current - EXCHANGE_RTOL * abs(current):
                chosen[pos] = j
                F = F_minus + G[j]
                current = float(s[j])
                improved = True
        if not improved:
            break
    return chosen, F, current


def _message(n_planned, K, s_rot, s_tr, weak, target, reached, M) -> str:
    have = f"X's worst standard deviations {_deg(s_rot)} (rotation) and {_mm(s_tr)} (translation)"
    start = f" after the {K} poses already taken" if K else ""
    if target is None:
        return f"{n_planned} poses planned{start}: {have}; weakest: {weak}."
    aim = f"{np.rad2deg(target[0]):.3g} deg / {1e3 * target[1]:.3g} mm"
    if reached:
        return f"target {aim} reached with {n_planned} planned poses{start}: {have}."
    return (
        f"target {aim} not reached with {n_planned} planned poses{start} (of {M} candidates): "
        f"{have}; the weak direction is {weak}. Widen the workspace along it, add candidates, "
        "or plan more poses."
    )
