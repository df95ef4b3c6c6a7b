"""Writes notebooks/04_identification.ipynb (outputs cleared): run from the project root,
``.venv/bin/python notebooks/_make_04_identification.py``."""

from pathlib import Path

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# 04 Identification: from trajectory design to identified parameters\n\n"
        "A TX90 excitation trajectory designed through the base regressor, a simulated industrial "
        "controller log (irregular, repeated, noisy rows), preprocessing, and identification by "
        "weighted least squares with relative standard deviations; then the real Panda log of "
        "Gaz et al. (skipped when `../shared/data` is absent)."
    ),
    nbf.v4.new_code_cell(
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
    nbf.v4.new_markdown_cell(
        "## Trajectory design\nA small Fourier design (2 harmonics, few steps) to keep the "
        "notebook fast; the criterion is the condition number of the base regressor."
    ),
    nbf.v4.new_code_cell(
        "design = dynid.optimize_excitation(robot, n_harmonics=2, omega_f=0.5 * np.pi, "
        "n_samples=40, steps=15)\n"
        "print(f'condition number: random start {design.condition_start:.1f} -> '\n"
        "      f'optimised {design.condition_optimum:.1f}, within limits: {design.within_limits}')"
    ),
    nbf.v4.new_markdown_cell("## A simulated controller log, preprocessed and identified"),
    nbf.v4.new_code_cell(
        "log = dynid.simulate_controller_log(robot, design.trajectory, duration=12.0, rate=250.0,\n"
        "                                    jitter=1e-3, repeat_prob=0.05, noise_tau=0.2,\n"
        "                                    quantization_tau=0.01)\n"
        "samples = dynid.preprocess(log)\n"
        "est = dynid.identify(robot, samples, method='wls', friction='viscous')\n"
        "print(est.summary()[:1500])"
    ),
    nbf.v4.new_markdown_cell(
        "## The Panda log (Gaz et al.)\nIdentify on the first 70 %, predict the last 30 % "
        "(relative error against the 8 Hz-filtered measured torque)."
    ),
    nbf.v4.new_code_cell(
        "data = Path('../../shared/data')\n"
        "if not data.is_dir():\n"
        "    print('shared data absent: Panda part skipped')\n"
        "else:\n"
        "    panda = dynid.Robot.from_urdf(data / 'robots' / 'panda_gaz_nohand.urdf')\n"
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
nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
Path(__file__).with_name("04_identification.ipynb").write_text(nbf.writes(nb))
