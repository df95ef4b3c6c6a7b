"""Generate notebooks/04_identification.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_04_identification.py``
"""

from _build import code, main, md

CELLS = [
    md(
        "# 04 Identification: from trajectory design to identified parameters\n\n"
        "A TX90 excitation trajectory designed through the base regressor, a simulated industrial "
        "controller log (irregular, repeated, noisy rows), preprocessing, and identification by "
        "weighted least squares with relative standard deviations; then the real Panda log of "
        "Gaz et al. (skipped, with a message, when `../shared/data` is absent; an error in CI)."
    ),
    code(
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "from pathlib import Path\n"
        "import numpy as np\n"
        "import dynid\n"
        "robot = dynid.models.tx90()\n"
        "n = robot.n_joints\n"
        "p = np.asarray(robot.parameters).copy()\n"
        "p[10 * n::4] = 0.3      # rotor inertia (kg m^2)\n"
        "p[10 * n + 1::4] = 1.5  # viscous friction (N m s/rad)\n"
        "robot = robot.with_parameters(p)"
    ),
    md(
        "## Trajectory design\nA small Fourier design (2 harmonics, few steps) to keep the "
        "notebook fast; the criterion is the condition number of the base regressor."
    ),
    code(
        "design = dynid.optimize_excitation(robot, n_harmonics=2, omega_f=0.5 * np.pi, "
        "n_samples=40, steps=15)\n"
        "print(f'condition number: random start {design.condition_start:.1f} -> '\n"
        "      f'optimised {design.condition_optimum:.1f}, within limits: {design.within_limits}')"
    ),
    md("## A simulated controller log, preprocessed and identified"),
    code(
        "log = dynid.simulate_controller_log(robot, design.trajectory, duration=12.0, rate=250.0,\n"
        "                                    jitter=1e-3, repeat_prob=0.05, noise_tau=0.2,\n"
        "                                    quantization_tau=0.01)\n"
        "samples = dynid.preprocess(log)\n"
        "est = dynid.identify(robot, samples, method='wls', friction='viscous')\n"
        "print(est.summary()[:1500])"
    ),
    md(
        "## The Panda log (Gaz et al.)\nIdentify on the first 70 %, predict the last 30 % "
        "(relative error against the 8 Hz-filtered measured torque)."
    ),
    code(
        "from experiments.data import require_data\n"
        "# ../shared/data (the Panda URDF is only there); without it a message, an error in CI\n"
        "data = require_data('the Panda part of this notebook', 'robots/panda_gaz_nohand.urdf',\n"
        "                    'dynid/panda_gaz_trajectory1')\n"
        "if data is not None:\n"
        "    panda = dynid.robot_from_urdf(data / 'robots' / 'panda_gaz_nohand.urdf')\n"
        "    plog = dynid.JointLog.from_gaz(data / 'dynid' / 'panda_gaz_trajectory1')\n"
        "    train, test = plog.split(0.7)\n"
        "    opts = dict(cutoff=8.0, velocity='logged')\n"
        "    s_tr, s_te = dynid.preprocess(train, **opts), dynid.preprocess(test, **opts)\n"
        "    pe = dynid.identify(panda, s_tr, method='wls')\n"
        "    pred = pe.predict(s_te.q, s_te.qd, s_te.qdd)\n"
        "    print(f'held-out relative error {100 * dynid.relative_error(pred, s_te.tau):.2f} %')\n"
        "    print('RMSE per joint (N m):', np.round(dynid.rmse(pred, s_te.tau), 3))"
    ),
]


if __name__ == "__main__":
    main(__file__, CELLS)
