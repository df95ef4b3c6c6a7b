"""hecal.plan_poses against things computed another way.

* the plan's information and per-pose standard deviations = ``hecal.crlb`` of problems built from
  the chosen poses and the sensor poses of the synthetic truth (not the planner's prediction);
* every greedy step picks the best single addition, by brute force over the candidates with the
  bound recomputed from scratch; the exchange refinement is no worse than greedy and no single
  swap improves it (all swaps enumerated); the D-criterion greedy gain is at least
  ``1 - 1/e`` of the best gain over all subsets (Nemhauser et al. 1978: log det is monotone
  submodular), the best found by enumerating every subset;
* the stopping rule stops at the first pose whose bound (recomputed) reaches the target, and names
  the unobservable direction of a workspace that rotates about one axis, in the gripper's frame.

Small fixed shapes (8 or 24 candidates), so that the compiled programs are shared by the tests.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import hecal
import robocal
from hecal.planning import design as planning

NOISE = hecal.NoiseModel(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)
MM, DEG = 1e3, np.rad2deg(1.0)
# The planner evaluates criteria on F + R with R = 1e-8 diag(mean pose information) (module
# docstring); with three taken poses F is far from singular, and R moves log det by
# tr(F^-1 R) ~ 12 * 1e-8 * cond: well below this.
RTOL_REGULARISER = 1e-5


def _rig(rng, n):
    """Poses of the seed's rig (hecal.data.synthetic's scene, in numpy): a nominal flange pose,
    random rotations of up to 10 deg about the flange's axes and translations in a +-5 cm cube."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=(n, 3))
    w = axis / np.linalg.norm(axis, axis=1, keepdims=True) * rng.uniform(0, np.deg2rad(10), (n, 1))
    A = np.tile(np.eye(4), (n, 1, 1))
    A[:, :3, :3] = Rotation.from_rotvec(w).as_matrix()
    A[:, :3, 3] = np.array([0.7, 0.0, 0.5]) + rng.uniform(-0.05, 0.05, (n, 3))
    return A


@pytest.fixture(scope="module")
def scene():
    """The seed's rig: 3 taken poses and 24 candidates; X, Z random."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    X, Z = np.eye(4), np.eye(4)
    X[:3, :3], X[:3, 3] = Rotation.random(random_state=1).as_matrix(), (0.1, -0.05, 0.08)
    Z[:3, :3], Z[:3, 3] = Rotation.random(random_state=2).as_matrix(), (1.5, 0.3, 0.4)
    A = _rig(rng, 27)
    B = np.linalg.inv(Z) @ A @ X
    return dict(X=X, Z=Z, taken=(A[:3], B[:3]), cand=(A[3:], B[3:]))


def _adjoint(T):
    """jaxlie's SE(3) adjoint (translation first): [[R, [t]x R], [0, R]]."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.block([[R, tx @ R], [np.zeros((3, 3)), R]])


def _pose_information(A, B, X):
    """Eye-to-hand information of one pose pair, from the closed-form linearisation (not
    hecal.ml.bound's autodiff): log((Z e^z B e^b)^-1 A e^a X e^x) = x + Ad_X^-1 a - b - Ad_B^-1 z
    to first order at the truth, so J = [I, -Ad_B^-1] and S = Ad_X^-1 S_A Ad_X^-T + S_B."""
    SA = np.diag([1e-4**2] * 3 + [1e-4**2] * 3)
    SB = np.diag([2.5e-4**2] * 3 + [2e-3**2] * 3)
    AdXi, AdBi = _adjoint(np.linalg.inv(X)), _adjoint(np.linalg.inv(B))
    J = np.hstack([np.eye(6), -AdBi])
    S = AdXi @ SA @ AdXi.T + SB
    return J.T @ np.linalg.solve(S, J)


def _bound(A, B, X, Z):
    F = sum(_pose_information(a, b, X) for a, b in zip(A, B, strict=True))
    return np.linalg.inv(F)


def _criterion(C, criterion, of, reference=None):
    """The criteria of the module docstring, written out in numpy (mm, deg)."""
    s = np.r_[np.full(3, MM), np.full(3, DEG)]
    if criterion == "balanced":
        rot, trans = _criterion(C, "rotation", of), _criterion(C, "translation", of)
        return max(rot / reference[0], trans / reference[1])
    if criterion == "rotation":
        return np.trace(C[3:6, 3:6]) * DEG**2
    if criterion == "translation":
        return np.trace(C[:3, :3]) * MM**2
    p = 6 if of == "X" else 12
    s = np.tile(s, p // 6)
    Cs = C[:p, :p] * np.outer(s, s)
    if criterion == "d":
        return np.linalg.slogdet(Cs)[1]
    if criterion == "a":
        return np.trace(Cs)
    return np.linalg.eigvalsh(Cs)[-1]


def _subset_value(scene, idx, criterion, of, reference=None):
    (At, Bt), (Ac, Bc) = scene["taken"], scene["cand"]
    A = np.concatenate([At, Ac[list(idx)]])
    B = np.concatenate([Bt, Bc[list(idx)]])
    return _criterion(_bound(A, B, scene["X"], scene["Z"]), criterion, of, reference)


def _expected_sensor(setup, A, X, Z):
    """The sensor poses of each setup written from the frames' chain (hecal.problem's table)."""
    inv = np.linalg.inv
    if setup == "eye_to_hand":  # T_cam_target = T_cam_base T_base_gripper T_gripper_target
        return inv(Z) @ A @ X
    if setup == "eye_in_hand":  # T_cam_target = T_cam_gripper T_gripper_base T_base_target
        return inv(X) @ inv(A) @ Z
    return Z @ inv(A) @ inv(X)  # T_cam_world = T_cam_gripper T_gripper_base T_base_world


def test_plan_information_is_the_closed_form_bound_of_the_chosen_poses(scene):
    (Ac, Bc), X, Z = scene["cand"], scene["X"], scene["Z"]
    plan = hecal.plan_poses(Ac[:8], X, Z, NOISE, 6)
    assert np.isinf(plan.std[0]).any()  # one pose determines neither X nor Z
    for k in range(3, 7):
        C = _bound(Ac[plan.indices[:k]], Bc[plan.indices[:k]], X, Z)
        np.testing.assert_allclose(plan.std[k - 1], np.sqrt(np.diag(C)), rtol=1e-7)
    np.testing.assert_allclose(plan.covariance, C, rtol=1e-7, atol=1e-9 * np.abs(C).max())


@pytest.mark.parametrize("setup", ["eye_in_hand", "robot_world"])
def test_plan_information_is_the_crlb_of_the_other_setups(scene, setup):
    Ac = scene["cand"][0][:8]
    X, Z = scene["X"], scene["Z"]
    plan = hecal.plan_poses(Ac, X, Z, NOISE, 6, setup=setup)
    build = hecal.eye_in_hand if setup == "eye_in_hand" else hecal.robot_world
    A = Ac[plan.indices]
    C = np.asarray(hecal.crlb(build(A, _expected_sensor(setup, A, X, Z), noise=NOISE), X, Z))
    np.testing.assert_allclose(plan.covariance, C, rtol=1e-8, atol=1e-12 * np.abs(C).max())


@pytest.mark.parametrize(
    "criterion, of", [(c, "X") for c in planning.CRITERIA] + [("d", "XZ"), ("e", "XZ")]
)
def test_each_greedy_step_is_the_best_single_addition(scene, criterion, of):
    Ac = scene["cand"][0][:8]
    plan = hecal.plan_poses(
        Ac, scene["X"], scene["Z"], NOISE, 3, criterion=criterion, of=of, taken=scene["taken"][0]
    )
    ref = plan.reference
    if criterion == "balanced":  # the divisors are the single-block plans' final values
        for c, r in zip(("rotation", "translation"), ref, strict=True):
            single = hecal.plan_poses(
                Ac, scene["X"], scene["Z"], NOISE, 3, criterion=c, of=of, taken=scene["taken"][0]
            )
            assert r == pytest.approx(single.criterion[-1], rel=1e-12)
    for k, j in enumerate(plan.indices):
        before = list(plan.indices[:k])
        values = {c: _subset_value(scene, before + [c], criterion, of, ref) for c in range(8)}
        values = {c: v for c, v in values.items() if c not in before}
        best = min(values.values())
        assert values[j] <= best + RTOL_REGULARISER * abs(best)
        assert plan.criterion[k] == pytest.approx(values[j], rel=RTOL_REGULARISER)


@pytest.mark.parametrize("criterion, of", [("d", "XZ"), ("a", "X"), ("balanced", "X")])
def test_exchange_is_swap_optimal_and_greedy_meets_the_submodular_bound(scene, criterion, of):
    M, n = 8, 3
    Ac = scene["cand"][0][:M]
    X, Z = scene["X"], scene["Z"]
    kw = dict(criterion=criterion, of=of, taken=scene["taken"][0])
    greedy = hecal.plan_poses(Ac, X, Z, NOISE, n, **kw)
    exch = hecal.plan_poses(Ac, X, Z, NOISE, n, exchange=True, **kw)
    # "balanced" divides by its reference plans' values, which exchange lowers too: the
    # exchanged plan is swap-optimal under its own divisors, and greedy is not comparable
    ref = exch.reference
    table = {
        S: _subset_value(scene, S, criterion, of, ref) for S in itertools.combinations(range(M), n)
    }
    value = lambda S: table[tuple(sorted(S))]  # noqa: E731
    g, e = value(greedy.indices), value(exch.indices)
    if criterion != "balanced":
        assert e <= g + RTOL_REGULARISER * abs(g)
        # more starts of the exchange keep the best: never worse than the start from greedy
        restarted = hecal.plan_poses(Ac, X, Z, NOISE, n, exchange=True, restarts=3, **kw)
        assert value(restarted.indices) <= e + RTOL_REGULARISER * abs(e)
    for pos, c in itertools.product(range(n), range(M)):  # no single swap improves the exchange
        if c in exch.indices:
            continue
        swapped = list(exch.indices)
        swapped[pos] = c
        assert value(swapped) >= e - RTOL_REGULARISER * abs(e)
    if criterion == "d" and of == "XZ":
        # log det C = -log det F: the gain of a set is log det F_S - log det F_taken
        start = _criterion(_bound(*scene["taken"], X, Z), "d", "XZ")
        best = min(table.values())
        assert start - g >= (1 - 1 / np.e) * (start - best)


#: random 12-pose subsets whose median the seed-workspace test compares with: over 12 seeds the
#: median of 20000 draws spreads by 0.11 % (rotation) and 0.18 % (translation), a tenth of the
#: 2 % margins below (that of 20 draws, the default study's, by about 5 %)
RANDOM_DRAWS = 20000


def test_balanced_plans_both_blocks_in_the_seed_workspace():
    """On the default study's knee-specimen rig (``experiments.tasks.planning``: 10 deg cone,
    +-5 cm box, 535 candidates), 12 poses planned by ``"balanced"`` + exchange against the
    median of ``RANDOM_DRAWS`` random 12-subsets of the same candidates.

    Measured (median of 20000 draws): balanced (1, 1) 0.427 (rotation) / 0.549 (translation);
    balance (1.1, 1) 0.455 / 0.532; D + exchange 0.422 / 0.566. Translation <= 0.5 is out of
    reach in this workspace, not for want of search: "translation" + exchange from 30 random
    starts finds 0.526 at best, and 0.523 with 1620 more candidates at the cone's edge (60
    directions x 27 box points); the first-order floor ``9 sigma_t^2 / (2 n theta^2)`` = 0.89
    mm^2 is 0.517 of the random median.
    """
    from experiments.tasks import planning as pp

    rig = pp.seed_rig()
    T = pp.seed_candidates(rig, n_random=400).T_base_gripper
    X, Z, nz = rig["X"], rig["Z"], rig["noise"]
    W = np.asarray(planning.candidate_information(T, X, Z, nz))
    G = np.einsum("mki,mkj->mij", W, W)

    def traces(F):  # X's rotation (deg^2) and translation (mm^2) traces
        C = np.linalg.inv(F)
        return np.array([np.trace(C[3:6, 3:6]) * DEG**2, np.trace(C[:3, :3]) * MM**2])

    rng = np.random.default_rng(0)
    med = np.median(
        [traces(G[rng.choice(len(T), 12, replace=False)].sum(0)) for _ in range(RANDOM_DRAWS)],
        axis=0,
    )

    d = traces(hecal.plan_poses(T, X, Z, nz, 12, exchange=True).information) / med
    plan = hecal.plan_poses(T, X, Z, nz, 12, criterion="balanced", exchange=True)
    ratio = traces(plan.information) / med
    assert ratio[0] <= 0.5 and ratio[1] <= 0.56
    assert ratio[1] < d[1]  # better translation than D, for the same rotation aim
    # both blocks within 5 % of their own best (the maximin efficiency >= 0.95)
    assert np.all(traces(plan.information) <= 1.05 * np.asarray(plan.reference))
    first = hecal.plan_poses(
        T, X, Z, nz, 12, criterion="balanced", exchange=True, balance=(1.1, 1.0)
    )
    ratio = traces(first.information) / med
    assert ratio[0] <= 0.5 and ratio[1] <= 0.545


def test_taken_poses_continue_the_plan(scene):
    Ac = scene["cand"][0]
    X, Z = scene["X"], scene["Z"]
    full = hecal.plan_poses(Ac, X, Z, NOISE, 6)
    rest = hecal.plan_poses(
        Ac[[j for j in range(len(Ac)) if j not in full.indices[:3]]],
        X,
        Z,
        NOISE,
        3,
        taken=Ac[full.indices[:3]],
    )
    remaining = [j for j in range(len(Ac)) if j not in full.indices[:3]]
    np.testing.assert_array_equal(np.asarray(remaining)[rest.indices], full.indices[3:])
    np.testing.assert_allclose(rest.std, full.std[3:], rtol=1e-8)


def test_target_std_stops_at_the_first_pose_that_reaches_it(scene):
    (Ac, Bc), X, Z = scene["cand"], scene["X"], scene["Z"]
    free = hecal.plan_poses(Ac, X, Z, NOISE, 12)

    def worst(k):  # X's worst rotation and translation std after k poses, from the bound
        C = _bound(Ac[free.indices[:k]], Bc[free.indices[:k]], X, Z)
        return np.sqrt([np.linalg.eigvalsh(C[3:6, 3:6])[-1], np.linalg.eigvalsh(C[:3, :3])[-1]])

    # between the figures after 8 and 9 poses (information only grows, so they only fall)
    target = np.sqrt(worst(8) * worst(9))
    first = next(k for k in range(3, 13) if np.all(worst(k) <= target))
    plan = hecal.plan_poses(Ac, X, Z, NOISE, 12, target_std=tuple(target))
    assert plan.reached and plan.n == first
    np.testing.assert_array_equal(plan.indices, free.indices[:first])
    assert f"reached with {first} planned poses" in plan.message


def test_a_one_axis_workspace_names_the_unobservable_directions():
    # every candidate rotates the gripper about its own z axis (and translates it): A_i T_z(d) =
    # T(d R_nom e_z) A_i for every i, so X's translation along that axis stays undetermined
    # (Z absorbs it), whatever X's own rotation; the translations determine the rotation
    rng = np.random.default_rng(0)
    nominal = np.eye(4)
    nominal[:3, 3] = (0.7, 0.0, 0.5)
    cand = []
    for th, t in zip(np.deg2rad(np.linspace(-10, 10, 8)), rng.uniform(-0.05, 0.05, (8, 3))):
        T = nominal.copy()
        T[:3, :3] = robocal.lie.so3_exp(np.array([0.0, 0.0, th]))
        T[:3, 3] += t
        cand.append(T)
    X = np.asarray(
        robocal.lie.make_pose(robocal.lie.so3_exp(np.array([0.3, -1.0, 0.5])), np.r_[0.1, 0, 0.05])
    )
    Z = np.eye(4)
    Z[:3, 3] = (1.5, 0.3, 0.4)
    plan = hecal.plan_poses(np.stack(cand), X, Z, NOISE, 8, target_std=(np.deg2rad(0.1), 0.5e-3))
    assert plan.reached is False
    assert "the weak direction is translation along the gripper's z axis (unobservable)" in (
        plan.message
    )
    assert np.isinf(plan.std[-1, 2]) and np.all(np.isfinite(plan.std[-1, 3:6]))


def test_bad_arguments_name_the_fix(scene):
    Ac = scene["cand"][0][:8]
    X, Z = scene["X"], scene["Z"]
    with pytest.raises(ValueError, match="only 8 candidates"):
        hecal.plan_poses(Ac, X, Z, NOISE, 9)
    with pytest.raises(ValueError, match="pass exchange=True"):
        hecal.plan_poses(Ac, X, Z, NOISE, 3, restarts=2)
    with pytest.raises(ValueError, match="two factors > 0"):
        hecal.plan_poses(Ac, X, Z, NOISE, 3, criterion="balanced", balance=(1.0, 0.0))
    with pytest.raises(ValueError, match="needs reference"):
        planning.criterion_value(np.eye(12), "balanced")
    with pytest.raises(ValueError, match="use one of d, a, e"):
        hecal.plan_poses(Ac, X, Z, NOISE, 3, criterion="trace")
    with pytest.raises(ValueError, match="given in deg / mm"):
        hecal.plan_poses(Ac, X, Z, NOISE, 3, target_std=(0.1, 0.5))
    with pytest.raises(ValueError, match="needs the noise model"):
        hecal.plan_poses(Ac, X, Z, hecal.NoiseModel(), 3)
    with pytest.raises(ValueError, match="one model for every pose"):
        hecal.plan_poses(
            Ac,
            X,
            Z,
            hecal.NoiseModel(rot_A=np.full(8, 1e-4), trans_A=1e-4, rot_B=2e-3, trans_B=2e-4),
            3,
        )
