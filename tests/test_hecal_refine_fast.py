"""hecal.refine_fast: the same ML optimum as Levenberg-Marquardt, batched, honest about failure."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hecal
from hecal import lie, losses, synthetic
from hecal.refine import refine_arrays, refine_fast

NOISE = dict(rot_A=1e-3, trans_A=1e-3, rot_B=2e-3, trans_B=5e-3)
SEEDS = np.arange(6)


def _batch(n=12, rot_range=0.6, outliers=0.0, seed0=0):
    """Noisy problems with closed-form starts (Shah), stacked over SEEDS."""
    out = []
    for s in SEEDS:
        key = jax.random.PRNGKey(int(s) + seed0)
        p = synthetic.sample_problem(key, n, rot_range=rot_range, **NOISE)
        B = p.B
        if outliers:
            ko, kb = jax.random.split(jax.random.fold_in(key, 3))
            mask = jax.random.uniform(ko, (n,)) < outliers
            gross = B @ synthetic.random_pose(kb, jnp.pi, 0.1, shape=(n,))
            B = jnp.where(mask[:, None, None], gross, B)
        X0, Z0 = hecal.axzb.solve(p.A, B, "shah")  # the unchecked core: outliers pass
        out.append((p.A, B, X0, Z0, p))
    A, B, X0, Z0 = (jnp.stack([o[i] for o in out]) for i in range(4))
    return A, B, X0, Z0, [o[4] for o in out]


def _lm(A, B, X0, Z0, noise):
    e = jax.jit(jax.vmap(refine_arrays, in_axes=(0, 0, 0, 0, None)))(A, B, X0, Z0, noise)
    return e.X, e.Z, e.converged, e.cost


@functools.cache
def _fast(hessian="first_order", max_steps=12):
    fn = functools.partial(refine_fast, hessian=hessian, max_steps=max_steps)
    return jax.jit(jax.vmap(fn, in_axes=(0, 0, 0, 0, None)))


def _close(T1, T2, tol):
    assert float(jnp.max(lie.rotation_error(T1, T2))) < tol
    assert float(jnp.max(lie.translation_error(T1, T2))) < tol


@pytest.mark.parametrize(
    "noise",
    [
        hecal.NoiseModel(**NOISE),  # one covariance for all: the shared whitening
        hecal.NoiseModel(
            rot_A=np.full(12, 1e-3), trans_A=np.linspace(5e-4, 2e-3, 12), rot_B=2e-3, trans_B=5e-3
        ),  # per-measurement covariances
        hecal.NoiseModel(),  # unknown noise: unit weights
    ],
    ids=["shared", "per_measurement", "unknown"],
)
def test_same_optimum_as_levenberg_marquardt(noise):
    A, B, X0, Z0, _ = _batch()
    X, Z, ok, cost = _lm(A, B, X0, Z0, noise)
    assert bool(jnp.all(ok))
    # the Gauss-Newton Hessian once (shared noise; it also runs in the outlier test)
    hessians = ("first_order", "gauss_newton") if losses.is_shared(noise) else ("first_order",)
    for hessian in hessians:
        est = _fast(hessian)(A, B, X0, Z0, noise)
        assert bool(jnp.all(est.converged)) and bool(jnp.all(est.identifiable))
        # stopping at a predicted decrease of 1e-12 f leaves ~1e-8 rad / m to go
        _close(est.X, X, 5e-8)
        _close(est.Z, Z, 5e-8)
        np.testing.assert_allclose(est.cost, cost, rtol=1e-9)
    assert int(jnp.max(_fast()(A, B, X0, Z0, noise).num_steps)) <= 8


def test_motion_pairs_same_optimum_as_levenberg_marquardt():
    """A X = X B on consecutive motions (Z0 None): the 6-parameter chord iteration."""
    A, B, X0, _, _ = _batch()
    Ar, Br = hecal.relative_motions(A, B, "consecutive")
    X0 = jax.vmap(lambda a, b: hecal.axxb.solve(a, b, "park"))(Ar, Br)
    noise = hecal.NoiseModel(**NOISE)
    ref = jax.jit(jax.vmap(lambda a, b, x: refine_arrays(a, b, x, None, noise).X))(Ar, Br, X0)
    est = jax.jit(jax.vmap(lambda a, b, x: refine_fast(a, b, x, None, noise)))(Ar, Br, X0)
    assert est.Z is None and bool(jnp.all(est.converged))
    _close(est.X, ref, 5e-8)


def test_gross_outliers_gauss_newton_hessian_converges_to_the_lm_optimum():
    """20 % gross outliers: the first-order model is poor there and its answer is flagged
    (converged=False, or converged at the LM optimum); the Gauss-Newton Hessian converges."""
    A, B, X0, Z0, _ = _batch(n=20, outliers=0.2, seed0=100)
    noise = hecal.NoiseModel(**NOISE)
    X, Z, ok, cost = _lm(A, B, X0, Z0, noise)
    gn = _fast("gauss_newton", 60)(A, B, X0, Z0, noise)
    assert bool(jnp.all(gn.converged))
    both = np.asarray(ok)
    assert both.sum() >= 4
    # The same local optimum where both converged; never a worse one.
    np.testing.assert_allclose(np.asarray(gn.cost)[both], np.asarray(cost)[both], rtol=1e-8)
    fo = _fast()(A, B, X0, Z0, noise)
    fine = np.asarray(fo.converged)
    np.testing.assert_allclose(np.asarray(fo.cost)[fine], np.asarray(gn.cost)[fine], rtol=1e-8)
    # The cost never increases along the iteration (Armijo), converged or not.
    start = jax.vmap(
        lambda a, b, x, z: 0.5 * jnp.sum(hecal.losses.whitened_residuals(
            jnp.zeros(12), x, z, a, b, noise) ** 2)
    )(A, B, X0, Z0)  # fmt: skip
    assert bool(jnp.all(fo.cost <= start))


def test_planar_motion_is_not_reported_converged():
    """All rotations about one axis: Z's rotation about it is unobservable."""
    key = jax.random.PRNGKey(4)
    n = 10
    p = synthetic.sample_problem(key, n, rot_range=0.6, **NOISE)
    angles = jnp.linspace(-0.5, 0.5, n)
    Rz = jax.vmap(lambda a: lie.exp(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, a])))(angles)
    A = Rz.at[:, :3, 3].set(jax.random.normal(key, (n, 3)) * 0.1)
    B = lie.inverse(p.Z) @ A @ p.X
    est = jax.jit(refine_fast)(A, B, p.X, p.Z, hecal.NoiseModel(**NOISE))
    assert not bool(est.identifiable)
    assert not bool(est.converged)


def test_float32():
    A, B, X0, Z0, probs = _batch()
    noise = hecal.NoiseModel(**{k: np.float32(v) for k, v in NOISE.items()})
    f32 = lambda x: x.astype(jnp.float32)  # noqa: E731
    est = jax.jit(jax.vmap(refine_fast, in_axes=(0, 0, 0, 0, None)))(
        f32(A), f32(B), f32(X0), f32(Z0), noise
    )
    assert est.X.dtype == jnp.float32
    assert bool(jnp.all(est.converged))
    X64, _, _, _ = _lm(A, B, X0, Z0, hecal.NoiseModel(**NOISE))
    _close(est.X.astype(jnp.float64), X64, 1e-4)
