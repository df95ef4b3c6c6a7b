"""Log-Cholesky chart of the pseudo-inertia (dynid.physical): PD-ness, round trip, derivatives."""

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynid import physical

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
