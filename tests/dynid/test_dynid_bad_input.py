"""Bad input to identification is refused at the boundary, and a mere shift of the clock changes
nothing.

* Units (:func:`dynid.identification.setup.check_torque_scale`). The torques are compared with the
  gravity torques ``g_j(q)`` of the robot's nominal inertials at the logged positions: the median,
  over the joints where gravity matters, of ``RMS(tau_j) / RMS(g_j)`` must lie in ``[1 / 30, 30]``
  (10 for nominal masses within an order of magnitude, times 3 for the dynamic and friction share).
  A TX90 log in mN m (x1000) or kN m (x0.001), as samples, as a raw log or through ``dynid
  identify``, and motor currents in mA against gains in N m / A, are refused with
  :class:`dynid.TorqueUnitError` naming the factor; the same log in N m passes (ratio about 1.3),
  and ``check_units=False`` lets the mN m log through, to every parameter x1000 (the fit is linear
  in the torques: nothing else could have caught it).
* Non-finite values: NaN or inf in any column of a :class:`dynid.JointLog` (``t``, ``q``,
  ``tau``, ``qd``) or of identification samples (``q``, ``qd``, ``qdd``, ``tau``, currents) is
  refused with the column and the first bad row named.
* Time: the log restarted at 16,000 s or at Unix time 1.7e9 s gives the samples and the
  parameters of the log starting at 0 (times are float64 relative to the first row, computed in
  numpy before any JAX op; :mod:`dynid.data.log`), under x64 and without it.

The fixture is a simulated TX90 log with the identification model of
``tests/dynid/test_dynid_identify.py`` (viscous + Coulomb with ``eps = 0.01``, offsets) and fewer
than 512 samples after preprocessing, so that the regressor runs the program that file compiles (one
chunk of 512 rows). Its 1024 rows are stamped on a ``2^-20`` s (about 1 us) grid, which float64
holds exactly up to ``2^32`` s: the shifted stamps are then exact, and so are the times relative
to the first row.
"""

from types import SimpleNamespace

import jax
import numpy as np
import pytest

import dynid
from dynid.identification.setup import identification_regressor, identification_setup, torque_scale

RATE = 200.0  # Hz: preprocess keeps every 2nd row of its 200 Hz grid, about 490 samples
ROWS = 1024  # two chunks of 512 for the simulated torques
TICK = 2.0**-20  # s, the clock's resolution
NOISE = 0.5  # N m
EPOCH = 1.7e9  # s, a Unix time (2023)


@pytest.fixture(scope="module")
def tx90():
    robot = dynid.models.tx90()
    return robot, identification_setup(robot, eps=0.01)


@pytest.fixture(scope="module")
def log(tx90):
    """A TX90 log of a 5-harmonic excitation (0.2 Hz), jittered stamps on the TICK grid,
    torques of the nominal model with friction and 0.5 N m noise, in N m."""
    robot, setup = tx90
    n = robot.n_joints
    rng = np.random.default_rng(5)
    traj = dynid.FourierTrajectory(
        0.3 * rng.normal(size=(n, 5)), 0.3 * rng.normal(size=(n, 5)), np.zeros(n), 0.4 * np.pi
    )
    t = np.arange(ROWS) / RATE + rng.uniform(-5e-4, 5e-4, ROWS)
    t = np.round(t / TICK) * TICK
    q, qd, qdd = (np.asarray(x) for x in traj.sample(t))
    friction = np.stack([2.0 + 0.3 * np.arange(n), 3.0 - 0.2 * np.arange(n), 0.1 * np.arange(n)])
    p = np.concatenate(
        [np.asarray(robot.inertial).reshape(-1), 0.5 + 0.1 * np.arange(n), friction.T.ravel()]
    )
    tau = np.concatenate(
        [
            np.asarray(identification_regressor(setup, q[s], qd[s], qdd[s], full=True)) @ p
            for s in (slice(0, ROWS // 2), slice(ROWS // 2, ROWS))
        ]
    )
    tau = tau + NOISE * rng.normal(size=tau.shape)
    return SimpleNamespace(t=t, q=q, qd=qd, tau=tau)


@pytest.fixture(scope="module")
def zero_start(tx90, log):
    robot, setup = tx90
    s = dynid.preprocess(dynid.JointLog(log.t - log.t[0], log.q, log.tau))
    assert 256 < len(s) <= 512  # one compiled chunk (module docstring)
    return s, dynid.identify(robot, s, setup=setup, covariance="white")


def scaled(s, factor):
    return SimpleNamespace(q=s.q, qd=s.qd, qdd=s.qdd, tau=factor * np.asarray(s.tau))


# --- units ---------------------------------------------------------------------------------


def test_a_right_log_passes_the_unit_check(tx90, zero_start):
    robot, _ = tx90
    s, est = zero_start
    r, ratio, loaded = torque_scale(robot, s.q, s.tau)
    # shoulder and elbow carry the arm's weight; the dynamics and friction (up to 5 N m here)
    # add to it, but stay far inside the factor 30
    assert loaded[1] and loaded[2]
    assert 1.0 < r < 5.0, ratio
    assert np.all(np.isfinite(np.asarray(est.parameters)))


@pytest.mark.parametrize(
    ("factor", "named", "unit"),
    [(1000.0, "likely factor 1000", "mN m"), (0.001, "likely factor 0.001", "kN m")],
)
def test_torques_in_another_unit_are_refused_with_the_factor_named(
    tx90, zero_start, factor, named, unit
):
    robot, setup = tx90
    s, _ = zero_start
    with pytest.raises(dynid.TorqueUnitError) as err:
        dynid.identify(robot, scaled(s, factor), setup=setup)
    msg = str(err.value)
    assert named in msg and unit in msg and f"divide by {factor:g}" in msg, msg
    assert "check_units=False" in msg
    assert isinstance(err.value, ValueError)  # the command line's exit status 2


def test_a_raw_log_is_checked_before_the_cross_validation(tx90, log):
    robot, _ = tx90
    raw = dynid.JointLog(log.t, log.q, 1000.0 * log.tau).between(t_max=log.t[0] + 2.5)
    with pytest.raises(dynid.TorqueUnitError, match="likely factor 1000: torques in mN m"):
        dynid.identify(robot, raw)


def test_the_command_line_refuses_a_log_in_mN_m(tx90, log, tmp_path, capsys):
    from dynid.cli import main
    from dynid.model.urdf import robot_to_urdf

    robot, _ = tx90
    urdf = tmp_path / "tx90.urdf"
    urdf.write_text(robot_to_urdf(robot))
    csv = tmp_path / "mNm.csv"
    dynid.JointLog(log.t, log.q, 1000.0 * log.tau).to_csv(csv)
    out = tmp_path / "params.json"
    argv = ["identify", "--urdf", str(urdf), "--log", str(csv), "--out", str(out), "--quiet"]
    assert main(argv) == 2
    assert "likely factor 1000: torques in mN m" in capsys.readouterr().err
    assert not out.exists()


def test_currents_in_milliamperes_are_refused_against_the_gains(tx90, zero_start):
    robot, setup = tx90
    s, _ = zero_start
    gains = np.linspace(2.0, 0.5, robot.n_joints)  # N m / A at the motor (no transmission)
    current_mA = 1000.0 * np.asarray(s.tau) / gains
    smp = SimpleNamespace(q=s.q, qd=s.qd, qdd=s.qdd, tau=current_mA)
    with pytest.raises(dynid.TorqueUnitError) as err:
        dynid.identify(robot, smp, setup=setup, currents=True, gains=gains)
    msg = str(err.value)
    assert "currents times gains=" in msg and "likely factor 1000: currents in mA" in msg, msg


def test_the_opt_out_identifies_the_scaled_parameters(tx90, zero_start):
    # nothing in the fit itself tells mN m from N m: the same relative error, parameters x1000
    robot, setup = tx90
    s, est = zero_start
    est_mNm = dynid.identify(
        robot, scaled(s, 1000.0), setup=setup, covariance="white", check_units=False
    )
    np.testing.assert_allclose(est_mNm.parameters, 1000.0 * np.asarray(est.parameters), rtol=1e-7)


# --- non-finite values ---------------------------------------------------------------------

# (column, row, joint or None, value): the first bad entry; a later one must not be named
BAD_LOG = [
    ("t", 7, None, np.nan),
    ("q", 11, 2, np.nan),
    ("tau", 13, 1, np.inf),
    ("qd", 17, 5, -np.inf),
]


@pytest.mark.parametrize(("name", "row", "joint", "value"), BAD_LOG)
def test_non_finite_log_values_are_refused_with_column_and_row(log, name, row, joint, value):
    cols = {k: np.array(getattr(log, k)) for k in ("t", "q", "tau", "qd")}
    if joint is None:
        cols[name][row] = value
        cols[name][row + 40] = value
        column = name
    else:
        cols[name][row, joint] = value
        cols[name][row + 40, 0] = value
        column = f"{name}{joint + 1}"
    with pytest.raises(ValueError, match=f"column {column} is {value} at row {row} "):
        dynid.JointLog(cols["t"], cols["q"], cols["tau"], cols["qd"])


BAD_SAMPLES = [("q", 3, 0), ("qd", 5, 4), ("qdd", 8, 2), ("tau", 21, 5)]


@pytest.mark.parametrize(("name", "row", "joint"), BAD_SAMPLES)
def test_non_finite_samples_are_refused_with_column_and_row(tx90, zero_start, name, row, joint):
    robot, setup = tx90
    s, _ = zero_start
    arrays = {k: np.array(getattr(s, k)) for k in ("q", "qd", "qdd", "tau")}
    arrays[name][row, joint] = np.nan
    arrays[name][row + 30, 0] = np.inf
    expected = (
        f"first: sample {row}, column {name}{joint + 1} = nan, joint {robot.joint_names[joint]}"
    )
    with pytest.raises(ValueError, match=expected):
        dynid.identify(robot, SimpleNamespace(**arrays), setup=setup)


def test_non_finite_currents_are_named_as_currents(tx90, zero_start):
    robot, setup = tx90
    s, _ = zero_start
    current = np.array(s.tau)
    current[9, 3] = np.nan
    smp = SimpleNamespace(q=s.q, qd=s.qd, qdd=s.qdd, tau=current)
    with pytest.raises(ValueError, match="first: sample 9, column current4 = nan"):
        dynid.identify(robot, smp, setup=setup, currents=True, gains=np.ones(robot.n_joints))


# --- time ----------------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [16_000.0, EPOCH])
def test_a_shifted_clock_gives_the_same_samples_and_parameters(tx90, log, zero_start, offset):
    robot, setup = tx90
    s0, est0 = zero_start
    t = log.t - log.t[0] + offset
    assert np.array_equal(t - offset, log.t - log.t[0])  # exact shift (module docstring)
    s = dynid.preprocess(dynid.JointLog(t, log.q, log.tau))
    assert s.t.dtype == np.float64
    np.testing.assert_allclose(s.t - offset, s0.t, rtol=0, atol=np.spacing(offset))
    # The times relative to the first row are bitwise those of the zero-start log, so every
    # step after them is the same computation on the same numbers: equal results.
    for k in ("q", "qd", "qdd", "tau"):
        np.testing.assert_array_equal(getattr(s, k), getattr(s0, k), err_msg=k)
    est = dynid.identify(robot, s, setup=setup, covariance="white")
    np.testing.assert_array_equal(est.parameters, est0.parameters)


def test_clock_rounding_at_an_epoch_moves_the_parameters_by_a_negligible_amount(tx90, log):
    # Stamps off the float64 grid at 1.7e9 s (2^-22 s) are rounded by up to 2^-23 s = 1.2e-7 s.
    # A time error d moves an interpolated torque by about |dtau/dt| d <= 100 N m/s x 1.2e-7 s
    # = 1.2e-5 N m, 4e4 times below the 0.5 N m noise: the parameters move by ~3e-5 of their
    # standard deviation. The tolerance, 1e-3 standard deviations, leaves a margin of 30.
    robot, setup = tx90
    rng = np.random.default_rng(6)
    t = log.t - log.t[0] + rng.uniform(0.0, TICK, ROWS)  # off any grid float64 holds at 1.7e9
    assert not np.array_equal((t + EPOCH) - (t[0] + EPOCH), t - t[0])  # rounded, unlike above
    est0, est = (
        dynid.identify(
            robot,
            dynid.preprocess(dynid.JointLog(t + off, log.q, log.tau)),
            setup=setup,
            covariance="white",
        )  # fmt: skip
        for off in (0.0, EPOCH)
    )
    sd = np.sqrt(np.diag(np.asarray(est0.covariance)))
    z = np.abs(np.asarray(est.parameters) - np.asarray(est0.parameters)) / sd
    assert z.max() < 1e-3, z.max()


def test_epoch_times_survive_without_x64(log):
    # Without x64 JAX holds float32, which resolves 128 s at 1.7e9 s: the log keeps its times in
    # float64 numpy and preprocessing works relative to the first row, so the float32 samples
    # of the epoch log are those of the zero-start log.
    t0 = log.t - log.t[0]
    with jax.enable_x64(False):
        logs = [dynid.JointLog(t0 + off, log.q, log.tau) for off in (0.0, EPOCH)]
        assert logs[1].t.dtype == np.float64 and logs[1].q.dtype == np.float32
        s0, s = (dynid.preprocess(lg) for lg in logs)
    assert s.q.dtype == np.float32 and s.t.dtype == np.float64
    np.testing.assert_allclose(s.t - EPOCH, s0.t, rtol=0, atol=np.spacing(EPOCH))
    for k in ("q", "qd", "qdd", "tau"):
        np.testing.assert_array_equal(getattr(s, k), getattr(s0, k), err_msg=k)
