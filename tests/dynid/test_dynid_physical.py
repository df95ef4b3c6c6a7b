"""Log-Cholesky chart of the pseudo-inertia (dynid.model.physical): PD-ness, round trip,
derivatives; the physical estimate (dynid.identification.physical_fit) on a boundary optimum:
certified gap, active constraints named, KKT checked on the objective rebuilt from the regressor; an
interior one."""

from types import SimpleNamespace

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynid.identification.result import Identification
from dynid.model import physical

thetas = hnp.arrays(
    np.float64, (10,), elements=st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
)


def box_inertial(m, a, b, c, offset):
    """A solid box (sides a, b, c along x, y, z) with centre at ``offset``, about the origin."""
    ic = m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    cx = np.asarray(offset)
    i0 = ic + m * (cx @ cx * np.eye(3) - np.outer(cx, cx))  # parallel axis theorem
    return np.array([m, *(m * cx), i0[0, 0], i0[0, 1], i0[1, 1], i0[0, 2], i0[1, 2], i0[2, 2]])


def test_pseudo_inertia_of_a_box_is_its_second_moment():
    # Independent check: for a box the density's second moment about the origin is
    # Sigma = m (diag(a^2, b^2, c^2) / 12 + c c^T), h = m c.
    m, a, b, c, off = 2.5, 0.3, 0.1, 0.2, np.array([0.05, -0.02, 0.3])
    J = np.asarray(physical.pseudo_inertia(box_inertial(m, a, b, c, off)))
    sigma = m * (np.diag([a * a, b * b, c * c]) / 12.0 + np.outer(off, off))
    np.testing.assert_allclose(J[:3, :3], sigma, atol=1e-14)
    np.testing.assert_allclose(J[:3, 3], m * off, atol=1e-14)
    assert J[3, 3] == m
    pi = box_inertial(m, a, b, c, off)
    np.testing.assert_allclose(
        physical.inertial_from_pseudo_inertia(physical.pseudo_inertia(pi)), pi, atol=1e-14
    )


def test_consistency_detects_triangle_inequality_violation_and_negative_mass():
    good = box_inertial(1.0, 0.2, 0.2, 0.2, [0.0, 0.0, 0.1])
    assert bool(physical.is_physically_consistent(good))
    bad = good.copy()
    bad[4] = bad[6] + bad[9] + 0.01  # I_xx > I_yy + I_zz: no density has it
    assert not bool(physical.is_physically_consistent(bad))
    neg = good.copy()
    neg[0] = -1.0
    assert not bool(physical.is_physically_consistent(neg))
    # A body whose centre of mass lies too far for its inertia (h h^T / m exceeds Sigma).
    far = good.copy()
    far[1:4] = [0.0, 0.0, 5.0]
    assert not bool(physical.is_physically_consistent(far))


@settings(max_examples=40, deadline=None)
@given(thetas)
def test_every_theta_gives_a_physical_body_and_round_trips(theta):
    pi = physical.log_cholesky_to_inertial(jnp.asarray(theta))
    ev = np.asarray(physical.pseudo_inertia_eigenvalues(pi))
    assert ev[0] > 0.0
    np.testing.assert_allclose(float(pi[0]), np.exp(2.0 * theta[0]), rtol=1e-12)
    back = np.asarray(physical.inertial_to_log_cholesky(pi))
    np.testing.assert_allclose(back, theta, atol=1e-7 * (1 + np.abs(theta).max()))
    # the inertia about the origin satisfies the triangle inequalities
    ixx, iyy, izz = float(pi[4]), float(pi[6]), float(pi[9])
    assert ixx + iyy >= izz - 1e-12 and iyy + izz >= ixx - 1e-12 and ixx + izz >= iyy - 1e-12


def test_round_trip_from_a_physical_body():
    pi = box_inertial(3.0, 0.4, 0.1, 0.25, [0.1, 0.2, -0.05])
    theta = physical.inertial_to_log_cholesky(pi)
    np.testing.assert_allclose(physical.log_cholesky_to_inertial(theta), pi, rtol=1e-12)
    assert np.all(np.isnan(physical.inertial_to_log_cholesky(-pi)))


def test_derivatives_forward_reverse_and_finite_differences_agree():
    theta = jnp.array([0.3, -0.2, 0.1, -0.4, 0.05, -0.1, 0.2, 0.3, -0.2, 0.1])
    f = physical.log_cholesky_to_inertial
    jf = np.asarray(jax.jacfwd(f)(theta))
    jr = np.asarray(jax.jacrev(f)(theta))
    h = 1e-6
    fd = np.stack(
        [
            (np.asarray(f(theta + h * e)) - np.asarray(f(theta - h * e))) / (2 * h)
            for e in np.eye(10)
        ],
        -1,
    )
    np.testing.assert_allclose(jf, jr, atol=1e-12)
    np.testing.assert_allclose(jf, fd, atol=1e-7)
    # the chart is a local diffeomorphism: its Jacobian is invertible
    assert np.linalg.matrix_rank(jf) == 10


def test_softplus_inverse_and_float32():
    y = jnp.array([1e-3, 0.5, 3.0, 40.0])
    np.testing.assert_allclose(physical.softplus(physical.softplus_inverse(y)), y, rtol=1e-10)
    t32 = jnp.linspace(-1, 1, 10, dtype=jnp.float32)
    assert physical.log_cholesky_to_inertial(t32).dtype == jnp.float32


@pytest.mark.parametrize("batch", [(3,), (2, 4)])
def test_batched(batch):
    theta = jnp.asarray(np.random.default_rng(0).normal(size=(*batch, 10)) * 0.5)
    pi = physical.log_cholesky_to_inertial(theta)
    assert pi.shape == (*batch, 10)
    assert bool(jnp.all(physical.is_physically_consistent(pi)))
    np.testing.assert_allclose(physical.inertial_to_log_cholesky(pi), theta, atol=1e-9)


# ---------------------------------------------------------------- the constrained estimate
# dynid.identify(method="physical") on a simulated TX90 whose truth lies on the boundary of the
# physical set (a flat plate on the flange, a frictionless wrist), so that with noise the least
# squares optimum is not physical and the constrained optimum is on the boundary.

EPS = 0.01  # Coulomb smoothing (rad/s)
T_SAMPLES = 400
NOISE = 0.05  # N m


def _tx90_case(plate_thickness, wrist_friction, noise=NOISE):
    import dynid

    robot = dynid.models.tx90()
    n = robot.n_joints
    p = np.asarray(robot.parameters).copy()
    joint = np.stack(
        [
            0.5 + 0.1 * np.arange(n),
            2.0 + 0.3 * np.arange(n),
            3.0 - 0.2 * np.arange(n),
            0.1 * np.arange(n) - 0.2,
        ],
        1,
    )
    joint[5, 1:3] = wrist_friction  # viscous, Coulomb of the wrist's last joint
    p[10 * n :] = joint.reshape(-1)
    p[50:60] = box_inertial(2.0, 0.2, 0.2, plate_thickness, [0.0, 0.0, 0.05])
    robot = robot.with_parameters(p)
    setup = dynid.identification_setup(robot, eps=EPS)
    rng = np.random.default_rng(0)
    q = rng.uniform(-2.0, 2.0, (T_SAMPLES, n))
    qd = rng.normal(size=(T_SAMPLES, n))
    qdd = 2.0 * rng.normal(size=(T_SAMPLES, n))
    pc = p.copy()
    pc[10 * n + 2 :: 4] = 0.0  # Coulomb added smoothed, as the identification models it
    tau = np.asarray(robot.with_parameters(pc).inverse_dynamics(q, qd, qdd))
    tau = tau + p[10 * n + 2 :: 4] * np.tanh(qd / EPS)
    tau = tau + noise * np.random.default_rng(1).normal(size=tau.shape)
    samples = SimpleNamespace(q=q, qd=qd, qdd=qdd, tau=tau)
    truth = np.concatenate([p[: 10 * n], joint[:, 0], joint[:, 1:].reshape(-1)])
    return robot, setup, samples, truth


def _objective(setup, samples, est, wls):
    """``f0`` of the estimate from the regressor (not the solver's factor), its Hessian, and
    the unconstrained minimiser: the weighted data term plus the stated prior."""
    from dynid.identification.physical_fit import (
        default_initial,
        full_from_theta,
        prior_widths,
        theta_from_full,
    )
    from dynid.identification.setup import identification_regressor

    Phi = np.asarray(identification_regressor(setup, samples.q, samples.qd, samples.qdd, full=True))
    w = np.asarray(est.joint_weights)
    A = (Phi * w[None, :, None]).reshape(-1, Phi.shape[-1])
    y = (np.asarray(samples.tau) * w).reshape(-1)
    init = default_initial(setup, np.asarray(wls.parameters))
    p0 = np.asarray(full_from_theta(setup, jnp.asarray(theta_from_full(setup, init))))
    s = prior_widths(setup, p0, 1.0)

    def f0(p):
        r = A @ p - y
        d = (p - p0) / s
        return 0.5 * (r @ r + d @ d)

    H = A.T @ A + np.diag(1.0 / s**2)
    p_free = np.linalg.solve(H, A.T @ y + p0 / s**2)
    return f0, H, p_free


@pytest.fixture(scope="module")
def boundary_case():
    import dynid

    robot, setup, samples, truth = _tx90_case(plate_thickness=0.0, wrist_friction=0.0)
    est = dynid.identify(robot, samples, method="physical", setup=setup)
    wls = dynid.identify(robot, samples, method="wls", setup=setup)
    return setup, est, truth, *_objective(setup, samples, est, wls)


def _slope_bound(gap, kappa):
    """Lowest directional derivative of a convex ``f`` at a point within ``gap`` of its minimum
    over a convex set, along ``d`` to another point of the set, with ``d^T H d = kappa``:
    ``f(p + s d) >= f(p) - gap`` for s in [0, 1] and ``f(p + s d) = f(p) + s f' + s^2 kappa / 2``
    give ``f' >= -min_s (gap / s + s kappa / 2)``."""
    s = min(1.0, np.sqrt(2.0 * gap / kappa)) if kappa > 0 else 1.0
    return -(gap / s + s * kappa / 2.0)


def test_boundary_optimum_converges_with_its_active_constraints_named(boundary_case):
    from dynid.identification.physical_fit import COST_TOL, full_from_theta, theta_from_full

    setup, est, truth, f0, H, p_free = boundary_case
    n = setup.robot.n_joints
    p = np.asarray(est.parameters, dtype=np.float64)
    assert est.converged and 0.0 <= est.duality_gap <= COST_TOL, (est.n_steps, est.duality_gap)
    # least squares (the unconstrained minimiser of the same objective) is not physical
    ev_free = np.asarray(physical.pseudo_inertia_eigenvalues(p_free[: 10 * n].reshape(n, 10)))
    pos = np.concatenate([np.zeros(10 * n, bool), np.ones(n, bool), np.tile([1, 1, 0], n) > 0])
    assert ev_free[:, 0].min() < 0 or p_free[pos].min() < 0
    # the plate on the flange is named, thin along its normal (the flange's z axis)
    act = est.active_constraints
    plate = [a for a in act if a.startswith("link_6: pseudo-inertia rank 3 (a plane")]
    assert len(plate) == 1, act
    normal = np.array([float(x) for x in plate[0].split("[")[1].split("]")[0].split(",")])
    assert abs(normal[2]) > 0.99
    names = np.asarray(setup.full_names)[pos]
    assert "joint_6.viscous >= 0" in act
    back = Identification.from_json(est.to_json(), setup.robot)
    assert back.active_constraints == act and back.duality_gap == est.duality_gap

    # KKT, checked on f0 from the regressor: the data push outward on every named constraint,
    # and no feasible point is better than the certified gap allows, to first and zero order.
    gap = est.duality_gap
    J = np.asarray(physical.pseudo_inertia(p[: 10 * n].reshape(n, 10)))
    grad = lambda d: (f0(p + 1e-3 * d) - f0(p - 1e-3 * d)) / 2e-3  # noqa: E731 (f0 quadratic)
    on_boundary = p.copy()
    for i in range(n):
        if not any(a.startswith(f"link_{i + 1}: ") for a in act):
            continue
        rank = int(next(a for a in act if a.startswith(f"link_{i + 1}: ")).split("rank ")[1][0])
        w, V = np.linalg.eigh(J[i])
        for j in range(4 - rank):  # the directions that lower the active eigenvalues
            out = np.zeros_like(p)
            out[10 * i : 10 * i + 10] = np.asarray(
                physical.inertial_from_pseudo_inertia(-np.outer(V[:, j], V[:, j]))
            )
            assert grad(out) < 0, (i, j, grad(out))
        w[: 4 - rank] = 0.0
        on_boundary[10 * i : 10 * i + 10] = np.asarray(
            physical.inertial_from_pseudo_inertia((V * w) @ V.T)
        )
    for nm, k in zip(names, np.flatnonzero(pos), strict=True):
        if f"{nm} >= 0" in act:
            e = np.zeros_like(p)
            e[k] = -1.0
            assert grad(e) < 0, nm
            on_boundary[k] = 0.0
    rng = np.random.default_rng(2)
    th = theta_from_full(setup, p)
    feasible = [truth, on_boundary] + [
        np.asarray(full_from_theta(setup, jnp.asarray(th + 0.05 * rng.normal(size=th.shape))))
        for _ in range(20)
    ]
    for q in feasible:
        d = q - p
        kappa = d @ H @ d
        assert grad(d) >= _slope_bound(gap, kappa) - 1e-9 * abs(f0(p)), (grad(d), kappa)
        assert f0(q) >= f0(p) - gap - 1e-12 * abs(f0(p))


def test_interior_optimum_converges_with_no_active_constraint(boundary_case):
    # A body of thickness, friction on every joint, the prior centred on the truth (a good CAD
    # model: the directions the data do not see are held inside too) and noise 100 times
    # lower, so that the estimate's spread stays inside the truth's margin to the boundary
    # (the CAD wrist, link_5, is within 3e-4 of it): the optimum is interior, the certified
    # gap closes all the same and nothing is reported active.
    import dynid
    from dynid.identification.physical_fit import COST_TOL

    robot, setup, samples, truth = _tx90_case(
        plate_thickness=0.05, wrist_friction=1.0, noise=NOISE / 100
    )
    est = dynid.identify(robot, samples, method="physical", setup=setup, initial=truth)
    assert est.converged and est.duality_gap <= COST_TOL, (est.n_steps, est.duality_gap)
    assert est.active_constraints == (), est.active_constraints
    ev = np.asarray(physical.pseudo_inertia_eigenvalues(est.parameters[:60].reshape(6, 10)))
    assert np.all(ev[:, 0] > 0)
