"""hecal.Problem and hecal.calibrate: noise carried through the setups, the convention guard,
one policy for degenerate motions in every entry point, one result type."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _rigid import pose, rot
from scipy.linalg import expm

import hecal
from hecal.cli.commands import EXIT_DEGENERATE, EXIT_INCONSISTENT, main
from hecal.data import synthetic
from hecal.data.io import write_pose_csv
from hecal.ml.refine import refine_arrays, refine_batch
from robocal import lie

N = 12
NOISE = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)


def _ad(T):
    """SE(3) adjoint in (translation, rotation) order, written out in numpy."""
    R, t = T[:3, :3], T[:3, 3]
    th = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[:3, 3:] = th @ R
    return Ad


def _hat6(xi):
    rho, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    M[:3, 3] = rho
    return M


def _rig(seed=0, n=N, noisy=True):
    kw = NOISE if noisy else {}
    p = synthetic.sample_problem(jax.random.PRNGKey(seed), n, rot_range=np.deg2rad(30), **kw)
    return p, np.asarray(p.A), np.asarray(p.B)


def _planar(seed=0, n=N):
    """Every gripper pose turns about the base z axis: t_X along the hand's z is unobservable."""
    rng = np.random.default_rng(seed)
    X = pose(rot(rng, 0.7), rng.normal(size=3) * 0.1)
    Z = pose(rot(rng, 1.1), [1.5, 0.3, 0.4])
    Tbg = np.stack(
        [pose(rot(rng, a, [0, 0, 1]), [*rng.uniform(-0.3, 0.3, 2), 0.4]) for a in
         rng.uniform(-1.5, 1.5, n)]
    )  # fmt: skip
    return Tbg, np.linalg.inv(Z) @ Tbg @ X  # eye to hand: T_cam_target = Z^-1 T_base_gripper X


# --- the noise is carried exactly through each setup's inversions ----------------------------


def test_inversion_maps_the_right_perturbation_by_the_adjoint():
    """(T exp(xi))^-1 = T^-1 exp(-Ad_T xi), checked with scipy's expm, so the propagated
    covariance of B = T_cam_target^-1 is Ad_T Sigma Ad_T^T (numpy adjoint, not ours)."""
    rng = np.random.default_rng(0)
    T = pose(rot(rng, 2.0), rng.normal(size=3))
    xi = 1e-2 * rng.normal(size=6)
    lhs = np.linalg.inv(T @ expm(_hat6(xi)))
    np.testing.assert_allclose(lhs, np.linalg.inv(T) @ expm(_hat6(-_ad(T) @ xi)), atol=1e-12)

    p, Tbg, Tct = _rig(1)
    stated = hecal.NoiseModel(**NOISE)
    prob = hecal.eye_in_hand(Tbg, Tct, noise=stated)
    S = np.diag([NOISE["trans_B"] ** 2] * 3 + [NOISE["rot_B"] ** 2] * 3)
    want = np.stack([_ad(T) @ S @ _ad(T).T for T in Tct])
    np.testing.assert_allclose(prob.noise.cov_B, want, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(prob.B, np.linalg.inv(Tct), atol=1e-12)
    assert prob.noise.cov_A is None and float(prob.noise.rot_A) == NOISE["rot_A"]
    assert prob.stated_noise is stated and prob.frames == ("T_gripper_cam", "T_base_target")
    # robot-world: A is the sensor (its noise moves to the A part), B the inverted robot pose
    rw = hecal.robot_world(Tbg, Tct, noise=stated)
    np.testing.assert_allclose(rw.B, np.linalg.inv(Tbg), atol=1e-12)
    assert float(rw.noise.rot_A) == NOISE["rot_B"]
    SA = np.diag([NOISE["trans_A"] ** 2] * 3 + [NOISE["rot_A"] ** 2] * 3)
    want = np.stack([_ad(T) @ SA @ _ad(T).T for T in Tbg])
    np.testing.assert_allclose(rw.noise.cov_B, want, rtol=1e-10, atol=1e-18)
    # eye to hand takes no inverse: the stated scalars are used as they are (shared whitening)
    e2h = hecal.eye_to_hand(Tbg, Tct, noise=stated)
    assert e2h.noise is stated


def test_noise_in_the_reference_frame_becomes_the_right_perturbation():
    """Depth noise along the camera's optical axis: exp(eta) T = T exp(Ad_{T^-1} eta)."""
    rng = np.random.default_rng(2)
    T = pose(rot(rng, 1.0), rng.normal(size=3))
    eta = 1e-2 * rng.normal(size=6)
    Ti = np.linalg.inv(T)
    np.testing.assert_allclose(expm(_hat6(eta)) @ T, T @ expm(_hat6(_ad(Ti) @ eta)), atol=1e-12)
    _, Tbg, Tct = _rig(2)
    nm = hecal.NoiseModel.per_axis(
        trans_A=1e-4, rot_A=1e-4, trans_B=(1e-3, 1e-3, 3e-3), rot_B=2e-3, frame_B="reference"
    )
    prob = hecal.eye_to_hand(Tbg, Tct, noise=nm)
    S = np.diag(np.array([1e-3, 1e-3, 3e-3, 2e-3, 2e-3, 2e-3]) ** 2)
    want = np.stack([_ad(np.linalg.inv(T)) @ S @ _ad(np.linalg.inv(T)).T for T in Tct])
    np.testing.assert_allclose(prob.noise.cov_B, want, rtol=1e-10, atol=1e-18)
    with pytest.raises(ValueError, match="reference"):
        nm.covariances(N)  # the estimators never see a reference-frame model unconverted
    with pytest.raises(ValueError, match="frame_B"):
        hecal.NoiseModel(frame_B="camera")


def test_eye_in_hand_with_noise_on_the_camera_poses_is_the_exact_ml_problem():
    """What a user states (noise on T_cam_target) gives the estimate of the hand-built exact
    problem (per-pose covariances of the inverted poses), not the isotropic approximation."""
    p, Tbg, Tct_e2h = _rig(3)
    Tct = np.linalg.inv(Tct_e2h)  # the same geometry read as eye in hand: B = T_cam_target^-1
    stated = hecal.NoiseModel(**NOISE)
    est = hecal.calibrate(hecal.eye_in_hand(Tbg, Tct, noise=stated))
    S = np.diag([NOISE["trans_B"] ** 2] * 3 + [NOISE["rot_B"] ** 2] * 3)
    covB = np.stack([_ad(T) @ S @ _ad(T).T for T in Tct])
    exact = hecal.NoiseModel(rot_A=NOISE["rot_A"], trans_A=NOISE["trans_A"], cov_B=covB)
    ref = refine_arrays(jnp.asarray(Tbg), jnp.asarray(Tct_e2h), est.X, est.Z, exact)
    np.testing.assert_allclose(est.X, ref.X, atol=1e-9)
    np.testing.assert_allclose(est.covariance, ref.covariance, rtol=1e-6, atol=1e-16)
    assert bool(est.converged) and bool(est.identifiable)


# --- the convention guard ---------------------------------------------------------------------


def test_opencv_style_eye_to_hand_input_is_refused_and_named():
    p, Tbg, Tct = _rig(4)
    noise = hecal.NoiseModel(**NOISE)
    est = hecal.calibrate(hecal.eye_to_hand(Tbg, Tct, noise=noise))  # the right reading passes
    assert float(lie.rotation_error(est.X, p.X)) < 1e-2
    # OpenCV's calibrateHandEye wants T_gripper_base in the robot slot for eye to hand
    with pytest.raises(hecal.InconsistentDataError, match="T_gripper_base") as err:
        hecal.calibrate(hecal.eye_to_hand(np.linalg.inv(Tbg), Tct, noise=noise))
    assert err.value.reading in ("robot poses inverted", "sensor poses inverted")
    # the same without a noise model (unit weights)
    with pytest.raises(hecal.InconsistentDataError, match="inverse"):
        hecal.calibrate(hecal.eye_to_hand(np.linalg.inv(Tbg), Tct))
    # the other setup: eye-to-hand data passed as eye in hand
    with pytest.raises(hecal.InconsistentDataError, match="eye_to_hand"):
        hecal.calibrate(hecal.eye_in_hand(Tbg, Tct, noise=noise))
    table = hecal.diagnose(np.linalg.inv(Tbg), Tct, noise=noise)
    assert table.inverted_fits() and table.best.robot_inverted != table.best.sensor_inverted
    assert table.given().chi2_dof > 1e3 * table.best.chi2_dof
    assert "robot poses inverted" in str(table)


# --- one policy for unidentifiable data --------------------------------------------------------


def test_planar_motion_is_refused_by_every_entry_point_unless_asked_to_warn():
    Tbg, Tct = _planar()
    noise = hecal.NoiseModel(**NOISE)
    prob = hecal.eye_to_hand(Tbg, Tct, noise=noise)
    # a start from the unchecked core (Daniilidis stays finite on exactly planar motion)
    X0 = hecal.closed_form.axxb.solve(
        *hecal.batch.relative_motions(prob.A, prob.B, "all"), "daniilidis"
    )
    Z0 = hecal.closed_form.axzb.z_from_x(prob.A, prob.B, X0)
    for kw in (
        {},
        {"start": (X0, Z0)},
        {"robust": "ransac"},
        {"refine": False},
        {"method": "park"},
    ):
        with pytest.raises(hecal.DegenerateMotionError, match="planar motion") as err:
            hecal.calibrate(prob, **kw)
        assert err.value.kind == "planar" and "translation of X along n" in err.value.direction
        with pytest.warns(hecal.NotIdentifiableWarning, match="translation of X along n"):
            est = hecal.calibrate(prob, on_degenerate="warn", **kw)
        assert not bool(est.identifiable) and int(est.rank) == 11
        assert np.isinf(np.diag(np.asarray(est.covariance))).any()
    # the array layer says it too: the batched solver flags it, never calls it identifiable
    batch = refine_batch(prob.A[None], prob.B[None], X0[None, None], Z0[None, None], noise, None)
    assert not bool(batch.identifiable[0, 0]) and batch.covariance is None


def test_cli_exit_codes_and_json_fields(tmp_path):
    Tbg, Tct = _planar(1)
    t = np.arange(N) * 0.5
    write_pose_csv(tmp_path / "robot.csv", t, Tbg)
    write_pose_csv(tmp_path / "tracker.csv", t, Tct)
    noise = [
        "--noise-rot-A", "1e-4", "--noise-trans-A", "1e-4",
        "--noise-rot-B", "2e-3", "--noise-trans-B", "2.5e-4",
    ]  # fmt: skip
    base = [
        "calibrate", "--robot", str(tmp_path / "robot.csv"), "--tracker",
        str(tmp_path / "tracker.csv"), "--setup", "eye_to_hand", *noise, "--quiet",
    ]  # fmt: skip
    out = tmp_path / "x.json"
    assert main([*base, "--out", str(out)]) == EXIT_DEGENERATE and not out.exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hecal.NotIdentifiableWarning)
        assert main([*base, "--out", str(out), "--on-degenerate", "warn"]) == 0
    res = json.loads(out.read_text())
    assert res["identifiable"] is False and res["rank"] == 11 and "X.t_" in res["unobservable"]
    # general motion read with the robot stack inverted: the guard's exit code
    p, A, B = _rig(5)
    write_pose_csv(tmp_path / "robot_inv.csv", np.arange(N) * 0.5, np.linalg.inv(A))
    write_pose_csv(tmp_path / "tracker2.csv", np.arange(N) * 0.5, B)
    argv = [*base, "--out", str(out)]
    argv[2], argv[4] = str(tmp_path / "robot_inv.csv"), str(tmp_path / "tracker2.csv")
    assert main(argv) == EXIT_INCONSISTENT


def test_outliers_are_not_reported_as_planar_motion():
    """10 % gross outliers: a refusal names the inconsistent pairs, never a degenerate motion."""
    p, A, B = _rig(6, n=20)
    rng = np.random.default_rng(6)
    bad = rng.choice(20, 2, replace=False)
    B = B.copy()
    for k in bad:
        B[k] = B[k] @ pose(rot(rng, 0.5), rng.normal(size=3) * 0.1)
    try:
        hecal.batch.solve_axzb(A, B)
    except hecal.DegenerateMotionError as err:
        assert "inconsistent" in str(err), err
    est = hecal.calibrate(hecal.eye_to_hand(A, B, noise=hecal.NoiseModel(**NOISE)), robust="ransac")
    assert set(np.flatnonzero(~np.asarray(est.inliers))) == set(bad.tolist())


# --- one result type, every name resolves -------------------------------------------------------


def test_every_path_returns_an_estimate():
    p, A, B = _rig(7)
    noise = hecal.NoiseModel(**NOISE)
    prob = hecal.eye_to_hand(A, B, noise=noise)
    single = hecal.calibrate(prob)
    cf = hecal.calibrate(prob, refine=False)
    fast = hecal.batch.refine_fast(prob.A, prob.B, cf.X, cf.Z, noise)
    for e in (single, cf, fast):
        assert isinstance(e, hecal.Estimate)
    assert int(single.dof) == 6 * N - 12 and single.residuals.shape == (6 * N,)
    np.testing.assert_allclose(fast.X, single.X, atol=1e-7)
    assert bool(fast.converged) and fast.covariance is None
    assert cf.covariance.shape == (12, 12) and int(cf.num_steps) == 0


def test_streams_time_offset_sign():
    """Sensor clock = robot clock + offset: pairing with the true offset recovers the poses."""
    p, A, B = _rig(8, n=40, noisy=False)
    t_robot = np.linspace(0.0, 20.0, 40)
    offset = 0.25
    prob = hecal.from_streams(t_robot, A, t_robot[5:-5] + offset, B[5:-5], time_offset=offset)
    np.testing.assert_allclose(prob.T_robot, A[5:-5], atol=1e-9)
    assert prob.time_offset == offset
    np.testing.assert_allclose(prob.t, t_robot[5:-5], atol=1e-12)


def test_names_resolve():
    """No function shadows its module; every ``hecal.x.y`` (``robocal``, ``dynid``) named in a
    docstring or message of any module of the four packages resolves;
    the warnings and errors users catch are exported at the top level."""
    import ast
    import importlib
    import pkgutil
    import re

    exported = ("DegenerateMotionError", "InconsistentDataError", "NotIdentifiableWarning")
    exported += ("ModelMismatchWarning", "ChainTooShortWarning", "Problem", "Estimate")
    for name in exported:
        assert hasattr(hecal, name), name
    missing = set()
    for top in ("robocal", "hecal", "dynid", "experiments"):
        package = importlib.import_module(top)
        modules = [top] + [
            m.name
            for m in pkgutil.walk_packages(package.__path__, prefix=f"{top}.")
            if not m.name.endswith("__main__")
        ]
        for m in modules:
            mod = importlib.import_module(m)
            parent, _, leaf = m.rpartition(".")
            if parent:
                owner = importlib.import_module(parent)
                assert getattr(owner, leaf, mod) is mod, (
                    f"{m} is shadowed by {getattr(owner, leaf)!r}"
                )
        pat = re.compile(r"(?<![\w./])(?:robocal|hecal|dynid)(?:\.[A-Za-z_][A-Za-z0-9_]*)+")
        for m in modules:
            path = importlib.import_module(m).__file__
            for node in ast.walk(ast.parse(open(path).read())):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    for dotted in pat.findall(node.value):
                        root, *parts = dotted.split(".")
                        if parts[-1] in ("zarr", "json", "csv", "urdf", "toml", "html", "npz"):
                            continue  # a file name
                        obj, ok = importlib.import_module(root), True
                        for part in parts:
                            if part in getattr(obj, "__dataclass_fields__", {}):
                                break  # a field of the class's instances
                            if not hasattr(obj, part):
                                try:
                                    obj = importlib.import_module(f"{obj.__name__}.{part}")
                                    continue
                                except (ImportError, AttributeError):
                                    ok = False
                                    break
                            obj = getattr(obj, part)
                        if not ok:
                            missing.add(f"{m}: {dotted}")
    assert not missing, sorted(missing)


def test_padding_to_a_size_bucket_does_not_change_the_estimate():
    """calibrate pads N = 12 to 256 with zero-weight copies: the same optimum, covariance, dof."""
    from hecal.calibration import bucket

    assert [bucket(n) for n in (3, 16, 256, 257, 513)] == [256, 256, 256, 512, 1024]
    p, A, B = _rig(9)
    noise = hecal.NoiseModel(**NOISE)
    est = hecal.calibrate(hecal.eye_to_hand(A, B, noise=noise))
    ref = refine_arrays(jnp.asarray(A), jnp.asarray(B), est.X, est.Z, noise)  # unpadded
    np.testing.assert_allclose(est.X, ref.X, atol=1e-10)
    np.testing.assert_allclose(est.covariance, ref.covariance, rtol=1e-8, atol=1e-18)
    np.testing.assert_allclose(est.residuals, ref.residuals, atol=1e-8)
    assert int(est.dof) == int(ref.dof) == 6 * N - 12 and est.inliers.shape == (N,)


def test_nearby_numbers_of_poses_reuse_every_compiled_program():
    """N = 12 and N = 14 (one size bucket, 256): the convention guard's score, the closed forms
    (Shah, an AX=XB method on the absolute poses, one on motions), Z from X and the refinement
    compile once for both; the estimate of N = 14 is that of its own poses (unpadded check)."""
    from hecal import calibration

    p, A, B = _rig(11, n=16)
    noise = hecal.NoiseModel(**NOISE)
    progs = calibration.PROGRAMS
    assert len(progs) == 8

    def run(n):
        hecal.calibrate(hecal.eye_to_hand(A[:n], B[:n], noise=noise))
        hecal.calibrate(hecal.eye_to_hand(A[:n], B[:n], noise=noise), method="park")
        motions = hecal.batch.relative_motions(A[:n], B[:n])
        return hecal.calibrate(hecal.from_motions(*motions))  # unknown noise: unit weights

    run(12)
    sizes = [f._cache_size() for f in progs]
    est = run(14)
    assert [f._cache_size() for f in progs] == sizes
    ref = refine_arrays(
        *map(jnp.asarray, hecal.batch.relative_motions(A[:14], B[:14])),
        est.X,
        None,
        hecal.NoiseModel(),
    )
    np.testing.assert_allclose(est.X, ref.X, atol=1e-10)


def test_cli_reads_tum_files_with_anisotropic_camera_noise(tmp_path):
    """A peer benchmark's export: TUM files, depth noise 3x the lateral in the camera frame."""
    p, A, B = _rig(10)
    t = np.arange(N) * 0.5
    for name, T in (("robot.tum", A), ("tracker.tum", B)):
        q = np.asarray(hecal.data.io.matrix_to_quat(T[:, :3, :3], "xyzw"))
        rows = [" ".join(f"{v:.17g}" for v in (t[i], *T[i, :3, 3], *q[i])) for i in range(N)]
        (tmp_path / name).write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows))
    out = tmp_path / "x.json"
    argv = [
        "calibrate", "--robot", str(tmp_path / "robot.tum"),
        "--tracker", str(tmp_path / "tracker.tum"), "--setup", "eye_to_hand",
        "--noise-rot-A", "1e-4", "--noise-trans-A", "1e-4", "--noise-rot-B", "2e-3",
        "--noise-trans-B", "2e-4,2e-4,6e-4", "--noise-frame-B", "reference",
        "--out", str(out), "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res["noise"]["frame_B"] == "reference" and res["noise"]["trans_B_m"] == [
        2e-4,
        2e-4,
        6e-4,
    ]
    X = np.asarray(res["transforms"]["X"]["matrix"])
    assert float(lie.rotation_error(X, p.X)) < 5e-3 and res["identifiable"]
