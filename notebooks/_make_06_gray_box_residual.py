"""Generate notebooks/06_gray_box_residual.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_06_gray_box_residual.py``
"""

from _build import code, main, md

CELLS = [
    md(
        "# 06 Gray-box identification: a high-order neural residual beside the rigid body\n\n"
        "`tau = Phi_base(q, qd, qdd) beta + r(q, qd)`, with `r` linear in its weights: products, "
        "up to a fixed order, of fixed sigmoids of each joint's state (Kosmatopoulos et al., "
        "*High-order neural network structures for identification of dynamical systems*, "
        "IEEE TNN 1995). `dynid.identify(..., residual=dynid.HighOrderResidual())` fits both "
        "jointly by regularised least squares, the prior chosen by the marginal likelihood on the "
        "identification samples; a blocked cross-validation guard keeps the rigid-body model "
        "unchanged when the residual does not help out of sample. The math is in "
        "`dynid.identification.residual`'s docstring."
    ),
    code(
        "import warnings\n"
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import numpy as np\n"
        "import dynid\n"
        "robot = dynid.models.tx90()\n"
        "n = robot.n_joints\n"
        "p = np.asarray(robot.parameters).copy()\n"
        "p[10 * n::4] = 0.4       # rotor inertia (kg m^2)\n"
        "p[10 * n + 1::4] = 2.0   # viscous friction (N m s/rad)\n"
        "p[10 * n + 2::4] = 3.0   # Coulomb friction (N m)\n"
        "robot = robot.with_parameters(p)\n"
        "EPS, SIGMA = 0.01, 0.1   # Coulomb smoothing (rad/s) and torque noise (N m)\n"
        "setup = dynid.identification_setup(robot, eps=EPS)"
    ),
    md(
        "## Torques the rigid body cannot express\n"
        "The simulated robot has, beside its rigid-body dynamics and friction, a Stribeck bump "
        "at low speed, a friction that depends on the position, and a saturating cable torque. "
        "States are drawn independently, so the held-out draw asks the residual to interpolate "
        "between identified states (a residual learnt on one path says nothing off it)."
    ),
    code(
        "def unmodelled(q, qd):\n"
        "    stribeck = 0.8 * np.exp(-(qd / 0.3) ** 2) * np.tanh(qd / 0.02)\n"
        "    position_friction = 0.5 * np.sin(q) * np.tanh(qd / 0.2)\n"
        "    cable = np.tanh(2.0 * (q - 0.3))\n"
        "    return stribeck + position_friction + cable\n"
        "\n"
        "def measured(seed, T=600, error=True):\n"
        "    rng = np.random.default_rng(seed)\n"
        "    q = rng.uniform(-1.5, 1.5, (T, n))\n"
        "    qd, qdd = 0.7 * rng.normal(size=(T, n)), 2.0 * rng.normal(size=(T, n))\n"
        "    pc = p.copy(); pc[10 * n + 2::4] = 0.0  # Coulomb smoothed as identified, below\n"
        "    tau = np.asarray(robot.with_parameters(pc).inverse_dynamics(q, qd, qdd))\n"
        "    tau = tau + p[10 * n + 2::4] * np.tanh(qd / EPS) + SIGMA * rng.normal(size=(T, n))\n"
        "    if error:\n"
        "        tau = tau + unmodelled(q, qd)\n"
        "    return dynid.Samples(t=np.arange(T) / 250.0, q=q, qd=qd, qdd=qdd, tau=tau)\n"
        "\n"
        "train, test = measured(1), measured(2)\n"
        "rigid = dynid.identify(robot, train, setup=setup)\n"
        "gray = dynid.identify(robot, train, setup=setup, residual=dynid.HighOrderResidual())\n"
        "f = gray.residual\n"
        "print(f'guard: held-in improvement {100 * f.held_in_improvement:.1f} %, '\n"
        "      f'cross-validated {100 * f.cv_improvement:.1f} %, used: {gray.uses_residual}')\n"
        "for name, est in (('rigid body', rigid), ('rigid body + residual', gray)):\n"
        "    pred = np.asarray(est.predict(test.q, test.qd, test.qdd))\n"
        "    sd = np.asarray(est.predict_std(test.q, test.qd, test.qdd))\n"
        "    cover = np.mean(np.abs(test.tau - pred) <= 1.96 * sd)\n"
        "    print(f'{name:22s} held-out relative error '\n"
        "          f'{100 * dynid.relative_error(pred, test.tau):5.2f} %, '\n"
        "          f'95 % interval covers {100 * cover:5.1f} %')"
    ),
    md(
        "The rigid-only model takes the unmodelled torque for noise: its noise estimate grows "
        "and its interval is wider than the data need (its coverage is not 95 %, and its errors "
        "are structured, not noise). With the residual, the interval is calibrated on the "
        "held-out draw (`tests/dynid/test_dynid_residual.py` checks it against the binomial "
        "quantiles).\n\n"
        "## Where there is nothing to learn, the guard says so\n"
        "The same robot without the unmodelled torques: the cross-validated improvement is not "
        "positive, `identify` warns, and the estimate is the rigid body's."
    ),
    code(
        "clean = measured(3, error=False)\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always', dynid.ResidualNotHelpfulWarning)\n"
        "    est = dynid.identify(robot, clean, setup=setup, residual=dynid.HighOrderResidual())\n"
        "print(f'cross-validated improvement {100 * est.residual.cv_improvement:.2f} %, '\n"
        "      f'used: {est.uses_residual}')\n"
        "print(caught[0].message if caught else 'no warning')"
    ),
    md(
        "## Online: the Lyapunov-based learning law, one sample at a time\n"
        "`dynid.online_step` is jit-compiled once and consumes a stream; the weights start at "
        "zero beside the rigid-only base parameters."
    ),
    code(
        "import equinox as eqx\n"
        "state = dynid.online_residual(gray, gain=0.5, start='zero')\n"
        "state = eqx.tree_at(lambda s: s.beta, state, rigid.base_parameters)\n"
        "stream = measured(5, T=1000)\n"
        "errors = []\n"
        "for k in range(stream.q.shape[0]):\n"
        "    state, e = dynid.online_step(state, stream.q[k], stream.qd[k], stream.qdd[k],\n"
        "                                 stream.tau[k])\n"
        "    errors.append(np.asarray(e))\n"
        "rms = np.sqrt(np.mean(np.square(errors), axis=1))\n"
        "print(f'a-priori error RMS: first 200 samples {rms[:200].mean():.2f}, '\n"
        "      f'last 200 {rms[-200:].mean():.2f} N m')\n"
        "pred = state.predict(test.q, test.qd, test.qdd)\n"
        "print(f'held-out relative error after the stream '\n"
        "      f'{100 * dynid.relative_error(pred, test.tau):.2f} %')"
    ),
    md(
        "On the real Panda log (Gaz et al.) the figures with and without the residual, and "
        "what the guard decides, come from `python -m validation.dynid_residual_evidence`."
    ),
]

if __name__ == "__main__":
    main(__file__, CELLS)
