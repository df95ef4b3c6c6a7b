"""Generate notebooks/03_robot_models_and_regressor.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_03_robot_models_and_regressor.py``
"""

from _build import code, main, md

CELLS = [
    md(
        "# 03 - Robot models and the dynamic regressor\n\n"
        "The shipped Staubli TX90 and PUMA 560 models, forward kinematics, the regressor "
        "`tau = W(q, qd, qdd) p` checked against Pinocchio on the same model, and the base "
        "parameters (Gautier's numerical QR) with the report of what regroups."
    ),
    code(
        "import os\nos.environ.setdefault('JAX_PLATFORMS', 'cpu')\nimport jax\n"
        "jax.config.update('jax_enable_x64', True)\nimport numpy as np\nimport dynid\n"
        "from dynid.model.urdf import robot_to_urdf"
    ),
    md(
        "## Models\nBoth are data files in `dynid/data` with their sources cited. Link frames are "
        "joint frames; the inertial parameters are about the link origin in Pinocchio's order."
    ),
    code(
        "tx90 = dynid.models.tx90()\npuma = dynid.models.puma560()\nprint(tx90, tx90.joint_names)\n"
        "print(puma, 'extra frames:', puma.frame_names)\n"
        "print(tx90.parameter_names[:10])\nprint(np.asarray(tx90.parameters[:10]).round(4))"
    ),
    md(
        "## Forward kinematics\n`T_base_link` for every link, and named frames (`tool0`, DH frames)."
    ),
    code(
        "q = np.zeros(6)\nprint(np.asarray(tx90.frame_pose(q, 'tool0')).round(4))\n"
        "print(np.asarray(tx90.jacobian(q, 'tool0')).round(3))"
    ),
    md(
        "## The regressor against Pinocchio\nEight random states: `W p`, our RNEA and `pin.rnea` "
        "(Pinocchio reads the URDF exported from our model); the inertial columns against "
        "`pin.computeJointTorqueRegressor` (same column order, Pinocchio has no armature or "
        "friction columns)."
    ),
    code(
        "import pinocchio as pin\nmodel = pin.buildModelFromXML(robot_to_urdf(tx90))\n"
        "data = model.createData()\nrng = np.random.default_rng(0)\n"
        "q, qd, qdd = rng.normal(size=(3, 8, 6))\n"
        "W = np.asarray(tx90.regressor(q, qd, qdd))\n"
        "tau = np.asarray(tx90.inverse_dynamics(q, qd, qdd))\n"
        "tau_pin = np.stack([pin.rnea(model, data, *x) for x in zip(q, qd, qdd)])\n"
        "W_pin = np.stack([pin.computeJointTorqueRegressor(model, data, *x) for x in zip(q, qd, qdd)])\n"
        "print('W shape', W.shape)\n"
        "print('|W p - RNEA|   ', np.abs(W @ np.asarray(tx90.parameters) - tau).max())\n"
        "print('|RNEA - pin|   ', np.abs(tau - tau_pin).max())\n"
        "print('|W - pin W|    ', np.abs(W[..., :60] - W_pin).max())"
    ),
    md(
        "## PUMA 560 against the published reference\nSymPyBotics' golden test state; "
        "`tests/test_notebook_references.py` checks these torques against Corke's toolbox values "
        "(rigid body: no motor inertia, no friction)."
    ),
    code(
        "q0 = [0.7504516826728697, 0.8395156106908136, 0.16851233582594916, 0.3849629637427072, "
        "0.5252993946810777, 0.6701207256444748]\n"
        "qd0 = [0.24721855939629367, 0.9805915670454258, 0.9895299755642817, 0.7861135739668947, "
        "0.273842245476577, 0.17182358900767503]\n"
        "qdd0 = [0.707405815485141, 0.25295715193420953, 0.9763909835998361, 0.8412822676113918, "
        "0.4867768296473465, 0.11480270540937143]\n"
        "print(np.asarray(puma.without_friction().inverse_dynamics(q0, qd0, qdd0)))"
    ),
    md(
        "## Base parameters\nOf the 84 parameters of the TX90 (60 inertial, 24 joint terms), 36 "
        "inertial ones are identifiable; with rotor inertia and friction 58."
    ),
    code("bp = dynid.base_parameters(tx90)\nprint(bp.report())"),
    code(
        "bp_all = dynid.base_parameters(tx90, include='all')\nprint(bp_all.count)\n"
        "Wb = np.asarray(bp_all.regressor(q, qd, qdd))\n"
        "print('|W_base K p - W p|', np.abs(Wb @ np.asarray(bp_all.values) - W @ np.asarray(tx90.parameters)).max())"
    ),
]


if __name__ == "__main__":
    main(__file__, CELLS)
