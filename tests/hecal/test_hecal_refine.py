"""hecal.refine: noise-free recovery, vmap, float32, convergence report, derivatives, bad input."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _hecal import refine
from scipy.stats import chi2

import hecal
from hecal.data import synthetic
from hecal.ml.refine import refine_arrays
from robocal import lie, se3

N = 6
NOISE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=5e-3)


def _problem(seed, noisy=False, n=N):
    key = jax.random.PRNGKey(seed)
    kw = NOISE if noisy else {}
    p = synthetic.sample_problem(key, n, rot_range=jnp.deg2rad(40.0), **kw)
    k1, k2 = jax.random.split(jax.random.fold_in(key, 7))
    X0 = synthetic.perturb(k1, p.X, 0.05, 0.02)  # about 5 deg and 3 cm off
    Z0 = synthetic.perturb(k2, p.Z, 0.05, 0.02)
    return p, X0, Z0


def _motions(p):
    return lie.inverse(p.A[:-1]) @ p.A[1:], lie.inverse(p.B[:-1]) @ p.B[1:]


def test_lean_exp_log_match_matrix_exponential():
    """The matrix exp / log of the losses agree with scipy's expm / logm of the 4x4 twist."""
    from scipy.linalg import expm

    rng = np.random.default_rng(0)
    axes = rng.normal(size=(10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-9, 1e-5, 1e-2, 0.3, 1.0, 2.0, 3.0, np.pi - 1e-4, np.pi - 1e-7])
    xi = np.concatenate([rng.normal(size=(10, 3)), axes * angles[:, None]], axis=1)
    twist = np.zeros((10, 4, 4))
    twist[:, :3, :3] = np.asarray(se3.hat(jnp.asarray(xi[:, 3:])))
    twist[:, :3, 3] = xi[:, :3]
    T_ref = np.stack([expm(m) for m in twist])
    np.testing.assert_allclose(se3.exp(jnp.asarray(xi)), T_ref, atol=1e-12)
    # log inverts exp (|omega| < pi); near pi the rotation axis comes from the symmetric part.
    np.testing.assert_allclose(se3.log(jnp.asarray(T_ref)), xi, atol=1e-7)
    np.testing.assert_allclose(se3.log(jnp.asarray(T_ref))[:8], xi[:8], atol=1e-11)


@pytest.mark.parametrize("backend", ["optimistix", "jaxopt"])
@pytest.mark.parametrize("solver", ["lm", "gn"])
@pytest.mark.parametrize("absolute", [True, False], ids=["AXZB", "AXXB"])
def test_noise_free_recovery(absolute, solver, backend):
    p, X0, Z0 = _problem(0)
    if absolute:
        est = refine(p.A, p.B, X0, Z0, solver=solver, backend=backend)
        assert lie.rotation_error(est.Z, p.Z) < 1e-9
        assert lie.translation_error(est.Z, p.Z) < 1e-9
        assert est.covariance.shape == (12, 12)
    else:
        A, B = _motions(p)
        est = refine(A, B, X0, solver=solver, backend=backend)
        assert est.Z is None and est.covariance.shape == (6, 6)
    assert bool(est.converged)
    assert lie.rotation_error(est.X, p.X) < 1e-9
    assert lie.translation_error(est.X, p.X) < 1e-9


def test_closed_form_initialisation_and_unknown_noise_scale():
    """X0 = None starts from hecal.batch.solve_axzb; unknown noise estimates the variance factor."""
    p, _, _ = _problem(3, noisy=True)
    est = refine(p.A, p.B, absolute=True)
    assert bool(est.converged)
    # sigma2 = 2 cost / (6N - 12) with unit weights: a positive, finite factor.
    np.testing.assert_allclose(est.sigma2, 2 * est.cost / (6 * N - 12), rtol=1e-12)
    known = refine(p.A, p.B, est.X, est.Z, noise=hecal.NoiseModel(**NOISE))
    # the truth inside the estimate's Laplace region: delta = (log(X^-1 X_true),
    # log(Z^-1 Z_true)) (T_true = T_est exp(delta), docs/conventions.md) has
    # delta^T Sigma^-1 delta ~ chi2(12); refused above its 1 - 1e-6 quantile
    delta = np.concatenate(
        [
            np.asarray(se3.log(jnp.asarray(np.linalg.inv(known.X) @ p.X))),
            np.asarray(se3.log(jnp.asarray(np.linalg.inv(known.Z) @ p.Z))),
        ]
    )
    assert delta @ np.linalg.solve(np.asarray(known.covariance), delta) < chi2.ppf(1 - 1e-6, 12)


def test_vmap_matches_loop():
    probs = [_problem(s, noisy=True) for s in (1, 2, 3)]
    A = jnp.stack([q[0].A for q in probs])
    B = jnp.stack([q[0].B for q in probs])
    X0 = jnp.stack([q[1] for q in probs])
    Z0 = jnp.stack([q[2] for q in probs])
    noise = hecal.NoiseModel(**NOISE)
    batched = jax.vmap(lambda a, b, x, z: refine_arrays(a, b, x, z, noise))(A, B, X0, Z0)
    for i in range(3):
        one = refine_arrays(A[i], B[i], X0[i], Z0[i], noise)
        np.testing.assert_allclose(batched.X[i], one.X, atol=1e-10)
        np.testing.assert_allclose(batched.Z[i], one.Z, atol=1e-10)
        np.testing.assert_allclose(batched.covariance[i], one.covariance, rtol=1e-7, atol=1e-14)
        assert bool(batched.converged[i]) == bool(one.converged)


def test_float32():
    """The library runs in float32 (x64 off, as a float32 user has it); no float64 creeps in."""
    p, X0, Z0 = _problem(0)
    with jax.enable_x64(False):
        f = lambda x: jnp.asarray(np.asarray(x), jnp.float32)  # noqa: E731
        est = refine_arrays(f(p.A), f(p.B), f(X0), f(Z0), hecal.NoiseModel(**NOISE))
        assert est.X.dtype == jnp.float32 and est.covariance.dtype == jnp.float32
        assert bool(est.converged)
        assert lie.rotation_error(est.X, f(p.X)) < 1e-4
        assert lie.translation_error(est.X, f(p.X)) < 1e-4
        assert np.all(np.isfinite(est.covariance))


def test_not_converged_is_reported():
    p, X0, Z0 = _problem(0)
    with pytest.warns(RuntimeWarning, match="did not meet its tolerance"):
        est = refine(p.A, p.B, X0, Z0, solver="gn", max_steps=1)
    assert not bool(est.converged)


def test_derivative_wrt_measurements_matches_finite_differences():
    """d X_hat / d A_0 along a tangent direction: implicit-adjoint jvp vs central differences.

    (Gauss-Newton here only to keep the compile short: the implicit adjoint differentiates the
    optimality condition at the solution, whichever solver found it.)
    """
    p, X0, Z0 = _problem(4, noisy=True)
    noise = hecal.NoiseModel(**NOISE)
    v = jnp.array([0.3, -0.2, 0.5, 0.4, 0.1, -0.6])

    def x_of(eps):
        A = p.A.at[0].set(p.A[0] @ lie.exp(eps * v))
        est = refine_arrays(A, p.B, X0, Z0, noise, solver="gn")
        return se3.log(lie.inverse(p.X) @ est.X)

    _, d_fwd = jax.jvp(x_of, (0.0,), (1.0,))
    h = 1e-5
    d_fd = (x_of(h) - x_of(-h)) / (2 * h)
    assert float(jnp.linalg.norm(d_fwd)) > 1e-3  # the data really move the estimate
    np.testing.assert_allclose(d_fwd, d_fd, rtol=1e-4, atol=1e-8)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rot_B=np.full(N - 1, 1e-3), trans_B=1e-3), "measurements"),
        (dict(rot_A=-1e-3), ">= 0"),
        (dict(trans_B=np.nan), "NaN"),
        (dict(rot_B=2.0, trans_B=1e-3), "degrees"),
        (dict(trans_B=5.0, rot_B=1e-3), "millimetres"),
        (dict(rot_A=1e-3, rot_B=1e-3), "no translation noise"),
    ],
)
def test_bad_noise_model_refused(kwargs, match):
    p, X0, Z0 = _problem(0)
    with pytest.raises(ValueError, match=match):
        refine(p.A, p.B, X0, Z0, noise=hecal.NoiseModel(**kwargs))


def test_bad_arguments_refused():
    p, X0, Z0 = _problem(0)
    with pytest.raises(ValueError, match="solver"):
        refine(p.A, p.B, X0, Z0, solver="bfgs")
    with pytest.raises(ValueError, match="robust"):
        refine(p.A, p.B, X0, Z0, robust="tukey")
    with pytest.raises(ValueError, match="shape"):
        refine(p.A[:, :3], p.B, X0, Z0)
    with pytest.raises(TypeError, match="NoiseModel"):
        refine(p.A, p.B, X0, Z0, noise=(1e-3, 1e-3))


def _planar(noisy):
    """Motions about parallel (z) axes: X's translation along z is not observable."""
    p, X0, _ = _problem(5, noisy=noisy)
    rng = np.random.default_rng(5)
    ang = rng.uniform(0.3, 1.0, N)
    A = np.stack(
        [
            np.asarray(
                lie.make_pose(
                    lie.so3_exp(jnp.array([0, 0, a])), jnp.asarray(rng.normal(size=3) * 0.2)
                )
            )
            for a in ang
        ]
    )
    X = np.asarray(p.X)
    B = np.linalg.inv(X) @ A @ X
    if noisy:
        key = jax.random.PRNGKey(9)
        B = np.asarray(synthetic.perturb(key, jnp.asarray(B), 1e-3, 1e-3))
    return A, B, X, np.asarray(X0)


def test_planar_motion_not_confidently_wrong():
    A, B, X, X0 = _planar(noisy=False)
    with pytest.raises(ValueError):  # the closed form refuses, naming the direction
        hecal.batch.solve_axxb(A, B)
    with pytest.raises(hecal.DegenerateMotionError, match="planar motion") as err:
        refine(A, B, X0)  # refused by default, naming the direction
    assert err.value.kind == "planar" and "translation of X along n" in err.value.direction
    with pytest.warns(hecal.NotIdentifiableWarning, match="do not determine translation of X"):
        est = refine(A, B, X0, on_degenerate="warn")
    assert not bool(est.identifiable) and int(est.rank) == 5
    # The unobservable direction: translation of X along the common axis, in X's frame.
    n_body = X[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    v = np.asarray(est.null_space[:, 0])
    assert abs(abs(v[:3] @ n_body) - 1) < 1e-6
    assert np.all(np.isinf(np.diag(est.covariance)[:3][np.abs(n_body) > 1e-3]))
    # Along the observable directions it is right.
    assert lie.rotation_error(est.X, jnp.asarray(X)) < 1e-8

    A, B, X, X0 = _planar(noisy=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = refine(
            A, B, X0, noise=hecal.NoiseModel(rot_B=1e-3, trans_B=1e-3), on_degenerate="warn"
        )
    cov = np.asarray(est.covariance)
    var_axis = n_body @ cov[:3, :3] @ n_body if np.all(np.isfinite(cov[:3, :3])) else np.inf
    assert var_axis > 0.1**2  # at least 10 cm std: honest, not confident
