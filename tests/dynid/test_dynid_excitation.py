"""Fourier excitation trajectories: derivatives (forward/reverse autodiff and finite differences),
the convention of Gaz et al.'s Panda files checked against the measured positions, the design
criterion's gradient, and optimised excitation on the TX90 (lower condition number than its
random start, within limits)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

import dynid
from dynid.data.excitation import excitation_criterion


def _random_traj(seed, n=3, H=4, omega_f=0.4):
    rng = np.random.default_rng(seed)
    return dynid.FourierTrajectory(
        rng.uniform(-1, 1, (n, H)), rng.uniform(-1, 1, (n, H)), rng.uniform(-1, 1, n), omega_f
    )


@jax.jit
def _derivatives(traj, t):
    """Analytic derivatives, autodiff (forward, reverse), central differences, one period on."""
    q_of_t = lambda s: traj.sample(s)[0]  # noqa: E731
    qd_of_t = lambda s: traj.sample(s)[1]  # noqa: E731
    h = 1e-5  # central differences, O(h^2) ~ 1e-10 relative
    return {
        "analytic": traj.sample(t),
        "fwd": (jax.jacfwd(q_of_t)(t), jax.jacfwd(qd_of_t)(t)),
        "rev": (jax.jacrev(q_of_t)(t), jax.jacrev(qd_of_t)(t)),
        "fd": (
            (q_of_t(t + h) - q_of_t(t - h)) / (2 * h),
            (qd_of_t(t + h) - qd_of_t(t - h)) / (2 * h),
        ),
        "next_period": traj.sample(t + traj.period),
    }


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), t=st.floats(-30.0, 30.0))
def test_derivatives_match_autodiff_and_periodicity(seed, t):
    d = _derivatives(_random_traj(seed), jnp.asarray(t))
    q, qd, qdd = d["analytic"]
    for key, tol in (("fwd", 1e-10), ("rev", 1e-10), ("fd", 1e-7)):
        np.testing.assert_allclose(d[key][0], qd, atol=tol)
        np.testing.assert_allclose(d[key][1], qdd, atol=tol)
    np.testing.assert_allclose(d["next_period"][0], q, atol=1e-9)
    np.testing.assert_allclose(d["next_period"][1], qd, atol=1e-9)


def test_closed_form_single_harmonic():
    # one harmonic: q = q0 + a/w sin(w t) - b/w cos(w t)
    a, b, q0, w = 0.3, -0.2, 0.1, 1.7
    t = jnp.linspace(0, 5, 7)
    q, qd, qdd = dynid.fourier_trajectory([[a]], [[b]], [q0], w, t)
    np.testing.assert_allclose(q[:, 0], q0 + a / w * np.sin(w * t) - b / w * np.cos(w * t))
    np.testing.assert_allclose(qd[:, 0], a * np.cos(w * t) + b * np.sin(w * t))
    np.testing.assert_allclose(qdd[:, 0], -a * w * np.sin(w * t) + b * w * np.cos(w * t))


def test_float32_stays_float32():
    traj = dynid.FourierTrajectory(
        jnp.ones((2, 3), jnp.float32), jnp.ones((2, 3), jnp.float32), jnp.zeros(2, jnp.float32), 1.0
    )
    q, qd, qdd = traj.sample(jnp.linspace(0, 1, 5, dtype=jnp.float32))
    assert q.dtype == qd.dtype == qdd.dtype == jnp.float32


def test_reproduces_gaz_measured_positions(shared_data):
    """gen_params rows 0-6 are a and rows 7-13 are b: with that layout (and the offset from
    gen_q0 through the ramp, see dynid.data.excitation) the series matches the measured positions of
    the central phase to well under a milliradian once the robot's tracking lag is estimated."""
    folder = shared_data / "dynid" / "panda_gaz_trajectory1"
    traj = dynid.load_gaz_trajectory(folder)
    t = np.loadtxt(folder / "measured_time.txt")
    q_meas = np.loadtxt(folder / "measured_positions.txt").reshape(-1, 7)
    central = (t > 0.6) & (t < 20.4)
    tc, qc = t[central], q_meas[central]

    def rms(lag):
        return float(np.sqrt(np.mean((np.asarray(traj.sample(tc - lag)[0]) - qc) ** 2)))

    best = minimize_scalar(rms, bounds=(-0.1, 0.1), method="bounded")
    assert 0.010 < best.x < 0.025  # a tracking lag of about 17 ms
    assert best.fun < 5e-4  # rad RMS over 7 joints and ~19,000 rows
    assert rms(0.0) > 5 * best.fun  # the lag is real
    # the other layouts of the 14 rows do not fit at all
    params = np.loadtxt(folder / "gen_params.txt")
    for a, b in [(params[7:], params[:7]), (params[0::2], params[1::2])]:
        other = dynid.FourierTrajectory(a, b, traj.q0, traj.omega_f, traj.t0)
        err = np.asarray(other.sample(tc - best.x)[0]) - qc
        assert np.sqrt(np.mean((err - err.mean(0)) ** 2)) > 0.3


def test_criterion_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    W = jnp.asarray(rng.normal(size=(40, 5)) @ np.diag([1, 2, 3, 4, 10.0]))
    V = jnp.asarray(rng.normal(size=(40, 5)))
    for crit in ("cond", "logdet"):
        f = lambda s: excitation_criterion(W + s * V, crit)  # noqa: E731
        g = jax.grad(f)(0.0)
        h = 1e-6
        np.testing.assert_allclose(g, (f(h) - f(-h)) / (2 * h), rtol=1e-6)
    s = np.linalg.svd(np.asarray(W), compute_uv=False)
    np.testing.assert_allclose(np.exp(excitation_criterion(W, "cond")), s[0] / s[-1], rtol=1e-10)
    np.testing.assert_allclose(
        -excitation_criterion(W, "logdet"), np.linalg.slogdet(np.asarray(W.T @ W) / 40)[1]
    )


def test_gaz_trajectory_condition_number(shared_data):
    """Gaz et al. report cond = 48.9 for the base regressor on this trajectory; the figure
    depends on which base set (which linear combinations) and on the column units, so it is not
    a reference for ours (43 base inertial parameters, base columns = the first independent
    columns of the regressor in parameter order, SI units, no column scaling: 59.4 over the
    20 s central phase). Checked instead: the base set has Gaz's 43 parameters; the base
    regressor is the full regressor's columns chosen independently here (in parameter order,
    each column kept when it raises the numerical rank of those kept, SVD at the regressor's
    rounding level); its condition number is that of those columns and that of the excitation
    criterion; and column scaling changes it a lot (no single figure is "the" condition
    number)."""
    robot = dynid.robot_from_urdf(shared_data / "robots" / "panda_gaz_nohand.urdf")
    base = dynid.base_parameters(robot)
    assert base.count == 43
    traj = dynid.load_gaz_trajectory(shared_data / "dynid" / "panda_gaz_trajectory1")
    t = traj.t0 + np.linspace(0.0, 20.0, 400, endpoint=False)
    x = traj.sample(t)
    W = np.asarray(base.regressor(*x)).reshape(-1, 43)
    cond = np.linalg.cond(W)
    full = np.asarray(dynid.batch.regressor(robot, *x))
    full = full.reshape(-1, full.shape[-1])[:, : 10 * robot.n_joints]  # inertial columns
    tol = 1e-9 * np.linalg.norm(full, 2)
    kept = []
    for c in range(full.shape[1]):
        trial = full[:, kept + [c]]
        if np.linalg.svd(trial, compute_uv=False)[-1] > tol:
            kept.append(c)
    assert len(kept) == 43
    np.testing.assert_allclose(cond, np.linalg.cond(full[:, kept]), rtol=1e-8)
    np.testing.assert_allclose(np.exp(excitation_criterion(jnp.asarray(W))), cond, rtol=1e-8)
    assert np.linalg.cond(W / np.linalg.norm(W, axis=0)) < 0.3 * cond


def test_optimized_excitation_tx90_beats_random_start_within_limits():
    robot = dynid.models.tx90()
    base = dynid.base_parameters(robot)
    res = dynid.optimize_excitation(
        robot, n_harmonics=5, omega_f=2 * np.pi / 10, n_samples=100, steps=100, seed=0, base=base
    )
    assert res.within_limits and all(v <= 0 for v in res.violation.values())
    assert res.condition_optimum < 0.5 * res.condition_start
    # independent checks on a finer grid than the optimiser's (and with numpy's SVD): the
    # condition number and the limits hold between the design instants too
    traj = res.trajectory
    t = traj.grid(300)
    q, qd, qdd = (np.asarray(x) for x in traj.sample(t))
    W = np.asarray(base.regressor(q, qd, qdd)).reshape(-1, base.count)
    W0 = np.asarray(base.regressor(*res.start.sample(t))).reshape(-1, base.count)
    assert np.linalg.cond(W) < 0.5 * np.linalg.cond(W0)
    np.testing.assert_allclose(np.linalg.cond(W), res.condition_optimum, rtol=0.1)
    assert np.all(q >= np.asarray(robot.lower)) and np.all(q <= np.asarray(robot.upper))
    assert np.all(np.abs(qd) <= np.asarray(robot.velocity_limit))
    assert np.all(np.abs(qdd) <= 10.0)  # the default max_acceleration (the URDF gives none)
