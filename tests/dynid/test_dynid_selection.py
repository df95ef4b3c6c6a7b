"""Defaults chosen by blocked cross-validation on the identification log
(dynid.identification.selection).

Simulated controller logs of a 3R arm whose truth is known: the cross-validation keeps a cutoff
that contains the excitation band and rejects one that cuts it; on a log with a joint creeping
at about 1e-3 rad/s under Coulomb friction ``sign(qd)`` it picks ``sign`` (or a smoothing below
the creep speed) over ``tanh(qd / 0.01)``, and a Coulomb term over viscous friction alone; on a
log without Coulomb friction it picks viscous friction alone. The segments are contiguous,
inside the identification log, and each fold's fit leaves out its segment and the gap. The
folds' estimates equal robocal.lsq's (QR) on the same rows.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dynid
from dynid.identification.selection import fold_estimate, paired_standard_error, segment_masks
from dynid.model.friction import friction_model, friction_regressor
from robocal.lsq import least_squares, weighted_least_squares

RATE = 200.0
PERIOD = 5.0  # s: Fourier fundamental 0.2 Hz, 5 harmonics: positions band-limited to 1 Hz
H = 5
_rng = np.random.default_rng(3)
_A, _B = _rng.uniform(-0.25, 0.25, (2, 2, H))


def arm(coulomb):
    """A 3R arm (shoulder, elbow, wrist) with viscous friction, the given Coulomb friction
    (``sign(qd)``: friction_eps unset) and torque offsets."""
    inertials = [
        {"mass": m, "com": np.array(c), "inertia_com": np.diag(i)}
        for m, c, i in (
            (4.0, [0.0, -0.05, 0.02], [0.05, 0.04, 0.03]),
            (3.0, [-0.2, 0.01, 0.0], [0.01, 0.06, 0.05]),
            (1.5, [-0.12, 0.0, 0.01], [0.004, 0.02, 0.02]),
        )
    ]
    return dynid.robot_from_dh(
        [[0, 0.3, 0, np.pi / 2], [0, 0, 0.4, 0], [0, 0, 0.3, 0]],
        inertials=inertials,
        viscous=[0.6, 0.4, 0.3],
        coulomb=coulomb,
        offset=[0.1, -0.05, 0.02],
    )


def motion(creep: float | None):
    """Joints 1 and 2 follow a Fourier series (band up to ``H / PERIOD`` = 1 Hz); joint 3 too,
    or, with ``creep`` (rad/s), creeps back and forth with speed at most ``creep``."""
    w = 2 * np.pi / PERIOD
    traj = dynid.FourierTrajectory(
        np.concatenate([_A, 0.8 * _A[:1]]), np.concatenate([_B, 0.8 * _B[:1]]), np.zeros(3), w
    )
    if creep is None:
        return traj
    wc = 2 * np.pi / 8.0

    def sample(t):
        q, qd, qdd = traj.sample(t)
        s, c = jnp.sin(wc * t), jnp.cos(wc * t)
        return (
            q.at[:, 2].set(0.3 + creep / wc * s),
            qd.at[:, 2].set(creep * c),
            qdd.at[:, 2].set(-creep * wc * s),
        )

    return sample


def simulated(coulomb, creep=None, duration=30.0, seed=0):
    return dynid.simulate_controller_log(
        arm(coulomb), motion(creep), duration=duration, rate=RATE, noise_tau=0.03,
        noise_q=1e-6, key=jax.random.PRNGKey(seed),
    )  # fmt: skip


def scores(sel):
    return {(c.cutoff, c.friction.terms, c.friction.eps): c.score for c in sel.candidates}


def test_cutoff_keeps_the_excitation_band():
    """Positions band-limited to 1 Hz: 3 and 8 Hz keep the band, 0.5 Hz cuts its upper half
    (the filtered states, hence the predicted torques, lose it, while the score compares them
    with the unfiltered torque). The cross-validation rejects 0.5 Hz by a wide margin."""
    log = simulated([1.0, 0.8, 0.6])
    sel = dynid.select_defaults(
        arm([1.0, 0.8, 0.6]), log, cutoffs=(0.5, 3.0, 8.0), frictions="viscous+coulomb", eps=0.0
    )
    sc = {c: s for (c, _, _), s in scores(sel).items()}
    assert sel.cutoff in (3.0, 8.0), sel.summary()
    assert sc[0.5] > 3 * min(sc[3.0], sc[8.0]), sel.summary()


def test_sign_chosen_for_a_creeping_joint():
    """The wrist creeps at up to 2e-3 rad/s under 0.6 N m of Coulomb friction (sign): with
    tanh(qd / 0.01) its holding torque drops to a fraction, so 0.01 loses to sign (or to a
    smoothing below the creep speed), and Coulomb friction beats viscous alone."""
    coulomb = [1.0, 0.8, 0.6]
    log = simulated(coulomb, creep=2e-3)
    robot = arm(coulomb)
    sel = dynid.select_defaults(
        robot, log, cutoffs=(4.0,), frictions=("viscous", "viscous+coulomb"), eps=(0.0, 1e-3, 1e-2)
    )
    vc = ("viscous", "coulomb")
    assert sel.friction.terms == vc, sel.summary()
    assert sel.eps <= 1e-3, sel.summary()
    # the loss of tanh(qd / 0.01) is many standard errors of the cross-validation's own spread
    by = {(c.friction.terms, c.friction.eps): c for c in sel.candidates}
    excess = by[vc, 0.01].score ** 2 - sel.chosen.score**2
    assert excess > 5 * paired_standard_error(by[vc, 0.01], sel.chosen), sel.summary()
    # end to end: identify(robot, log) runs the same selection, records it, and recovers the
    # creeping wrist's Coulomb coefficient (0.6 N m) where tanh(qd / 0.01) loses it
    est = dynid.identify(robot, log, selection=sel)
    assert est.selection == sel and est.friction == sel.friction
    fc = dict(zip(est.base_names, np.asarray(est.base_parameters), strict=True))
    smooth = dynid.identify(robot, sel.preprocess(log), friction="viscous+coulomb", eps=0.01)
    fs = dict(zip(smooth.base_names, np.asarray(smooth.base_parameters), strict=True))
    name = f"{robot.joint_names[2]}.coulomb"
    assert abs(fc[name] - 0.6) < 0.05, fc[name]
    assert abs(fs[name] - 0.6) > 3 * abs(fc[name] - 0.6), (fs[name], fc[name])
    back = dynid.Identification.from_json(est.to_json(), robot)
    assert back.selection == sel


def test_viscous_alone_when_the_data_have_no_coulomb_friction():
    """Without Coulomb friction in the truth, the Coulomb and Stribeck columns only fit noise:
    the one-standard-error rule keeps viscous friction alone (and no friction at all is
    worse)."""
    log = simulated([0.0, 0.0, 0.0], seed=1)
    sel = dynid.select_defaults(arm([0.0, 0.0, 0.0]), log, cutoffs=(4.0,), eps=(0.0, 0.01))
    assert sel.friction.terms == ("viscous",), sel.summary()
    sc = scores(sel)
    assert sc[(4.0, (), 0.0)] > 1.5 * sc[(4.0, ("viscous",), 0.0)], sel.summary()


def test_segments_are_contiguous_inside_the_log_and_folds_leave_out_the_gap():
    log = simulated([1.0, 0.8, 0.6], duration=12.0)
    sel = dynid.select_defaults(
        arm([1.0, 0.8, 0.6]), log, cutoffs=(3.0, 6.0), frictions="viscous", n_segments=4
    )
    seg = np.asarray(sel.segments)
    assert seg.shape == (4, 2)
    np.testing.assert_allclose(seg[1:, 0], seg[:-1, 1])  # contiguous
    np.testing.assert_allclose(np.diff(seg, axis=1), seg[0, 1] - seg[0, 0])  # equal durations
    t = np.asarray(log.t)
    assert t[0] <= seg[0, 0] and seg[-1, 1] <= t[-1]  # inside the identification log
    assert sel.gap == pytest.approx(2 / 3.0) and sel.trim == pytest.approx(1 / 3.0)
    # every sample of each cutoff's samples in exactly one segment, in time order; fold k fits
    # on samples farther than the gap from segment k, and on all of those
    for c in (3.0, 6.0):
        s = dynid.preprocess(log, cutoff=c, trim=sel.trim)
        ts = np.asarray(s.t)
        labels, train = segment_masks(ts, np.append(seg[:, 0], seg[-1, 1]), sel.gap)
        assert np.all(labels >= 0) and np.all(np.diff(labels) >= 0)
        assert set(labels.tolist()) == set(range(4))
        for k in range(4):
            dist = np.maximum(seg[k, 0] - ts, ts - seg[k, 1])  # > 0 outside segment k
            np.testing.assert_array_equal(train[k], dist > sel.gap)


def test_fold_estimate_equals_least_squares_on_the_same_rows():
    rng = np.random.default_rng(0)
    T, n, P = 300, 3, 8
    Phi = rng.normal(size=(T, n, P)) * rng.uniform(0.1, 10, P)
    tau = np.einsum("tnp,p->tn", Phi, rng.normal(size=P)) + rng.normal(size=(T, n)) * [
        0.1,
        1.0,
        3.0,
    ]
    rows = np.arange(T) % 7 != 0
    A, y = Phi[rows], tau[rows]
    G = np.einsum("tjp,tjq->jpq", A, A)
    b = np.einsum("tjp,tj->jp", A, y)
    yy = np.sum(y * y, axis=0)
    ols = least_squares(jnp.asarray(A), jnp.asarray(y))
    wls = weighted_least_squares(jnp.asarray(A), jnp.asarray(y)).wls
    np.testing.assert_allclose(fold_estimate(G, b, yy, len(A), "ols"), ols.beta, rtol=1e-9)
    np.testing.assert_allclose(fold_estimate(G, b, yy, len(A), "wls"), wls.beta, rtol=1e-9)


def test_sign_coulomb_column_is_eps_zero():
    qd = jnp.asarray([[-1e-4, 0.0, 2e-3]])
    F = friction_regressor(qd, friction_model("coulomb", eps=0.0, offset=False))
    np.testing.assert_array_equal(np.asarray(F)[0].diagonal(), [-1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="stribeck"):
        friction_model("viscous+coulomb+stribeck", eps=0.0)
