"""Closed-form solvers of AX = XB and AX = ZB against the known truth, and the API's conventions.

Independent reference: the exact X and Z used to generate noise-free data (``B_i = Z^-1 A_i X``),
on four kinds of motion: random full-range rotations, small rotations (3 degrees), motions of
nearly 180 degrees (and exactly 180), and an X that itself turns by 180 degrees.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _hecal import arrays
from _rigid import pose as _pose
from _rigid import rot as _rot
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import hecal
from hecal.closed_form import axxb, axzb
from robocal import lie

# Shapes are shared by all tests (and tests/hecal/test_hecal_opencv.py) so that each method compiles
# once: N = 8 absolute poses, K = 28 = N (N - 1) / 2 motions (OpenCV's "all" pairs of 8 poses),
# batches of 1 or 6 problems.
N = 8
K = N * (N - 1) // 2
TOL = 1e-9  # rad and m, noise-free


def _angles(kind, rng, n):
    if kind in ("full", "X180"):
        return rng.uniform(0, np.pi, n)
    if kind == "small":
        return np.deg2rad(rng.uniform(2.0, 3.0, n))
    if kind == "near180":
        angles = np.pi - rng.uniform(0, 1e-2, n)
        angles[:2] = np.pi  # exactly 180 degrees too
        return angles
    raise ValueError(kind)


def _truth(kind, rng):
    X = _pose(_rot(rng, rng.uniform(0, np.pi)), rng.normal(size=3) * 0.1)
    Z = _pose(_rot(rng, rng.uniform(0, np.pi)), np.array([1.5, 0.3, 0.4]))
    if kind == "X180":
        X = _pose(_rot(rng, np.pi), X[:3, 3])
    return X, Z


def _problem(kind: str, seed: int = 0, n: int = N):
    """Absolute poses ``A_i``, ``B_i = Z^-1 A_i X`` whose consecutive motions are of ``kind``."""
    rng = np.random.default_rng(seed)
    X, Z = _truth(kind, rng)
    angles = _angles(kind, rng, n)
    A = np.empty((n, 4, 4))
    A[0] = _pose(_rot(rng, 1.0), [0.7, 0.0, 0.5])
    for k in range(1, n):
        A[k] = A[k - 1] @ _pose(_rot(rng, angles[k]), rng.uniform(-0.2, 0.2, 3))
    B = np.linalg.inv(Z) @ A @ X
    return A, B, X, Z


def _motions(kind: str, seed: int = 0, k: int = K):
    """``K`` motion pairs ``A_k``, ``B_k = X^-1 A_k X``, every rotation angle of ``kind``."""
    rng = np.random.default_rng(seed)
    X, _ = _truth(kind, rng)
    A = np.stack([_pose(_rot(rng, a), rng.uniform(-0.2, 0.2, 3)) for a in _angles(kind, rng, k)])
    return A, np.linalg.inv(X) @ A @ X, X


KINDS = ("full", "small", "near180", "X180")


def _err(T, T_true):
    return float(lie.rotation_error(T, T_true)), float(lie.translation_error(T, T_true))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("method", hecal.batch.AXXB_METHODS)
def test_axxb_noise_free_recovery(method, kind):
    Am, Bm, X = _motions(kind)
    rot, tr = _err(hecal.batch.solve_axxb(Am, Bm, method), X)
    assert rot < TOL and tr < TOL, (method, kind, rot, tr)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("method", hecal.batch.AXZB_METHODS)
def test_axzb_noise_free_recovery(method, kind):
    A, B, X, Z = _problem(kind)
    Xe, Ze = hecal.batch.solve_axzb(A, B, method)
    errs = _err(Xe, X) + _err(Ze, Z)
    assert max(errs) < TOL, (method, kind, errs)


def test_plain_tsai_fails_when_x_turns_by_180_degrees():
    """Why ``tsai`` solves in a pre-rotated frame: the Gibbs vector of X is infinite at 180 deg."""
    Am, Bm, X = _motions("X180")
    assert _err(axxb.solve(Am, Bm, "tsai_plain"), X)[0] > 1e-6
    assert _err(axxb.solve(Am, Bm, "tsai"), X)[0] < TOL


@pytest.mark.parametrize("pairs", ["consecutive", "all", "star"])
def test_pair_schemes_recover_x(pairs):
    n = N if pairs == "all" else K + 1  # K motions in every scheme
    A, B, X, _ = _problem("full", seed=3, n=n)
    Am, Bm = hecal.batch.relative_motions(A, B, pairs)
    assert Am.shape == (K, 4, 4)
    assert max(_err(hecal.batch.solve_axxb(Am, Bm, "park"), X)) < TOL


@pytest.mark.parametrize("method", hecal.batch.AXXB_METHODS)
def test_pairs_formed_in_the_kernel_equal_the_stacked_motions(method):
    """``solve_axxb(poses, pairs=s)`` is ``solve_axxb(*relative_motions(poses, s))``, on noisy
    poses (where the two routes could differ), for every scheme; and on noise-free poses it
    recovers X."""
    rng = np.random.default_rng(5)
    A, B, X, _ = _batch((3,))
    noise = np.stack([_pose(_rot(rng, 2e-3), rng.normal(size=3) * 1e-3) for _ in range(3 * N)])
    Bn = B @ noise.reshape(3, N, 4, 4)
    for pairs in hecal.batch.PAIR_SCHEMES:
        stacked = hecal.batch.solve_axxb(*hecal.batch.relative_motions(A, Bn, pairs), method)
        fused = hecal.batch.solve_axxb(A, Bn, method, pairs=pairs)
        np.testing.assert_allclose(fused, stacked, atol=1e-12)
    assert max(_err(hecal.batch.solve_axxb(A[0], B[0], method, pairs="all"), X[0])) < TOL


def test_park_on_all_pairs_in_blocks_equals_one_pass(monkeypatch):
    """The blocked accumulation of Park-Martin over many pairs (zero-padded last block) is the
    single pass over the same pairs."""
    A, B, X, _ = _problem("full", seed=4, n=12)
    one = np.asarray(axxb.solve_pairs(jnp.asarray(A), jnp.asarray(B), "park", "all"))
    monkeypatch.setattr(axxb, "PAIR_BLOCK", 16)  # 66 pairs: 5 blocks, the last one padded
    axxb.solve_pairs.clear_cache()
    try:
        blocked = np.asarray(axxb.solve_pairs(jnp.asarray(A), jnp.asarray(B), "park", "all"))
    finally:
        axxb.solve_pairs.clear_cache()
    np.testing.assert_allclose(blocked, one, atol=1e-13)
    assert max(_err(blocked, X)) < TOL


@pytest.mark.parametrize("kind", KINDS)
def test_park_pair_pass_equals_the_stacked_motions_near_0_and_pi(kind):
    """Park-Martin's pass over all pairs (quaternion products per pair, signs by per-pose keys,
    the translation from sums over the poses) is ``solve`` on the stacked motions, on noisy
    poses whose motions turn by 2-3 degrees, by nearly or exactly 180 degrees, or at random.
    Tolerance: the translation's normal matrix, summed over the poses, cancels to a relative
    error of ``eps K / sum theta^2`` (1e-14 for the small motions here), far under 1e-12."""
    rng = np.random.default_rng(6)
    A, B, _, _ = _problem(kind, seed=7, n=12)
    noise = np.stack([_pose(_rot(rng, 1e-3), rng.normal(size=3) * 1e-3) for _ in range(12)])
    B = B @ noise
    fused = np.asarray(axxb.solve_pairs(jnp.asarray(A), jnp.asarray(B), "park", "all"))
    Am, Bm = hecal.batch.relative_motions(A, B, "all")
    stacked = np.asarray(axxb.solve(jnp.asarray(Am), jnp.asarray(Bm), "park"))
    np.testing.assert_allclose(fused, stacked, rtol=0, atol=1e-12)


def _refused(A, B):
    """The exception the numpy checks raise on these poses (star motions), or None."""
    try:
        lie.check_pose_pairs(A, B, min_count=3)
        hecal.checks.diagnostics.check_observability(*hecal.batch.relative_motions(A, B, "star"))
    except ValueError as e:
        return e
    return None


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    defect=st.sampled_from(
        ["none", "planar", "translation", "tiny", "nan", "skew", "reflection", "bottom", "noise"]
    ),
    noise=st.sampled_from([0.0, 1e-4, 1e-2]),
)
def test_suspect_screen_flags_everything_the_checks_refuse(seed, defect, noise):
    """The solver's fused screen (``hecal.checks.diagnostics.suspect_poses``) is conservative: on
    every input the numpy checks refuse, it flags; and ``solve_axxb(..., pairs=...)`` then raises
    what those checks raise."""
    rng = np.random.default_rng(seed)
    A, B, X, Z = _problem("full", seed=seed)
    if defect in ("planar", "translation", "tiny"):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        for k in range(N):
            R = Rotation.from_rotvec(rng.uniform(0.2, 2.0) * n).as_matrix()
            R = np.eye(3) if defect == "translation" else R
            R = (
                Rotation.from_rotvec(rng.normal(size=3) * 1e-9).as_matrix()
                if defect == "tiny"
                else R
            )
            A[k] = _pose(R, rng.normal(size=3))
        B = np.linalg.inv(Z) @ A @ X
    if noise:
        B = B @ np.stack([_pose(_rot(rng, noise), rng.normal(size=3) * noise) for _ in range(N)])
    k = int(rng.integers(N))
    if defect == "nan":
        B[k, 0, 3] = np.nan
    elif defect == "skew":
        A[k, :3, :3] *= 1.01
    elif defect == "reflection":
        A[k, :3, :3] = -A[k, :3, :3]
    elif defect == "bottom":
        B[k, 3, 0] = 0.1
    elif defect == "noise":  # one gross outlier
        B[k] = B[k] @ _pose(_rot(rng, 2.0), [0.3, 0.0, 0.0])
    expected = _refused(A, B)
    if expected is not None:
        assert bool(hecal.checks.diagnostics.suspect_poses(jnp.asarray(A), jnp.asarray(B)))
        with pytest.raises(type(expected)) as got:
            hecal.batch.solve_axxb(A, B, "park", pairs="all")
        assert (
            str(got.value).split(":")[0].split(" (")[0]
            == str(expected).split(":")[0].split(" (")[0]
        )
    else:
        assert np.isfinite(hecal.batch.solve_axxb(A, B, "park", pairs="all")).all()


def test_a_refused_problem_of_a_batch_is_named():
    A, B, X, Z = _batch((6,))
    n = np.array([0.0, 0.6, 0.8])
    A[4] = np.stack(
        [_pose(Rotation.from_rotvec(a * n).as_matrix(), [a, 0, 1]) for a in range(1, N + 1)]
    )
    B[4] = np.linalg.inv(Z[4]) @ A[4] @ X[4]
    with pytest.raises(hecal.DegenerateMotionError, match=r"planar motion \(problem \(4,\)"):
        hecal.calibrate_hand_eye(A, np.linalg.inv(B), method="park")


def _batch(shape, kind="full"):
    probs = [_problem(kind, seed=s + 10) for s in range(int(np.prod(shape, dtype=int)))]
    A, B, X, Z = (np.stack(p).reshape(shape + p[0].shape) for p in zip(*probs, strict=True))
    return A, B, X, Z


@pytest.mark.parametrize("method", hecal.batch.AXXB_METHODS)
def test_axxb_batch_equals_loop(method):
    A, B, X, _ = _batch((2, 3))
    Am, Bm = hecal.batch.relative_motions(A, B, "all")
    Xb = np.asarray(hecal.batch.solve_axxb(Am, Bm, method))
    assert Xb.shape == (2, 3, 4, 4)
    for i in range(2):
        for j in range(3):
            Xl = hecal.batch.solve_axxb(Am[i, j], Bm[i, j], method)
            np.testing.assert_allclose(Xb[i, j], Xl, atol=1e-12)
    assert np.max(lie.rotation_error(Xb, X)) < TOL


@pytest.mark.parametrize("method", hecal.batch.AXZB_METHODS)
def test_axzb_batch_equals_loop(method):
    A, B, X, Z = _batch((2, 3))
    Xb, Zb = hecal.batch.solve_axzb(A, B, method)
    assert Xb.shape == Zb.shape == (2, 3, 4, 4)
    for i in range(2):
        for j in range(3):
            Xl, Zl = hecal.batch.solve_axzb(A[i, j], B[i, j], method)
            np.testing.assert_allclose(Xb[i, j], Xl, atol=1e-12)
            np.testing.assert_allclose(Zb[i, j], Zl, atol=1e-12)
    assert np.max(lie.translation_error(Zb, Z)) < TOL


def test_cores_compose_under_jit_and_vmap():
    """The unchecked cores inside a user's own jit(vmap(...)), pair building included."""
    A, B, X, Z = _batch((3,))

    @jax.jit
    def f(A, B):
        def one(a, b):
            am, bm = hecal.batch.relative_motions(a, b)
            return axxb.solve(am, bm, "park"), axzb.solve(a, b, "shah")

        return jax.vmap(one)(A, B)

    Xe, (X2, Z2) = f(jnp.asarray(A), jnp.asarray(B))
    assert np.max(lie.rotation_error(Xe, X)) < TOL
    assert np.max(lie.translation_error(X2, X)) < TOL
    assert np.max(lie.translation_error(Z2, Z)) < TOL


@pytest.mark.parametrize("method", hecal.batch.AXXB_METHODS + hecal.batch.AXZB_METHODS)
def test_float32_gives_a_sensible_answer(method):
    A, B, X, Z = (np.asarray(T, np.float32) for T in _problem("full", seed=7))
    if method in hecal.batch.AXXB_METHODS:
        Xe = hecal.batch.solve_axxb(*hecal.batch.relative_motions(A, B, "all"), method)
    else:
        Xe, Ze = hecal.batch.solve_axzb(A, B, method)
        assert Ze.dtype == jnp.float32
        assert float(lie.translation_error(Ze, Z)) < 1e-4
    assert Xe.dtype == jnp.float32
    # float32 rounding of poses ~1e-7 amplified by the conditioning: ~1e-6 in practice
    assert float(lie.rotation_error(Xe, X)) < 1e-4
    assert float(lie.translation_error(Xe, X)) < 1e-4


def test_unknown_method_lists_the_valid_ones():
    A, B, _, _ = _problem("full")
    Am, Bm = hecal.batch.relative_motions(A, B)
    with pytest.raises(ValueError, match="park"):
        hecal.batch.solve_axxb(Am, Bm, "parkk")
    with pytest.raises(ValueError, match="shah"):
        hecal.batch.solve_axzb(A, B, "tsai")
    with pytest.raises(ValueError, match="eye_to_hand"):
        hecal.calibrate_hand_eye(A, B, setup="eye_on_hand")
    with pytest.raises(ValueError, match="consecutive"):
        hecal.batch.relative_motions(A, B, pairs="every")


def test_bad_input_is_refused_at_the_boundary():
    A, B, _, _ = _problem("full")
    Am, Bm = hecal.batch.relative_motions(A, B)
    Am, Bm = np.asarray(Am), np.asarray(Bm)
    bad = Am.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        hecal.batch.solve_axxb(bad, Bm)
    with pytest.raises(ValueError, match="shape"):
        hecal.batch.solve_axxb(Am, Bm[:-1])
    bad = Am.copy()
    bad[1, :3, :3] *= 1.01
    with pytest.raises(ValueError, match="orthonormal"):
        hecal.batch.solve_axxb(bad, Bm)
    with pytest.raises(ValueError, match="at least 3"):
        hecal.batch.solve_axzb(A[:2], B[:2])
    # planar motion: every rotation about the z axis of the hand
    rng = np.random.default_rng(1)
    X = _pose(_rot(rng, 1.0), [0.1, 0.0, 0.2])
    P = np.stack(
        [
            _pose(np.asarray(lie.so3_exp(jnp.array([0.0, 0.0, a]))), rng.normal(size=3))
            for a in rng.uniform(0.2, 1.0, 6)
        ]
    )
    with pytest.raises(ValueError, match="planar"):
        hecal.batch.solve_axxb(P, np.linalg.inv(X) @ P @ X)
    with pytest.raises(ValueError, match="planar"):
        hecal.batch.solve_axzb(P, np.linalg.inv(X) @ P @ X)  # Z = X here; any Z will do


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_calibrate_hand_eye_returns_opencvs_transform_noise_free(setup):
    A, B, X, Z = _problem("full", seed=5)  # A = T_base_gripper
    if setup == "eye_in_hand":  # camera on the gripper: X = T_gripper_cam, Z = T_base_target
        T_cam_target = np.linalg.inv(B)
        expected = X
    else:  # camera fixed: X = T_gripper_target, Z = T_base_cam
        T_cam_target = B
        expected = Z
    T = hecal.calibrate_hand_eye(A, T_cam_target, setup=setup, method="park")
    assert max(_err(T, expected)) < TOL


# --- property tests of the conventions --------------------------------------------------------

_seeds = st.integers(0, 2**31 - 1)


def _random_poses(seed, n):
    rng = np.random.default_rng(seed)
    return np.stack([_pose(_rot(rng, rng.uniform(0, np.pi)), rng.normal(size=3)) for _ in range(n)])


@settings(max_examples=15, deadline=None)
@given(seed=_seeds)
def test_builders_satisfy_ax_eq_zb(seed):
    """Each builder's (A, B) satisfies A_i X = Z B_i with the X and Z its docstring names."""
    T_base_gripper, (T_gripper_cam, T_base_target) = (
        _random_poses(seed, 4),
        _random_poses(seed + 1, 2),
    )
    inv = np.linalg.inv
    # eye in hand: the camera rides on the gripper and sees a fixed target
    T_cam_target = inv(T_gripper_cam) @ inv(T_base_gripper) @ T_base_target
    A, B = arrays(hecal.eye_in_hand(T_base_gripper, T_cam_target))
    np.testing.assert_allclose(A @ T_gripper_cam, T_base_target @ B, atol=1e-9)
    # eye to hand (the seed's rig): fixed camera T_base_cam, target T_gripper_target on the hand
    T_base_cam, T_gripper_target = T_base_target, T_gripper_cam
    T_cam_target = inv(T_base_cam) @ T_base_gripper @ T_gripper_target
    A, B = arrays(hecal.eye_to_hand(T_base_gripper, T_cam_target))
    np.testing.assert_allclose(A @ T_gripper_target, T_base_cam @ B, atol=1e-9)
    # robot-world (OpenCV): X = T_world_base, Z = T_cam_gripper
    T_world_base, T_cam_gripper = inv(T_base_target), inv(T_gripper_cam)
    T_cam_world = T_cam_gripper @ inv(T_base_gripper) @ inv(T_world_base)
    A, B = arrays(hecal.robot_world(T_base_gripper, T_cam_world))
    np.testing.assert_allclose(A @ T_world_base, T_cam_gripper @ B, atol=1e-9)


@settings(max_examples=12, deadline=None)
@given(
    seed=_seeds,
    pairs=st.sampled_from(["consecutive", "all", "star"]),
    batch=st.sampled_from([(), (2,), (1, 2)]),
)
def test_relative_motions_satisfy_ax_eq_xb(seed, pairs, batch):
    n = 5
    P = _random_poses(seed, int(np.prod(batch, dtype=int)) * n + 2)
    A = P[:-2].reshape(batch + (n, 4, 4))
    X, Z = P[-2], P[-1]
    B = np.linalg.inv(Z) @ A @ X
    Am, Bm = hecal.batch.relative_motions(A, B, pairs)
    k = {"consecutive": n - 1, "star": n - 1, "all": n * (n - 1) // 2}[pairs]
    assert Am.shape == Bm.shape == batch + (k, 4, 4)
    np.testing.assert_allclose(Am @ X, X @ Bm, atol=1e-9)
    # A_ij = A_i^-1 A_j: the first motion of every scheme starts at pose 0
    np.testing.assert_allclose(
        Am[..., 0, :, :], np.linalg.inv(A[..., 0, :, :]) @ A[..., 1, :, :], atol=1e-12
    )


@settings(max_examples=6, deadline=None)
@given(seed=_seeds, batch=st.sampled_from([(), (1,), (6,), (2, 3), (3, 2), (1, 6), (1, 1)]))
def test_solvers_keep_batch_shapes(seed, batch):
    # batches of 1 or 6 problems only: the compiled kernels of the other tests are reused
    size = int(np.prod(batch, dtype=int))
    probs = [_problem("full", seed=seed % 1000 + s) for s in range(size)]
    A, B, X, Z = (np.stack(p).reshape(batch + p[0].shape) for p in zip(*probs, strict=True))
    Am, Bm = hecal.batch.relative_motions(A, B, "all")
    Xe = hecal.batch.solve_axxb(Am, Bm, "park")
    assert Xe.shape == batch + (4, 4)
    Xs, Zs = hecal.batch.solve_axzb(A, B, "shah")
    assert Xs.shape == Zs.shape == batch + (4, 4)
    assert np.max(lie.rotation_error(Xe, X)) < 1e-8
    assert np.max(lie.translation_error(Zs, Z)) < 1e-8


def test_chunked_batches_equal_one_vmap(monkeypatch):
    """Large batches run as sequential chunks (lax.map); same answers as a single vmap."""
    from hecal.closed_form import solvers as solve_module

    A, B, X, _ = _batch((8,))
    Am, Bm = (jnp.asarray(T) for T in hecal.batch.relative_motions(A, B, "all"))

    def park(a, b, i):
        return axxb.solve(a, b, "park")

    plain = solve_module.batched_over_problems(park, Am, Bm, 0)
    monkeypatch.setattr(solve_module, "CHUNK", 4)
    chunked = solve_module.batched_over_problems(park, Am, Bm, 0)
    np.testing.assert_allclose(chunked, plain, atol=1e-13)
    assert np.max(lie.rotation_error(chunked, X)) < TOL
