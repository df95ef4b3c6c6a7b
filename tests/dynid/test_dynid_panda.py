"""Identification on real data: Gaz et al.'s Panda log (../shared/data/dynid/panda_gaz_trajectory1).

Split: identify on the first 70 % of the log's duration, predict the torques of the last 30 %.
Figure of merit (as in the issue and in Gaz et al.): relative error ``|tau_pred - tau|_F /
|tau|_F`` with ``tau`` the measured torque after 10 Hz zero-phase filtering. Our pipeline: the
robot's logged velocity (``measured_velocity.txt``) filtered with the positions at 8 Hz, parallel
filtering of the torques, viscous + smoothed Coulomb + offset per joint, two-step WLS. With
every default (``dynid.identify(robot, raw_log)``), the cutoff, the Coulomb smoothing and the
friction model are chosen by blocked cross-validation on the identification part alone
(:mod:`dynid.identification.selection`), and the held-out error must reach the aim of 1.2 %.
"""

import numpy as np
import pytest

import dynid
from dynid.identification.physical_fit import COST_TOL
from dynid.model import physical
from dynid.model.friction import gaz_friction

# Gaz et al. (RA-L 2019) sigmoid friction, from marcocognetti/FrankaEmikaPandaDynModel,
# matlab/dyn_model_panda/get_FrictionTorque.m (rows: phi1 = A, phi3 = qdot offset, phi2 = alpha).
GAZ_PHI1 = np.array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489])
GAZ_PHI2 = np.array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])
GAZ_PHI3 = np.array([0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526])

OURS = dict(cutoff=8.0, velocity="logged")


@pytest.fixture(scope="module")
def panda(shared_data):
    robot = dynid.robot_from_urdf(shared_data / "robots" / "panda_gaz_nohand.urdf")
    log = dynid.JointLog.from_gaz(shared_data / "dynid" / "panda_gaz_trajectory1")
    train, test = log.split(0.7)
    s_train = dynid.preprocess(train, **OURS)
    s_test = dynid.preprocess(test, **OURS)
    ref = dynid.preprocess(test, cutoff=10.0, velocity="logged")  # the 10 Hz reference torque
    tau_ref = np.stack(
        [np.interp(s_test.t, ref.t, np.asarray(ref.tau)[:, j]) for j in range(7)], axis=1
    )
    setup = dynid.identification_setup(robot)
    return robot, setup, s_train, s_test, tau_ref


@pytest.fixture(scope="module")
def panda_log(shared_data):
    robot = dynid.robot_from_urdf(shared_data / "robots" / "panda_gaz_nohand.urdf")
    log = dynid.JointLog.from_gaz(shared_data / "dynid" / "panda_gaz_trajectory1")
    return robot, *log.split(0.7)


def test_all_defaults_predict_held_out_torques_within_1_2_percent(panda_log):
    robot, train, test = panda_log
    est = dynid.identify(robot, train)  # the raw identification log, nothing chosen by hand
    sel = est.selection
    # the choice was made on the identification log alone: its segments lie inside it
    assert float(train.t[0]) <= sel.segments[0][0] and sel.segments[-1][1] <= float(train.t[-1])
    s_test = sel.preprocess(test)
    ref = dynid.preprocess(test, cutoff=10.0, velocity="logged")  # the 10 Hz reference torque
    tau_ref = np.stack(
        [np.interp(s_test.t, ref.t, np.asarray(ref.tau)[:, j]) for j in range(7)], axis=1
    )
    err = dynid.relative_error(est.predict(s_test.q, s_test.qd, s_test.qdd), tau_ref)
    assert err < 0.012, (err, sel.summary())


@pytest.fixture(scope="module")
def wls(panda):
    robot, setup, s_train, *_ = panda
    return dynid.identify(robot, s_train, method="wls", setup=setup)


def test_base_parameter_count_and_condition(panda, wls):
    robot, setup, *_ = panda
    # 43 base inertial parameters (Gaz et al.) plus the rotor inertias that do not regroup with
    # them (48 in all), then viscous, Coulomb and offset for each of the 7 joints
    assert len(setup.rb_names) == 48
    assert sum(nm.endswith(".Ia") for nm in setup.rb_names) == 5
    assert len(setup.names) == 48 + 21
    # Gaz et al. report 48.9 for the inertial base regressor on this trajectory; ours has the
    # friction columns too (and filtered samples), so it is larger but of the same order
    assert wls.condition_number < 200


def test_wls_predicts_held_out_torques_better_than_1_3_percent(panda, wls):
    robot, setup, s_train, s_test, tau_ref = panda
    pred = wls.predict(s_test.q, s_test.qd, s_test.qdd)
    err = dynid.relative_error(pred, tau_ref)
    assert err < 0.013, err
    rm = dynid.rmse(pred, tau_ref)
    assert rm.shape == (7,) and np.all(rm < 0.25)
    # the reported covariance is finite and every base parameter has a relative std
    assert np.all(np.isfinite(np.asarray(wls.relative_std)))


def test_gaz_published_parameters_on_the_same_split(panda, wls):
    # Independent reference: the URDF's inertials (Gaz's feasible estimate) through our
    # inverse dynamics, plus their sigmoid friction. Published: about 3.7 % on the whole log.
    robot, setup, s_train, s_test, tau_ref = panda
    rigid = robot.without_friction()
    tau_gaz = np.asarray(rigid.inverse_dynamics(s_test.q, s_test.qd, s_test.qdd)) + np.asarray(
        gaz_friction(s_test.qd, GAZ_PHI1, GAZ_PHI2, GAZ_PHI3)
    )
    err_gaz = dynid.relative_error(tau_gaz, tau_ref)
    assert 0.02 < err_gaz < 0.06, err_gaz
    err_ours = dynid.relative_error(wls.predict(s_test.q, s_test.qd, s_test.qdd), tau_ref)
    assert err_ours < 0.5 * err_gaz


def test_physical_estimate_is_consistent_and_close_to_least_squares(panda, wls):
    robot, setup, s_train, s_test, tau_ref = panda
    est = dynid.identify(robot, s_train, method="physical", setup=setup)
    # least squares is not physical here: the optimum is on the boundary, and the certified
    # gap still closes (dynid.identification.physical_fit.solve_physical), with the constraints
    # named
    assert est.converged and est.duality_gap <= COST_TOL, (est.n_steps, est.duality_gap)
    assert any("pseudo-inertia rank" in a for a in est.active_constraints)
    n = 7
    pi = np.asarray(est.parameters[: 10 * n]).reshape(n, 10)
    assert np.all(np.asarray(physical.pseudo_inertia_eigenvalues(pi))[:, 0] > 0)
    fr = np.asarray(est.parameters[11 * n :]).reshape(n, 3)
    assert np.all(fr[:, :2] > 0) and np.all(np.asarray(est.parameters[10 * n : 11 * n]) > 0)
    e_phys = dynid.relative_error(est.predict(s_test.q, s_test.qd, s_test.qdd), tau_ref)
    e_wls = dynid.relative_error(wls.predict(s_test.q, s_test.qd, s_test.qdd), tau_ref)
    assert e_phys < 1.1 * e_wls, (e_phys, e_wls)
