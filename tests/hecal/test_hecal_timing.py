"""hecal.data.timing: the time model between two streams, estimated with X and Z.

References: the SE(3) exponential by scipy's matrix exponential (exact constant-twist
trajectories), simulated streams whose clock relation is known (``hecal.data.synthetic
.sample_streams``), central finite differences for the derivatives in the time parameters, the
bound's own measurement-model Jacobians (``hecal.ml.bound``) for the joint information, and a
binomial band on the coverage of the 95 % interval. One stream design (10 s, robot 250 Hz,
tracker 20 Hz) for every estimate, so that the joint solver compiles once.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _rigid import se3_expm
from scipy.stats import binom

import hecal
import robocal
from hecal.data.synthetic import sample_streams
from hecal.data.timing import build_time_model
from hecal.ml import losses
from hecal.ml import refine as ml

NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)  # the default study's
DESIGN = dict(duration=10.0, robot_rate=250.0, sensor_rate=20.0, sensor_jitter=0.002)


_eval = jax.jit(lambda spline, t: spline(t))
_slope = jax.jit(jax.jacfwd(lambda spline, t: spline(t[None])[0], argnums=1))


def streams(seed, offset, drift, noisy=True, **kw):
    return sample_streams(
        seed, time_offset=offset, clock_drift=drift, **DESIGN, **(NOISE if noisy else {}), **kw
    )


def model(s, kind="offset+drift", noise=None, offset=None, drift=None):
    offset = s.time_offset if offset is None else offset
    drift = s.clock_drift if drift is None else drift
    return build_time_model(
        s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor, kind, offset, drift, noise=noise
    )


def test_spline_passes_through_the_samples_is_exact_on_a_constant_twist_and_c1():
    rng = np.random.default_rng(3)
    T0 = se3_expm(rng.normal(size=6))[0]
    xi = np.array([0.3, -0.2, 0.5, 0.8, -0.4, 1.1])  # body twist (m/s, rad/s)
    t = np.sort(rng.uniform(0.0, 2.0, 60))  # irregular
    truth = lambda s: T0 @ se3_expm(s[:, None] * xi)  # noqa: E731
    tq = rng.uniform(t[0], t[-1], 60)
    for window in (1, 3):  # the smoothing fit is exact on a constant twist too
        spline = hecal.data.pairing.PoseSpline.fit(t, truth(t), window)
        np.testing.assert_allclose(_eval(spline, jnp.asarray(t)), truth(t), atol=1e-12)
        np.testing.assert_allclose(_eval(spline, jnp.asarray(tq)), truth(tq), atol=1e-12)

    # a varying trajectory: C1 at the knots, the derivative = central differences inside
    s = streams(0, 0.0, 0.0, noisy=False)
    spline = hecal.data.pairing.PoseSpline.fit(s.t_robot, s.T_base_gripper)
    e, tk = 1e-9, s.t_robot[[100, 1234]]
    tm = tk + 1e-3
    q = jnp.asarray(np.concatenate([tk - e, tk + e, tm]))
    d = np.asarray(jax.vmap(_slope, (None, 0))(spline, q))
    np.testing.assert_allclose(d[0:2], d[2:4], atol=1e-7)  # a jump would be O(|v| / h)
    P = np.asarray(_eval(spline, jnp.asarray(np.concatenate([tm + 1e-6, tm - 1e-6]))))
    np.testing.assert_allclose(d[4:], (P[:2] - P[2:]) / 2e-6, atol=1e-6)
    # between the samples it follows the trajectory to the interpolation error, O(h^3): the
    # same seed sampled at 1 kHz is the same trajectory
    fine = sample_streams(0, **{**DESIGN, "robot_rate": 1000.0})
    got = np.asarray(_eval(spline, jnp.asarray(fine.t_robot[100:-100])))
    np.testing.assert_allclose(got, fine.T_base_gripper[100:-100], atol=1e-8)


def test_residuals_and_rates_are_differentiable_in_the_time_parameters():
    """The joint residuals' Jacobian in phi = (tau, delta D) and the rates of the bound, each
    against central finite differences of the re-paired problem."""
    s = streams(1, 0.07, 4e-5)
    noise = hecal.NoiseModel(**NOISE)
    tm = model(s, noise=noise)
    phi0 = tm.params(*tm.start)
    X, Z = jnp.asarray(s.X), jnp.asarray(s.Z)

    @jax.jit
    def r(tm, phi):
        A, B = tm.pairs("eye_to_hand", phi)
        return losses.whitened_residuals(jnp.zeros(12), X, Z, A, B, noise), A

    J = np.asarray(jax.jit(jax.jacfwd(lambda tm, phi: r(tm, phi)[0], argnums=1))(tm, phi0))
    GA, GB = (
        np.asarray(g) for g in jax.jit(lambda tm, phi: tm.rates("eye_to_hand", phi))(tm, phi0)
    )
    step = 1e-6  # s, of offset and of the drift's shift at the end of the record
    for j in range(2):
        e = np.zeros(2)
        e[j] = step
        (rp, Ap), (rm, Am) = r(tm, phi0 + e), r(tm, phi0 - e)
        fd = (np.asarray(rp) - np.asarray(rm)) / (2 * step)
        np.testing.assert_allclose(J[:, j], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
        tangent = robocal.se3.numpy_log(np.linalg.inv(np.asarray(Am)) @ np.asarray(Ap)) / (2 * step)
        np.testing.assert_allclose(GA[:, :, j], tangent, atol=1e-6 * np.abs(tangent).max())
        assert np.abs(tangent).max() > 0.01  # the robot moves: a real derivative
    np.testing.assert_array_equal(GB, 0.0)  # eye-to-hand: the sensor poses are not re-paired


@pytest.fixture(scope="module")
def noise_free():
    """Noise-free streams with a known offset and drift through the whole path, calibrate."""
    s = streams(2, 0.123, 8e-5, noisy=False)
    noise = hecal.NoiseModel(rot_B=NOISE["rot_B"], trans_B=NOISE["trans_B"])  # exact robot
    prob = hecal.from_streams(
        s.t_robot,
        s.T_base_gripper,
        s.t_sensor,
        s.T_sensor,
        noise=noise,
        time_model="offset+drift",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", hecal.ModelMismatchWarning)
        est = hecal.calibrate(prob)
    return s, prob, est


def test_noise_free_streams_give_offset_and_drift_to_interpolation_error(noise_free):
    s, prob, est = noise_free
    # the start is the cross-correlation's, within a grid step of the truth
    assert abs(prob.time_offset - s.time_offset) < 1 / DESIGN["sensor_rate"]
    assert est.time_model == "offset+drift" and bool(est.converged) and bool(est.identifiable)
    # O(h^3) interpolation error (~1e-9 rad at 250 Hz) over speeds of ~0.1 rad/s
    assert abs(float(est.time_offset) - s.time_offset) < 1e-7
    assert abs(float(est.clock_drift) - s.clock_drift) < 1e-8
    assert float(robocal.lie.rotation_error(est.X, s.X)) < 1e-8
    assert float(robocal.lie.translation_error(est.X, s.X)) < 1e-8
    C = np.asarray(est.joint_covariance)
    assert C.shape == (14, 14) and est.covariance.shape == (12, 12)
    np.testing.assert_allclose(est.covariance, C[:12, :12])
    assert est.time_offset_std == pytest.approx(np.sqrt(C[12, 12]))


def test_joint_laplace_at_the_truth_is_the_bound(noise_free):
    """On noise-free data at the truth the Laplace covariance is the inverse Fisher information,
    which hecal.crlb builds from the measurement model's own Jacobians and the time rates."""
    s, prob, est = noise_free
    tm = eqx_replace_start(prob.timing, s.time_offset, s.clock_drift)
    bound = np.asarray(hecal.crlb(prob_at(prob, tm), s.X, s.Z))
    assert bound.shape == (14, 14)
    # the estimate is the truth to 1e-8 and its residuals vanish: its J^T J is the Fisher
    # information at the truth
    np.testing.assert_allclose(est.joint_covariance, bound, rtol=1e-5)


def eqx_replace_start(tm, offset, drift):
    import equinox as eqx

    return eqx.tree_at(lambda m: m.start, tm, jnp.asarray([offset, drift], tm.start.dtype))


def prob_at(prob, tm):
    T_r, T_s = (np.asarray(T) for T in tm.streams(tm.params(*tm.start)))
    return hecal.problem.build(prob.setup, T_r, T_s, prob.stated_noise, timing=tm)


def test_coverage_of_the_95_interval():
    """Offsets 0-150 ms, drifts 0-100 ppm, the default study's noise: the joint ML's offset and
    drift fall inside their 95 % Laplace intervals as often as a binomial band allows."""
    rng = np.random.default_rng(7)
    noise = hecal.NoiseModel(**NOISE)
    K = 30
    inside = np.zeros((K, 2), bool)
    for k in range(K):
        off, dr = rng.uniform(0, 0.15), rng.uniform(0, 1e-4)
        s = streams(100 + k, off, dr)
        tm = model(s, noise=noise)
        nz = hecal.problem.build(
            "eye_to_hand", *(np.asarray(T) for T in tm.streams(tm.params(*tm.start))), noise
        ).noise
        e = ml.refine_time(tm, "eye_to_hand", jnp.asarray(s.X), jnp.asarray(s.Z), nz)
        assert bool(e.converged)
        z = np.array(
            [
                (float(e.time_offset) - off) / e.time_offset_std,
                (float(e.clock_drift) - dr) / e.clock_drift_std,
            ]
        )
        inside[k] = np.abs(z) < 1.959964
    lo = binom.ppf(1e-3, K, 0.95)  # a one-in-a-thousand band below 95 % of K
    assert inside[:, 0].sum() >= lo, inside[:, 0].sum()
    assert inside[:, 1].sum() >= lo, inside[:, 1].sum()


def test_stop_and_go_is_refused_or_fixed_with_the_reason():
    s = streams(4, 0.05, 0.0, motion="stop_and_go")
    noise = hecal.NoiseModel(**NOISE)
    args = (s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor)
    with pytest.raises(
        hecal.TimingNotObservableError, match="stop-and-go data: the robot is still"
    ) as err:
        hecal.from_streams(*args, noise=noise, time_model="offset+drift")
    assert err.value.kind == "stop_and_go" and "on_unobservable='fix'" in str(err.value)
    with pytest.raises(ValueError, match="needs the offset to fix"):
        hecal.from_streams(*args, noise=noise, time_model="offset", on_unobservable="fix")
    with pytest.warns(
        hecal.NotIdentifiableWarning, match="stop-and-go.*fixed at the given 50.000 ms"
    ):
        prob = hecal.from_streams(
            *args, noise=noise, time_model="offset", time_offset=0.05, on_unobservable="fix"
        )
    assert prob.timing.kind == "fixed" and prob.timing.n_params == 0
    # paired at the given offset: the pairs fit A X = Z B to the noise
    res = np.asarray(losses.absolute_residuals(jnp.asarray(s.X), jnp.asarray(s.Z), prob.A, prob.B))
    assert np.abs(res[:, 3:]).max() < 6 * NOISE["rot_B"]


def test_constant_angular_speed_is_refused_for_the_cross_correlation():
    s = streams(5, 0.05, 0.0, motion="constant_speed")
    noise = hecal.NoiseModel(**NOISE)
    with pytest.raises(hecal.TimingNotObservableError, match="constant angular speed") as err:
        hecal.from_streams(
            s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor, noise=noise, time_model="offset"
        )
    assert err.value.kind == "constant_speed"


def test_bad_arguments_name_the_fix():
    s = streams(6, 0.0, 0.0, noisy=False)
    args = (s.t_robot, s.T_base_gripper, s.t_sensor, s.T_sensor)
    with pytest.raises(ValueError, match="time_model='drift'; use None or one of offset"):
        hecal.from_streams(*args, time_model="drift")
    with pytest.raises(ValueError, match="the time model pairs absolute poses"):
        hecal.from_streams(*args, setup="motions", time_model="offset")
    with pytest.raises(ValueError, match="50 ppm is 5e-5"):
        build_time_model(*args, "offset+drift", 0.0, 50.0)
