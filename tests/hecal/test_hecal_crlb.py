"""hecal.crlb: Fisher information vs the full nuisance model, vs Laplace, vs Monte Carlo."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

import hecal
from hecal.data import synthetic
from hecal.ml.refine import refine_arrays
from robocal import lie

N = 8
NOISE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=5e-3)


def _truth(seed=0, n=N):
    return synthetic.sample_problem(jax.random.PRNGKey(seed), n, rot_range=jnp.deg2rad(40.0))


def _full_fisher_schur(p, noise):
    """Independent reference: Fisher information of the full model, with the true robot poses as
    nuisance parameters, theta = (dX, dZ, u_1..u_N): A_k(theta) = A_k* exp(u_k) and
    B_k(theta) = Z'^-1 A_k(theta) X', each observed through its right perturbation; then the
    Schur complement on (dX, dZ)."""
    n = p.A_true.shape[0]
    sA = np.array([NOISE["trans_A"]] * 3 + [NOISE["rot_A"]] * 3)
    sB = np.array([NOISE["trans_B"]] * 3 + [NOISE["rot_B"]] * 3)

    def model(theta):
        X = jaxlie.SE3.from_matrix(p.X) @ jaxlie.SE3.exp(theta[:6])
        Z = jaxlie.SE3.from_matrix(p.Z) @ jaxlie.SE3.exp(theta[6:12])
        u = theta[12:].reshape(n, 6)
        out = []
        for k in range(n):
            A0 = jaxlie.SE3.from_matrix(p.A_true[k])
            B0 = jaxlie.SE3.from_matrix(p.B_true[k])
            Ak = A0 @ jaxlie.SE3.exp(u[k])
            Bk = Z.inverse() @ Ak @ X
            out.append((A0.inverse() @ Ak).log() / sA)
            out.append((B0.inverse() @ Bk).log() / sB)
        return jnp.concatenate(out)

    J = np.asarray(jax.jacfwd(model)(jnp.zeros(12 + 6 * n)))
    F = J.T @ J
    F11, F12, F22 = F[:12, :12], F[:12, 12:], F[12:, 12:]
    return F11 - F12 @ np.linalg.solve(F22, F12.T)


def test_crlb_equals_schur_complement_of_full_model():
    p = _truth()
    noise = hecal.NoiseModel(**NOISE)
    bound = np.asarray(hecal.crlb(p.A_true, p.B_true, p.X, p.Z, noise=noise))
    ref = np.linalg.inv(_full_fisher_schur(p, noise))
    np.testing.assert_allclose(bound, ref, rtol=1e-6, atol=1e-16)


def test_crlb_equals_laplace_at_truth():
    """The Laplace covariance from hecal.ml.losses' closed-form adjoint whitening, at the truth and
    on noise-free data, equals the jacfwd-based bound (checks the adjoint derivation)."""
    p = _truth()
    noise = hecal.NoiseModel(**NOISE)
    est = refine_arrays(p.A_true, p.B_true, p.X, p.Z, noise)
    bound = np.asarray(hecal.crlb(p.A_true, p.B_true, p.X, p.Z, noise=noise))
    np.testing.assert_allclose(np.asarray(est.covariance), bound, rtol=1e-6, atol=1e-16)


def test_mse_of_ml_matches_crlb_monte_carlo():
    """Reduced Monte Carlo (the validation script runs >= 500 trials at several noise levels):
    MSE of the ML estimate of X vs the trace of the bound, rotation and translation blocks."""
    trials = 150
    p = _truth(1)
    noise = hecal.NoiseModel(**NOISE)
    keys = jax.random.split(jax.random.PRNGKey(2), trials)

    def one(key):
        kA, kB = jax.random.split(key)
        A = synthetic.perturb(kA, p.A_true, NOISE["rot_A"], NOISE["trans_A"])
        B = synthetic.perturb(kB, p.B_true, NOISE["rot_B"], NOISE["trans_B"])
        est = refine_arrays(A, B, p.X, p.Z, noise)
        d = lie.log(lie.inverse(est.X) @ p.X)  # T_true = T_est exp(d)
        return d, est.converged

    d, ok = jax.jit(jax.vmap(one))(keys)
    assert bool(jnp.all(ok))
    bound = np.asarray(hecal.crlb(p.A_true, p.B_true, p.X, p.Z, noise=noise))
    mse_t = float(jnp.mean(jnp.sum(d[:, :3] ** 2, axis=1)))
    mse_r = float(jnp.mean(jnp.sum(d[:, 3:6] ** 2, axis=1)))
    # 150 trials: relative std of an MSE of 3 components is about sqrt(2 / 450) = 7 %.
    assert mse_t == pytest.approx(np.trace(bound[:3, :3]), rel=0.25)
    assert mse_r == pytest.approx(np.trace(bound[3:6, 3:6]), rel=0.25)


def test_singular_fisher_gives_infinite_variance():
    """Planar motions (parallel axes): inf variance along the unobservable translation of X."""
    rng = np.random.default_rng(1)
    p = _truth(3)
    A = np.stack(
        [
            np.asarray(lie.make_pose(lie.so3_exp(jnp.array([0.0, 0.0, a])), rng.normal(size=3)))
            for a in rng.uniform(0.3, 1.0, 5)
        ]
    )
    X = np.asarray(p.X)
    B = np.linalg.inv(X) @ A @ X
    c = hecal.batch.crlb_arrays(
        jnp.asarray(A), jnp.asarray(B), p.X, None, hecal.NoiseModel(**NOISE)
    )
    assert int(c.rank) == 5 and not bool(c.identifiable)
    n_body = X[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert abs(abs(np.asarray(c.null_space[:3, 0]) @ n_body) - 1) < 1e-6
    assert np.isinf(np.max(np.diag(np.asarray(c.covariance))))
    with pytest.raises(ValueError, match="noise model"):
        hecal.crlb(A, B, X, noise=hecal.NoiseModel())
