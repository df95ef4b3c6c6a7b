"""hecal.batch.refine_fast: the same ML optimum as Levenberg-Marquardt, batched, honest about
failure."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hecal
from hecal.data import synthetic
from hecal.ml import losses
from hecal.ml.refine import refine_arrays, refine_fast
from robocal import lie, se3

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
        X0, Z0 = hecal.closed_form.axzb.solve(p.A, B, "shah")  # the unchecked core: outliers pass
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
    Ar, Br = hecal.batch.relative_motions(A, B, "consecutive")
    X0 = jax.vmap(lambda a, b: hecal.closed_form.axxb.solve(a, b, "park"))(Ar, Br)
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
        lambda a, b, x, z: 0.5 * jnp.sum(hecal.ml.losses.whitened_residuals(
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


@functools.cache
def _base_problem(n):
    sample = jax.jit(synthetic.sample_problem, static_argnums=1)  # eager: several seconds
    return sample(jax.random.PRNGKey(7), n, rot_range=0.8, **NOISE)


def _perturbed_problem(rot_scale, n=9):
    """Noisy data at an (X, Z) rotated off the truth by ``rot_scale`` rad, one gross outlier
    near pi: residual angles around the closed form's series thresholds and near pi."""
    p = _base_problem(n)
    dx = jnp.array([0.01, -0.02, 0.005, rot_scale, -0.5 * rot_scale, 0.3 * rot_scale])
    B = p.B.at[2].set(p.B[2] @ se3.exp(jnp.array([0.0, 0.0, 0.0, 0.0, 0.1, 3.1])))
    return p, losses.retract(p.X, dx), losses.retract(p.Z, -0.7 * dx), B


_nll_value_and_grad = jax.jit(jax.value_and_grad(losses.negative_log_likelihood))
_cost_and_gradient = jax.jit(losses.absolute_cost_and_gradient)


def test_closed_form_gradient_matches_reverse_mode():
    # squared residual angles straddle the series switches (1e-3 for d, 0.1 for d'); one test,
    # not a parametrisation, so that one worker compiles the references
    rng = np.random.default_rng(1)
    M = rng.normal(size=(9, 6, 6))
    noises = [
        hecal.NoiseModel(**NOISE),
        hecal.NoiseModel(rot_A=rng.uniform(1e-4, 1e-3, 9), trans_A=1e-3, rot_B=2e-3, trans_B=5e-3),
        hecal.NoiseModel(),
        hecal.NoiseModel(
            cov_A=M @ M.transpose(0, 2, 1) * 1e-6 + 1e-7 * np.eye(6), cov_B=1e-6 * np.eye(6)
        ),
    ]
    for rot_scale in (1e-4, 0.025, 0.03, 0.25, 0.35):
        p, X, Z, B = _perturbed_problem(rot_scale)
        for noise in noises:
            f_ad, g_ad = _nll_value_and_grad(jnp.zeros(12), X, Z, p.A, B, noise)
            f, g = _cost_and_gradient(X, Z, p.A, B, noise)
            assert abs(float(f - f_ad)) <= 1e-12 * float(f_ad)
            assert float(jnp.max(jnp.abs(g - g_ad))) <= 1e-11 * float(jnp.max(jnp.abs(g_ad)))


def test_closed_form_gradient_matches_finite_differences():
    p, X, Z, B = _perturbed_problem(0.05)
    noise = hecal.NoiseModel(**NOISE)
    _, g = _cost_and_gradient(X, Z, p.A, B, noise)
    h = 1e-6
    nll = jax.jit(losses.negative_log_likelihood)
    fd = [
        (nll(h * e, X, Z, p.A, B, noise)
         - nll(-h * e, X, Z, p.A, B, noise)) / (2 * h)
        for e in jnp.eye(12)
    ]  # fmt: skip
    np.testing.assert_allclose(
        np.asarray(g), np.asarray(fd), rtol=1e-5, atol=1e-6 * float(jnp.max(jnp.abs(g)))
    )


@pytest.mark.parametrize("absolute", [True, False])
def test_first_order_information_is_jacobian_gram(absolute):
    p, X, _, B = _perturbed_problem(0.05)
    M = np.random.default_rng(2).normal(size=(9, 6, 6))
    for noise in (
        hecal.NoiseModel(**NOISE),
        hecal.NoiseModel(cov_A=M @ M.transpose(0, 2, 1) * 1e-6, cov_B=1e-6 * np.eye(6)),
    ):
        J = losses.first_order_jacobian(B, absolute)
        W = jnp.linalg.inv(losses.residual_covariances(X, noise, 9))
        H = jnp.einsum("kia,kij,kjb->ab", J, W, J)
        H1 = losses.first_order_information(X, B, noise, absolute)
        assert float(jnp.max(jnp.abs(H1 - H))) <= 1e-12 * float(jnp.max(jnp.abs(H)))


def test_sweep_refinement_of_a_member_does_not_depend_on_its_chunk():
    """hecal.ml.refine.refine_batch (the sweep's solver): a clean trial, one with gross outliers
    (needs the Gauss-Newton fallback) and a planar one (unidentifiable: it does not send its chunk
    to the fallback and is reported so) give the same answers together as each alone."""
    from hecal.ml.refine import refine_batch

    def _refine_chunk(A, B, X0, Z0, nz):
        e = refine_batch(A, B, X0, Z0, nz)
        return e.X, e.Z, e.converged & e.identifiable

    A, B, X0, Z0, probs = _batch(n=20, outliers=0.2, seed0=100)
    Ac, Bc, Xc, Zc, _ = _batch(n=20)
    n = 20
    angles = jnp.linspace(-0.5, 0.5, n)
    Ap = jax.vmap(lambda a: lie.exp(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, a])))(angles)
    Ap = Ap.at[:, :3, 3].set(jax.random.normal(jax.random.PRNGKey(4), (n, 3)) * 0.1)
    Bp = lie.inverse(probs[0].Z) @ Ap @ probs[0].X
    fo = _fast()(A, B, X0, Z0, hecal.NoiseModel(**NOISE))
    k = int(np.argmin(np.asarray(fo.converged)))  # a member the first-order model fails
    assert not bool(fo.converged[k])
    trio = [
        (Ac[0], Bc[0], Xc[0], Zc[0]),
        (A[k], B[k], X0[k], Z0[k]),
        (Ap, Bp, probs[0].X, probs[0].Z),
    ]
    stack = lambda xs: jnp.stack(xs)[:, None] if xs[0].ndim == 2 else jnp.stack(xs)  # noqa: E731
    nz = jax.vmap(lambda _: hecal.NoiseModel(**NOISE))(jnp.arange(3))
    fn = jax.jit(_refine_chunk)
    Xt, Zt, okt = fn(*(stack([m[i] for m in trio]) for i in range(4)), nz)
    assert [bool(o) for o in okt[:, 0]] == [True, True, False]
    for i, m in enumerate(trio):  # a chunk holding only this member (same shape: one compile)
        Xi, Zi, oki = fn(*(stack([x] * 3) for x in m), nz)
        assert bool(oki[0, 0]) == bool(okt[i, 0])
        np.testing.assert_allclose(np.asarray(Xi[0]), np.asarray(Xt[i]), atol=1e-12)
        np.testing.assert_allclose(np.asarray(Zi[0]), np.asarray(Zt[i]), atol=1e-12)
