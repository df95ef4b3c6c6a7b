"""The screw-axis solver and the X-free consistency check (``hecal.closed_form.screw``).

Independent references: the exact X used to generate noise-free motions (``B_k = X^-1 A_k X``,
numpy Rodrigues rotations); Monte Carlo draws of the right perturbation, ``T expm(hat(delta))``
with scipy's ``expm`` (not hecal's SE(3) kernels); the Cramér-Rao bound of ``hecal.ml.bound`` on the
true poses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _rigid import pose as _pose
from _rigid import rot as _rot
from scipy import stats
from scipy.linalg import expm

import hecal
from hecal.closed_form import axxb, screw
from hecal.data import synthetic
from hecal.ml.bound import crlb_arrays
from robocal import lie

TOL = 1e-9
K = 28  # motions per noise-free problem (shared shapes: one compilation per test)
N = 12  # absolute poses of the consistency and calibrate tests
# the default study's baseline (experiments/studies/default.toml): TX90 + Polaris
BASE_NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)


def _hat6(xi):
    rho, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    M[:3, 3] = rho
    return M


def _angles(kind, rng, k):
    if kind in ("generic", "X180"):
        return rng.uniform(0.1, np.pi, k)
    if kind == "small":
        return np.deg2rad(rng.uniform(2.0, 3.0, k))
    if kind == "near_pi":
        a = np.pi - rng.uniform(0, 1e-2, k)
        a[:2] = np.pi
        return a
    if kind == "parallel":
        return rng.uniform(0.3, 1.0, k)
    raise ValueError(kind)


def _axis(kind, rng):
    if kind == "parallel":  # within about 3 deg of the z axis
        return np.array([0.0, 0.0, 1.0]) + 0.05 * rng.normal(size=3)
    return rng.normal(size=3)


def _spd(rng, k, scale):
    G = rng.normal(size=(k, 6, 6))
    return scale**2 * (G @ np.swapaxes(G, -1, -2) / 6 + np.eye(6))


def _motions(kind, seed=0, k=K):
    rng = np.random.default_rng(seed)
    X = _pose(
        _rot(rng, np.pi if kind == "X180" else rng.uniform(0, np.pi)), rng.normal(size=3) * 0.1
    )
    A = np.stack(
        [
            _pose(_rot(rng, a, _axis(kind, rng)), rng.uniform(-0.2, 0.2, 3))
            for a in _angles(kind, rng, k)
        ]
    )
    return A, np.linalg.inv(X) @ A @ X, X


def _err(T, T_true):
    return float(lie.rotation_error(T, T_true)), float(lie.translation_error(T, T_true))


# --- noise-free recovery ----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["generic", "small", "near_pi", "parallel", "X180"])
def test_noise_free_recovery_with_any_weights(kind):
    """Exact on noise-free motions whatever the (SPD) covariances: unit, and random full ones."""
    A, B, X = _motions(kind)
    rng = np.random.default_rng(1)
    for cA, cB in ((None, None), (_spd(rng, K, 1e-3), _spd(rng, K, 2e-3))):
        for steps in (0, 1):
            Xe = screw.solve(jnp.asarray(A), jnp.asarray(B), cA, cB, steps=steps)
            rot, tr = _err(Xe, X)
            assert rot < TOL and tr < TOL, (kind, steps, rot, tr)


def test_noise_free_absolute_poses_through_calibrate():
    """``calibrate(method="screw", refine=False)`` is the weighted closed form alone, X and Z."""
    p = synthetic.sample_problem(jax.random.PRNGKey(3), N, rot_range=0.3, trans_range=0.05)
    noise = hecal.NoiseModel(**BASE_NOISE)
    prob = hecal.eye_to_hand(np.asarray(p.A), np.asarray(p.B), noise=noise)
    for method in ("screw", "screw_axzb"):
        est = hecal.calibrate(prob, method=method, refine=False)
        assert max(_err(est.X, p.X) + _err(est.Z, p.Z)) < TOL, method
    X, Z = screw.solve_poses(prob.A, prob.B, *prob.pose_covariances(), absolute=prob.absolute)
    np.testing.assert_allclose(est.X, X, atol=1e-12)


# --- the decomposition and its covariance --------------------------------------------------------


def test_twist_is_the_screw_and_its_invariants_are_shared():
    """``xi = (theta m + d u, theta u)`` with ``(u, m)`` the Plücker line of the axis, and
    ``A = X B X^-1`` has the same angle and displacement as ``B``, its line moved by ``X``."""
    A, B, X = _motions("generic", seed=4)
    sA, sB = screw.decompose(jnp.asarray(A)), screw.decompose(jnp.asarray(B))
    np.testing.assert_allclose(sA.angle, sB.angle, atol=1e-12)
    np.testing.assert_allclose(sA.displacement, sB.displacement, atol=1e-12)
    R, t = X[:3, :3], X[:3, 3]
    np.testing.assert_allclose(sA.direction, sB.direction @ R.T, atol=1e-12)
    np.testing.assert_allclose(
        sA.moment, sB.moment @ R.T + np.cross(t, sB.direction @ R.T), atol=1e-12
    )
    for k in range(3):  # a point p on the axis is fixed by the rotation part: (I - R) p = t - d u
        u, m = np.asarray(sA.direction[k]), np.asarray(sA.moment[k])
        p = np.cross(u, m)
        lhs = (np.eye(3) - A[k, :3, :3]) @ p
        np.testing.assert_allclose(lhs, A[k, :3, 3] - float(sA.displacement[k]) * u, atol=1e-12)


@pytest.mark.parametrize("angle", [1e-3, 0.4, np.pi - 0.05])
def test_covariance_matches_monte_carlo(angle):
    """Whitened Monte Carlo twists and invariants are chi-square with 6 and 2 dof per draw."""
    rng = np.random.default_rng(7)
    T = _pose(_rot(rng, angle), [0.1, -0.05, 0.2])
    sigma = 1e-4 * angle if angle < 0.01 else 1e-4  # first order needs sigma << angle
    cov = _spd(rng, 1, sigma)[0]
    s = screw.decompose(jnp.asarray(T[None]), jnp.asarray(cov[None]))
    M = 400
    L = np.linalg.cholesky(cov)
    draws = np.stack([T @ expm(_hat6(L @ rng.normal(size=6))) for _ in range(M)])
    d = screw.decompose(jnp.asarray(draws))
    r = np.asarray(d.twist) - np.asarray(s.twist)
    q6 = np.sum(r * np.linalg.solve(np.asarray(s.twist_covariance[0]), r.T).T)
    ri = np.stack([np.asarray(d.angle - s.angle), np.asarray(d.displacement - s.displacement)], -1)
    q2 = np.sum(ri * np.linalg.solve(np.asarray(s.invariant_covariance[0]), ri.T).T)
    alpha = 1e-6
    for q, dof in ((q6, 6 * M), (q2, 2 * M)):
        lo, hi = stats.chi2.ppf(alpha / 2, dof), stats.chi2.ppf(1 - alpha / 2, dof)
        assert lo < q < hi, (angle, q, dof, lo, hi)


def test_axis_weight_vanishes_with_the_angle():
    """At small angles the twist covariance stays finite while the axis' information goes to
    zero as theta^2 (the axis is undefined at zero rotation: no weight, no blow-up)."""
    rng = np.random.default_rng(2)
    cov = np.eye(6) * 1e-6
    axis = rng.normal(size=3)
    angles = np.array([1e-1, 1e-3, 1e-6, 1e-9])
    T = np.stack([_pose(_rot(rng, a, axis), [0.1, 0.0, 0.0]) for a in angles])
    s = screw.decompose(jnp.asarray(T), jnp.asarray(np.broadcast_to(cov, (4, 6, 6))))
    assert np.all(np.isfinite(np.asarray(s.twist_covariance)))
    tr = np.trace(np.asarray(s.twist_covariance[:, 3:, 3:]), axis1=-2, axis2=-1)
    np.testing.assert_allclose(tr, 3e-6, rtol=1e-2)
    info = np.linalg.norm(np.asarray(s.axis_information), axis=(-2, -1))
    np.testing.assert_allclose(info / angles**2, info[0] / angles[0] ** 2, rtol=1e-2)


# --- efficiency against the Cramér-Rao bound -----------------------------------------------------


def _efficiency_trials(rot_range, trials, seed=11, n=20):
    noise = hecal.NoiseModel(**BASE_NOISE)

    def trial(key):
        p = synthetic.sample_problem(key, n, rot_range=rot_range, trans_range=0.05, **BASE_NOISE)
        cA, cB = noise.covariances(n, p.A.dtype)
        Xs, _ = screw.solve_axzb(p.A, p.B, cA, cB)
        Xp = axxb.solve(*hecal.batch.relative_motions(p.A, p.B, "all"), "park")
        bound = jnp.diagonal(crlb_arrays(p.A_true, p.B_true, p.X, p.Z, noise).covariance)
        err = jnp.stack(
            [
                jnp.stack([lie.rotation_error(X, p.X), lie.translation_error(X, p.X)])
                for X in (Xs, Xp)
            ]
        )
        return err**2, bound[3:6].sum(), bound[:3].sum()

    keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    return (np.asarray(v) for v in jax.jit(jax.vmap(trial))(keys))


def test_efficiency_at_small_rotations_beats_park_and_reaches_the_bound():
    """10 deg, 20 poses, the default study's noise: screw's MSE of X's rotation is at the bound
    and far below Park's (measured over 200 trials: efficiency 0.98 against Park's 15.2).

    Bands: over T trials each squared rotation error is about tr(CRLB_t) chi2(3) / 3, so
    ``sum err^2 / sum tr`` is about chi2(nu) / nu with nu = 3 (sum tr)^2 / sum tr^2
    (Satterthwaite, isotropic approximation); an efficient estimator lies in its two-sided 1e-6
    quantiles. Two estimators of equal MSE give an MSE ratio F(3T, 3T); Park / screw above the
    upper 1e-6 quantile rejects equality.
    """
    T = 30
    e2, tr_rot, tr_trans = _efficiency_trials(0.1745, T)
    alpha = 1e-6
    for col, tr in ((0, tr_rot), (1, tr_trans)):
        nu = 3 * tr.sum() ** 2 / np.sum(tr**2)
        eff = e2[:, 0, col].sum() / tr.sum()
        lo, hi = stats.chi2.ppf(alpha / 2, nu) / nu, stats.chi2.ppf(1 - alpha / 2, nu) / nu
        assert lo < eff < hi, (col, eff, lo, hi)
    ratio = e2[:, 1, 0].sum() / e2[:, 0, 0].sum()
    assert ratio > stats.f.ppf(1 - alpha, 3 * T, 3 * T), ratio


def test_vmap_matches_loop():
    probs = [_motions("generic", seed=s) for s in range(3)]
    A = np.stack([p[0] for p in probs])
    B = np.stack([p[1] for p in probs])
    rng = np.random.default_rng(5)
    cA, cB = _spd(rng, 3 * K, 1e-3).reshape(3, K, 6, 6), _spd(rng, 3 * K, 2e-3).reshape(3, K, 6, 6)
    # noisy motions, so that the weights matter
    A = A @ np.stack([expm(_hat6(1e-3 * rng.normal(size=6))) for _ in range(3 * K)]).reshape(
        A.shape
    )
    Xb = np.asarray(jax.vmap(screw.solve)(A, B, cA, cB))
    for b in range(3):
        np.testing.assert_allclose(Xb[b], screw.solve(A[b], B[b], cA[b], cB[b]), atol=1e-12)
        assert _err(Xb[b], probs[b][2])[0] < 1e-2


# --- X-free consistency ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rig():
    p = synthetic.sample_problem(
        jax.random.PRNGKey(21), N, rot_range=0.35, trans_range=0.05, **BASE_NOISE
    )
    return np.asarray(p.A), np.asarray(p.B), hecal.NoiseModel(**BASE_NOISE)


def test_consistency_passes_clean_data(rig):
    A, B, noise = rig
    c = hecal.screw_consistency(hecal.eye_to_hand(A, B, noise=noise))
    assert c.ok and c.best_shift is None, c.messages
    assert c.chi2.shape == (N * (N - 1) // 2,)
    assert "consistent" in str(c) and "angle A" in c.table()


def test_consistency_names_an_injected_outlier(rig):
    A, B, noise = rig
    B = B.copy()
    B[7] = B[7] @ expm(_hat6(np.array([0.0, 0.004, 0.0, 0.03, 0.0, 0.0])))  # 1.7 deg, 4 mm
    c = hecal.screw_consistency(hecal.eye_to_hand(A, B, noise=noise))
    assert list(c.flagged) == [7], c.messages
    assert any(m.startswith("pose 7 (from pose") and "turned" in m for m in c.messages), c.messages
    # without a noise model, the data's own robust spread finds it too
    c = hecal.screw_consistency(hecal.eye_to_hand(A, B))
    assert 7 in c.flagged and c.flagged.size <= 2, c.messages


def test_consistency_detects_a_mis_paired_stream(rig):
    """Sensor sample i + 1 paired with robot pose i: every pose flagged, the shift named."""
    A, B, noise = rig
    c = hecal.screw_consistency(hecal.eye_to_hand(A[:-1], B[1:], noise=noise))
    assert c.flagged.size > (N - 1) // 2
    assert c.best_shift == -1, c.messages
    assert any("offset by -1 sample" in m for m in c.messages), c.messages


def test_consistency_of_motion_pairs_names_the_motion():
    A, B, _ = _motions("generic", seed=9)
    B = B.copy()
    B[5] = B[5] @ expm(_hat6(np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0])))
    noise = hecal.NoiseModel(rot_A=1e-4, trans_A=1e-4, rot_B=1e-3, trans_B=1e-3)
    c = hecal.screw_consistency(hecal.from_motions(A, B, noise=noise))
    assert list(c.flagged) == [5], c.messages
    assert c.messages[0].startswith("motion 5:")
