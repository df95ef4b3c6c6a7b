"""Generate notebooks/07_pose_planning.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_07_pose_planning.py``
"""

from _build import code, main, md

CELLS = [
    md(
        "# 07 Pose planning and online calibration in a small workspace\n\n"
        "The knee rig leaves the TX90 rotations of a few degrees about one posture and a few "
        "centimetres of travel, and the Polaris must see the marker. There the choice of poses "
        "decides the accuracy more than the solver does. `hecal.plan_poses` chooses, among "
        "candidate robot poses, those that minimise a criterion of the Cramér-Rao bound of X "
        "(greedy on exact rank-6 information updates, optional exchange); "
        "`hecal.OnlineCalibration` calibrates after every pose and suggests the next. The math "
        "is in `hecal.planning.design`'s docstring."
    ),
    code(
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import numpy as np\n"
        "import hecal\n"
        "from experiments.tasks import planning as pp\n"
        "rig = pp.seed_rig()          # TX90, 10 deg / +-5 cm workspace, Polaris-like noise\n"
        "cand = pp.seed_candidates(rig, n_random=100)  # visible, reachable (dynid.Reachability)\n"
        "print(cand.summary())\n"
        "T, X, Z, noise = cand.T_base_gripper, rig['X'], rig['Z'], rig['noise']"
    ),
    md(
        "## 12 planned poses against 12 random ones and a 17-pose star\n"
        "Predicted traces of X's rotation (deg²) and translation (mm²) covariance."
    ),
    code(
        "def traces(F):\n"
        "    C = np.linalg.inv(F)\n"
        "    return np.trace(C[3:6, 3:6]) * np.rad2deg(1) ** 2, np.trace(C[:3, :3]) * 1e6\n"
        "plan = hecal.plan_poses(T, X, Z, noise, 12, exchange=True)\n"
        "W = np.asarray(hecal.planning.design.candidate_information(T, X, Z, noise))\n"
        "G = np.einsum('mki,mkj->mij', W, W)\n"
        "rng = np.random.default_rng(0)\n"
        "rand = np.median([traces(G[rng.choice(len(T), 12, replace=False)].sum(0))\n"
        "                  for _ in range(20)], axis=0)\n"
        "S = pp.star_poses(rig['workspace'])\n"
        "Ws = np.asarray(hecal.planning.design.candidate_information(S, X, Z, noise))\n"
        "star = traces(np.einsum('mki,mkj->ij', Ws, Ws))\n"
        "rows = [('planned', traces(plan.information)), ('random median', rand), ('star', star)]\n"
        "for name, tr in rows:\n"
        "    print(f'{name:14s} {tr[0]:.4f} deg^2  {tr[1]:.3f} mm^2')\n"
        "print(plan.message)"
    ),
    md(
        "## How many poses for 0.1 deg / 0.5 mm?\n"
        "`target_std` stops the plan when X's worst rotation and translation standard deviations "
        "reach the target, or names the direction that stays weak."
    ),
    code(
        "target = (np.deg2rad(0.1), 0.5e-3)\n"
        "tp = hecal.plan_poses(T, X, Z, noise, 60, target_std=target)\n"
        "print(tp.message)\n"
        "orders = [pp.random_poses_needed(G, np.random.default_rng(k)) for k in range(5)]\n"
        "print('poses needed in random orders:', orders)"
    ),
    md(
        "## Online: the estimate after every pose, the next pose suggested\n"
        "Each suggested pose is measured (here simulated with the rig's noise) and added; the "
        "estimate is the batch ML of the poses so far."
    ),
    code(
        "import robocal\n"
        "from robocal.se3 import numpy_exp\n"
        "rng = np.random.default_rng(1)\n"
        "def measure(A):\n"
        "    B = np.linalg.inv(Z) @ A @ X\n"
        "    n = lambda s_t, s_r: numpy_exp(rng.normal(size=6) * np.r_[[s_t] * 3, [s_r] * 3])\n"
        "    return A @ n(1e-4, 1e-4), B @ n(2.5e-4, 2e-3)\n"
        "online = hecal.OnlineCalibration('eye_to_hand', noise, prior=(X, Z))\n"
        "for k in range(8):\n"
        "    j = int(online.suggest(T).indices[0])\n"
        "    est = online.add(*measure(T[j]))\n"
        "    if est is not None:\n"
        "        err = np.rad2deg(robocal.lie.rotation_error(est.X, X))\n"
        "        sd = np.rad2deg(est.std[3:6]).max()\n"
        "        print(f'{k + 1} poses: X rotation error {err:.3f} deg, largest std {sd:.3f} deg')"
    ),
]

if __name__ == "__main__":
    main(__file__, CELLS)
