r"""Pose planning on the seed's rig: the TX90's small workspace, the Polaris' view, and the
poses planned against random ones and a fixed star.

The rig (``seed_rig``): the TX90 (``dynid.models.tx90()``) at a nominal posture with the flange
about 0.6 m in front of the base, a marker cluster 0.14 m from the flange facing a Polaris 1.6 m
away; workspace rotations within 10 deg of the nominal posture about the flange's axes and
translations within +-5 cm (a 10 cm cube, the default study's ``rot_range`` and
``trans_range``); Polaris-like noise (the default study's baseline). Candidates
(``seed_candidates``): ``hecal.candidate_poses`` with the tracker's visibility
model and the TX90's joint limits through ``dynid.Reachability`` (damped least-squares
inverse kinematics from the nominal posture).

The comparison (``planning_case``, part of the default study, and
``validation/hecal_planning_evidence.py``): predicted traces of X's rotation (deg^2) and
translation (mm^2) covariance with ``n`` planned poses, the median of 20 random draws of ``n``
candidates, and a 17-pose star (``star_poses``); the poses needed to reach 0.1 deg / 0.5 mm
(X's worst direction) planned, random (poses added in a random order until the target), and
with the star repeated; realised against predicted error over Monte Carlo trials of the planned
poses, calibrated by ``hecal.batch.refine_batch`` from Shah's closed form.

The star is in the spirit of easy_handeye's fixed pattern (the nominal pose and spokes out of
it), scaled to the workspace, not a copy of its exact poses: the nominal pose, +-max_angle about
the flange's x, y, z axes and about the two diagonals of x and y, and +-half the box along the
base's x, y, z axes (1 + 6 + 4 + 6 = 17).
"""

from __future__ import annotations

import numpy as np

import hecal
import robocal

__all__ = [
    "Q_NOMINAL",
    "TARGET_STD",
    "seed_rig",
    "seed_candidates",
    "star_poses",
    "random_poses_needed",
    "star_poses_needed",
    "monte_carlo_ratio",
    "planning_case",
]

#: the TX90's nominal posture (rad): flange about 0.6 m in front of the base, pointing forward
Q_NOMINAL = (0.0, 0.4, 1.6, 0.0, 1.1, 0.0)
#: the target of the seed: X's worst rotation and translation standard deviations (rad, m)
TARGET_STD = (float(np.deg2rad(0.1)), 0.5e-3)
#: Polaris-like noise: the default study's baseline (rad, m)
NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)


def _look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_base_cam`` of a tracker at ``eye`` whose +z axis looks at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def seed_rig(max_angle_deg: float = 10.0, half_extent_m: float = 0.05) -> dict:
    """The rig of the module docstring: ``robot``, ``q_nominal``, ``X`` (``T_gripper_target``),
    ``Z`` (``T_base_cam``), ``noise``, ``workspace``, ``view``, ``reachable``."""
    import dynid

    robot = dynid.models.tx90()
    q0 = np.asarray(Q_NOMINAL)
    T_nom = np.asarray(robot.frame_pose(q0, "flange"), dtype=np.float64)
    # the marker 0.14 m from the flange, off its axis (as a cluster on the femur's bone plate)
    X = np.eye(4)
    X[:3, 3] = (0.05, 0.08, 0.1)
    p_marker = (T_nom @ X)[:3, 3]
    eye = p_marker + 1.6 * np.array([0.55, -0.6, 0.58]) / np.linalg.norm([0.55, -0.6, 0.58])
    Z = _look_at(eye, p_marker)
    # the marker's normal (its +z) towards the tracker at the nominal pose
    n_gripper = T_nom[:3, :3].T @ (eye - p_marker)
    X[:3, :3] = _look_at(np.zeros(3), n_gripper)[:3, :3]
    workspace = hecal.Workspace(T_nom, np.deg2rad(max_angle_deg), half_extent_m)
    view = hecal.TrackerView.polaris_like(Z, X)
    return dict(
        robot=robot,
        q_nominal=q0,
        X=X,
        Z=Z,
        noise=hecal.NoiseModel(**NOISE),
        workspace=workspace,
        view=view,
        reachable=dynid.Reachability(robot, q0, frame="flange"),
    )


def seed_candidates(rig: dict, n_random: int = 400, seed: int = 0) -> hecal.Candidates:
    """The rig's candidates: visible to the tracker and reachable by the TX90 within its limits."""
    return hecal.candidate_poses(
        rig["workspace"], rig["view"], rig["reachable"], n_random=n_random, seed=seed
    )


def star_poses(workspace: hecal.Workspace) -> np.ndarray:
    """The 17-pose star of the module docstring, ``(17, 4, 4)``."""
    from scipy.spatial.transform import Rotation

    a, h = workspace.max_angle, workspace.half_extent
    rot = [np.zeros(3)] + [a * s * np.eye(3)[k] for k in range(3) for s in (1, -1)]
    rot += [a * s * np.array([1.0, d, 0.0]) / np.sqrt(2) for d in (1, -1) for s in (1, -1)]
    trans = [np.zeros(3)] * len(rot)
    rot += [np.zeros(3)] * 6
    trans += [s * h[k] * np.eye(3)[k] for k in range(3) for s in (1, -1)]
    T = np.tile(np.eye(4), (17, 1, 1))
    T[:, :3, :3] = (
        workspace.T_base_nominal[:3, :3] @ Rotation.from_rotvec(np.asarray(rot)).as_matrix()
    )
    T[:, :3, 3] = workspace.T_base_nominal[:3, 3] + np.asarray(trans)
    return T


def _worst(F: np.ndarray) -> tuple[float, float]:
    """X's worst rotation and translation std (rad, m) of the information F (inf if singular)."""
    if np.linalg.matrix_rank(F) < F.shape[0]:
        return np.inf, np.inf
    C = np.linalg.inv(F)
    return tuple(np.sqrt([np.linalg.eigvalsh(C[3:6, 3:6])[-1], np.linalg.eigvalsh(C[:3, :3])[-1]]))


def random_poses_needed(G: np.ndarray, rng, target=TARGET_STD) -> int | None:
    """Poses added in a random order (``G``: each candidate's information) until X's worst
    standard deviations reach ``target``; ``None`` if all of them do not."""
    F = np.zeros(G.shape[1:])
    for k, j in enumerate(rng.permutation(len(G)), start=1):
        F = F + G[j]
        if k >= 3 and np.all(np.less_equal(_worst(F), target)):
            return k
    return None


def star_poses_needed(F_star: np.ndarray, n_star: int, target=TARGET_STD) -> int:
    """Poses of the star repeated until the target: the std scales as ``1 / sqrt(repeats)``."""
    s = np.asarray(_worst(F_star))
    repeats = int(np.ceil(np.max((s / np.asarray(target)) ** 2)))
    return n_star * max(repeats, 1)


def monte_carlo_ratio(
    T_base_gripper: np.ndarray, rig: dict, trials: int, seed: int = 0, chunk: int = 100
) -> dict:
    """Realised MSE of X over ``trials`` noisy draws of the poses, against the bound.

    Each trial perturbs the true poses by the rig's noise (``hecal.batch.perturb``),
    starts at Shah's closed form and refines by ``hecal.batch.refine_batch``. Returns the
    realised / predicted mean squared rotation and translation error of X, and the whitened
    ``sum e^T C^-1 e`` over the trials with its degrees of freedom (``6 trials``: chi-square
    when the ML estimate attains the bound).
    """
    import jax
    import jax.numpy as jnp

    from hecal.batch import axzb_closed_form, expected_sensor_poses, perturb, refine_batch

    X, Z, nz = rig["X"], rig["Z"], rig["noise"]
    A_true = np.asarray(T_base_gripper)
    B_true = np.asarray(expected_sensor_poses("eye_to_hand", A_true, X, Z))
    C = np.asarray(hecal.crlb(hecal.eye_to_hand(A_true, B_true, noise=nz), X, Z))[:6, :6]
    Ci = np.linalg.inv(C)
    solve = jax.jit(jax.vmap(lambda A, B: axzb_closed_form(A, B, "shah")))
    errs = []
    key = jax.random.PRNGKey(seed)
    for start in range(0, trials, chunk):
        m = min(chunk, trials - start)
        kA, kB, key = jax.random.split(key, 3)
        At = jnp.broadcast_to(jnp.asarray(A_true), (chunk,) + A_true.shape)
        Bt = jnp.broadcast_to(jnp.asarray(B_true), (chunk,) + B_true.shape)
        A = perturb(kA, At, float(nz.rot_A), float(nz.trans_A))
        B = perturb(kB, Bt, float(nz.rot_B), float(nz.trans_B))
        X0, Z0 = solve(A, B)
        est = refine_batch(A, B, X0[:, None], Z0[:, None], nz, noise_axis=None)
        Xe = np.asarray(est.X[:, 0])[:m]
        # delta in T_true = T_est exp(delta), the covariance's layout
        errs.append(robocal.se3.numpy_log(np.linalg.inv(Xe) @ X))
    e = np.concatenate(errs)
    return dict(
        trials=trials,
        rotation_ratio=float(np.mean(np.sum(e[:, 3:] ** 2, 1)) / np.trace(C[3:, 3:])),
        translation_ratio=float(np.mean(np.sum(e[:, :3] ** 2, 1)) / np.trace(C[:3, :3])),
        whitened=float(np.einsum("ti,ij,tj->", e, Ci, e)),
        dof=6 * trials,
    )


def planning_case(path, quick: bool = False, n: int = 12):
    """The default study's planning part: the comparison of the module docstring on the seed's
    rig, written to ``path`` (zarr) and returned as an ``xarray.Dataset``."""
    import xarray as xr

    rig = seed_rig()
    cand = seed_candidates(rig, n_random=0 if quick else 400)
    T = cand.T_base_gripper
    X, Z, nz = rig["X"], rig["Z"], rig["noise"]
    plan = hecal.plan_poses(T, X, Z, nz, n, exchange=True)
    W = np.asarray(hecal.batch.candidate_information(T, X, Z, nz))
    G = np.einsum("mki,mkj->mij", W, W)
    rng = np.random.default_rng(0)
    draws = 20

    def traces(F):
        C = np.linalg.inv(F)
        return np.trace(C[3:6, 3:6]) * np.rad2deg(1) ** 2, np.trace(C[:3, :3]) * 1e6

    random_tr = np.array(
        [traces(G[rng.choice(len(T), n, replace=False)].sum(0)) for _ in range(draws)]
    )
    star = star_poses(rig["workspace"])
    star_reasons = [r for r in [*rig["view"].reasons(star)] if r] + [
        r for r in rig["reachable"](star) if r
    ]
    Ws = np.asarray(hecal.batch.candidate_information(star, X, Z, nz))
    F_star = np.einsum("mki,mkj->ij", Ws, Ws)
    target_plan = hecal.plan_poses(T, X, Z, nz, min(len(T), 200), target_std=TARGET_STD)
    needed_random = [random_poses_needed(G, np.random.default_rng(100 + k)) for k in range(draws)]
    mc = monte_carlo_ratio(T[plan.indices], rig, trials=50 if quick else 200, chunk=50)
    planned_tr = traces(plan.information)
    ds = xr.Dataset(
        {
            "trace_rotation_deg2": (
                "design",
                [planned_tr[0], np.median(random_tr[:, 0]), traces(F_star)[0]],
            ),
            "trace_translation_mm2": (
                "design",
                [planned_tr[1], np.median(random_tr[:, 1]), traces(F_star)[1]],
            ),
            "poses_needed": (
                "design",
                [
                    target_plan.n if target_plan.reached else -1,
                    float(np.median([k if k is not None else np.inf for k in needed_random])),
                    star_poses_needed(F_star, len(star)),
                ],
            ),
        },
        coords={"design": ["planned", "random_median", "star17"]},
        attrs={
            "n_poses": n,
            "n_candidates": int(len(T)),
            "candidates": cand.summary(),
            "star_rejected": "; ".join(star_reasons),
            "random_draws": draws,
            "plan_message": plan.message,
            "target_message": target_plan.message,
            "mc_trials": mc["trials"],
            "mc_rotation_ratio": mc["rotation_ratio"],
            "mc_translation_ratio": mc["translation_ratio"],
            "mc_whitened": mc["whitened"],
            "mc_dof": mc["dof"],
        },
    )
    if path is not None:
        ds.to_zarr(path, mode="w", consolidated=False, zarr_format=3)
    return ds
