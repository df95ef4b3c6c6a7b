"""hecal.data.io: round trips of every format, quaternion order and units, and clear errors.

Independent references: scipy's ``Rotation`` (scalar-last quaternions), jaxlie (scalar-first) and
``cv2.Rodrigues``.
"""

import json
import tempfile
from pathlib import Path

import cv2
import jaxlie
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import hecal
from hecal.data import io


def random_poses(rng, n, near_pi=False):
    rv = Rotation.random(n, random_state=rng.integers(1 << 31)).as_rotvec()
    if near_pi:
        rv = (
            rv
            / np.linalg.norm(rv, axis=1, keepdims=True)
            * (np.pi - 10 ** rng.uniform(-9, -2, n))[:, None]
        )
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


# --- quaternions: both orders against independent libraries -----------------------------------


def test_quat_to_matrix_matches_scipy_and_jaxlie():
    rng = np.random.default_rng(0)
    q_xyzw = Rotation.random(50, random_state=1).as_quat()  # scipy: scalar last
    R_ref = Rotation.from_quat(q_xyzw).as_matrix()
    np.testing.assert_allclose(io.quat_to_matrix(q_xyzw, "xyzw"), R_ref, atol=1e-14)
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(io.quat_to_matrix(q_wxyz, "wxyz"), R_ref, atol=1e-14)
    R_jaxlie = np.stack([np.asarray(jaxlie.SO3(wxyz=q).as_matrix()) for q in q_wxyz])
    np.testing.assert_allclose(io.quat_to_matrix(q_wxyz, "wxyz"), R_jaxlie, atol=1e-14)
    # the order matters: reading xyzw data as wxyz gives other rotations
    assert np.abs(io.quat_to_matrix(q_xyzw, "wxyz") - R_ref).max() > 0.1
    del rng


@pytest.mark.parametrize("near_pi", [False, True])
def test_matrix_to_quat_matches_scipy_up_to_sign(near_pi):
    T = random_poses(np.random.default_rng(2), 200, near_pi)
    q = io.matrix_to_quat(T[:, :3, :3], "xyzw")
    q_ref = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    dots = np.abs(np.sum(q * q_ref, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    assert (q[:, 3] >= 0).all()
    q_wxyz = io.matrix_to_quat(T[:, :3, :3], "wxyz")
    np.testing.assert_allclose(q_wxyz, q[:, [3, 0, 1, 2]], atol=0)


def test_known_quaternion_in_file_is_read_in_the_named_order(tmp_path):
    # 90 degrees about z, translation (1, 2, 3): xyzw = (0, 0, s, s), wxyz = (s, 0, 0, s)
    s = float(np.sqrt(0.5))
    (tmp_path / "xyzw.csv").write_text(f"0.0, 1, 2, 3, 0, 0, {s!r}, {s!r}\n")
    (tmp_path / "wxyz.csv").write_text(f"0.0, 1, 2, 3, {s!r}, 0, 0, {s!r}\n")
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for name, order in (("xyzw", "xyzw"), ("wxyz", "wxyz")):
        t, T = hecal.read_pose_csv(tmp_path / f"{name}.csv", quat_order=order)
        np.testing.assert_allclose(T[0, :3, :3], Rz, atol=1e-15)
        np.testing.assert_allclose(T[0, :3, 3], [1, 2, 3])
        assert t.tolist() == [0.0]
    # the same file read in the other order is another rotation: w = 0, (x, y, z) = (0, s, s),
    # i.e. 180 degrees about (0, 1, 1) / sqrt(2)
    _, T = hecal.read_pose_csv(tmp_path / "xyzw.csv", quat_order="wxyz")
    half_turn = Rotation.from_rotvec(np.pi * np.array([0.0, s, s])).as_matrix()
    np.testing.assert_allclose(T[0, :3, :3], half_turn, atol=1e-15)


# --- round trips ---------------------------------------------------------------------------


@pytest.mark.parametrize("order", ["xyzw", "wxyz"])
@pytest.mark.parametrize("units", ["m", "mm"])
def test_csv_round_trip(tmp_path, order, units):
    rng = np.random.default_rng(3)
    T = np.concatenate([random_poses(rng, 20), random_poses(rng, 20, near_pi=True)])
    t = np.cumsum(rng.uniform(0.01, 0.1, len(T))) + 1.487e9
    path = tmp_path / "poses.csv"
    hecal.write_pose_csv(path, t, T, quat_order=order, units=units)
    t2, T2 = hecal.read_pose_csv(path, quat_order=order, units=units)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(T2, T, atol=1e-14)
    # the file holds the numbers in the stated units: x column = metres * 1000 for "mm"
    first = np.array([float(v) for v in path.read_text().splitlines()[1].split(",")])
    np.testing.assert_allclose(first[1:4], T[0, :3, 3] * (1000.0 if units == "mm" else 1.0))


def test_units_are_never_guessed(tmp_path):
    T = random_poses(np.random.default_rng(4), 5)
    path = tmp_path / "mm.csv"
    hecal.write_pose_csv(path, np.arange(5.0), T, units="mm")
    _, as_m = hecal.read_pose_csv(path)  # read as metres: 1000x larger, as stated
    np.testing.assert_allclose(as_m[:, :3, 3], 1000 * T[:, :3, 3])
    _, ok = hecal.read_pose_csv(path, units="mm")
    np.testing.assert_allclose(ok, T, atol=1e-14)


def test_json_and_numpy_round_trips(tmp_path):
    rng = np.random.default_rng(5)
    T = random_poses(rng, 30, near_pi=True)
    hecal.write_pose_json(tmp_path / "p.json", T)
    np.testing.assert_array_equal(hecal.read_pose_json(tmp_path / "p.json"), T)  # exact (repr)
    obj = json.loads((tmp_path / "p.json").read_text())
    assert len(obj) == 30 and np.array(obj[0]).shape == (4, 4)
    hecal.write_pose_json(tmp_path / "mm.json", T, units="mm")
    np.testing.assert_allclose(
        hecal.read_pose_json(tmp_path / "mm.json", units="mm"), T, atol=1e-15
    )
    hecal.write_pose_numpy(tmp_path / "p.npy", T)
    np.testing.assert_array_equal(hecal.read_pose_numpy(tmp_path / "p.npy"), T)
    t = np.linspace(0, 1, 30)
    hecal.write_pose_numpy(tmp_path / "p.npz", T, t=t)
    t2, T2 = hecal.read_pose_numpy(tmp_path / "p.npz", return_time=True)
    np.testing.assert_array_equal(T2, T)
    np.testing.assert_array_equal(t2, t)


@pytest.mark.parametrize("rotation", ["matrix", "rodrigues"])
def test_opencv_lists_round_trip_and_match_cv2_rodrigues(rotation):
    T = np.concatenate(
        [
            random_poses(np.random.default_rng(6), 20),
            random_poses(np.random.default_rng(7), 20, True),
        ]
    )
    Rs, ts = hecal.to_opencv(T, rotation=rotation)
    assert len(Rs) == len(ts) == 40
    assert ts[0].shape == (3, 1)
    assert Rs[0].shape == ((3, 3) if rotation == "matrix" else (3, 1))
    np.testing.assert_allclose(hecal.from_opencv(Rs, ts), T, atol=1e-12)
    if rotation == "rodrigues":
        for r, P in zip(Rs, T, strict=True):
            np.testing.assert_allclose(cv2.Rodrigues(r)[0], P[:3, :3], atol=1e-12)
        # and the other way: OpenCV's own Rodrigues vectors are read back to the same matrices
        cv_r = [cv2.Rodrigues(np.ascontiguousarray(P[:3, :3]))[0] for P in T[:20]]
        np.testing.assert_allclose(
            hecal.from_opencv(cv_r, ts[:20])[:, :3, :3], T[:20, :3, :3], atol=1e-9
        )
    # flat (3,) and (1, 3) rotation vectors are accepted too
    flat = [np.ravel(cv2.Rodrigues(np.ascontiguousarray(P[:3, :3]))[0]) for P in T[:3]]
    np.testing.assert_allclose(hecal.from_opencv(flat, [P[:3, 3] for P in T[:3]]), T[:3], atol=1e-9)
    mm_R, mm_t = hecal.to_opencv(T, rotation=rotation, units="mm")
    np.testing.assert_allclose(mm_t[0].ravel(), 1000 * T[0, :3, 3])
    np.testing.assert_allclose(hecal.from_opencv(mm_R, mm_t, units="mm"), T, atol=1e-12)


# --- property tests (hypothesis) -------------------------------------------------------------

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
quat = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-3)


@st.composite
def pose_lists(draw):
    n = draw(st.integers(1, 6))
    qs = np.array([draw(quat) for _ in range(n)])
    xyz = np.array([[draw(finite) for _ in range(3)] for _ in range(n)])
    qs = qs / np.linalg.norm(qs, axis=1, keepdims=True)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_quat(qs).as_matrix()
    T[:, :3, 3] = xyz
    return T


@settings(max_examples=30, deadline=None)
@given(T=pose_lists(), order=st.sampled_from(["xyzw", "wxyz"]), units=st.sampled_from(["m", "mm"]))
def test_property_csv_round_trip(T, order, units):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.csv"
        t = np.arange(len(T), dtype=float) * 0.02
        io.write_pose_csv(path, t, T, quat_order=order, units=units)
        t2, T2 = io.read_pose_csv(path, quat_order=order, units=units)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(T2, T, atol=1e-13)


@settings(max_examples=30, deadline=None)
@given(T=pose_lists(), rotation=st.sampled_from(["matrix", "rodrigues"]))
def test_property_opencv_and_quaternion_round_trips(T, rotation):
    np.testing.assert_allclose(io.from_opencv(*io.to_opencv(T, rotation)), T, atol=1e-12)
    xyz, q = io.quaternions_from_poses(T, "wxyz")
    np.testing.assert_allclose(io.poses_from_quaternions(xyz, q, "wxyz"), T, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)


# --- errors ----------------------------------------------------------------------------------


def write(tmp_path, text, name="bad.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_csv_errors_are_clear(tmp_path):
    ok = "0.0, 1, 2, 3, 0, 0, 0, 1\n"
    with pytest.raises(ValueError, match="7 columns, expected 8"):
        hecal.read_pose_csv(write(tmp_path, "0.0, 1, 2, 3, 0, 0, 1\n"))
    with pytest.raises(ValueError, match="NaN"):
        hecal.read_pose_csv(write(tmp_path, ok + "0.1, nan, 2, 3, 0, 0, 0, 1\n"))
    with pytest.raises(ValueError, match="norm 2.*not 1.*quat_order"):
        hecal.read_pose_csv(write(tmp_path, "0.0, 1, 2, 3, 0, 0, 0, 2\n"))
    with pytest.raises(ValueError, match="not a number.*'#' or name the columns"):
        hecal.read_pose_csv(write(tmp_path, "a, b, c, d, e, f, g, h\n" + ok))
    with pytest.raises(ValueError, match=":2: a field is not a number"):
        hecal.read_pose_csv(write(tmp_path, ok + "0.1, 1, 2, x3, 0, 0, 0, 1\n"))
    with pytest.raises(ValueError, match="does not increase strictly.*sort=True"):
        hecal.read_pose_csv(write(tmp_path, ok + ok.replace("0.0,", "-1.0,")))
    with pytest.raises(ValueError, match="no pose rows"):
        hecal.read_pose_csv(write(tmp_path, "# only a comment\n"))
    with pytest.raises(ValueError, match="quat_order='zyxw'"):
        hecal.read_pose_csv(write(tmp_path, ok), quat_order="zyxw")
    with pytest.raises(ValueError, match="units='cm'"):
        hecal.read_pose_csv(write(tmp_path, ok), units="cm")
    # a header comment is fine
    t, T = hecal.read_pose_csv(write(tmp_path, "# t, x, y, z, qx, qy, qz, qw\n" + ok))
    assert T.shape == (1, 4, 4)


def test_csv_sort_drops_exact_repeats_and_refuses_conflicts(tmp_path):
    rows = [
        "0.2, 1, 0, 0, 0, 0, 0, 1",
        "0.1, 0, 0, 0, 0, 0, 0, 1",
        "0.2, 1, 0, 0, 0, 0, 0, 1",  # exact repeat (as in the ethz sim hand.csv)
        "0.3, 2, 0, 0, 0, 0, 0, 1",
    ]
    t, T = hecal.read_pose_csv(write(tmp_path, "\n".join(rows)), sort=True)
    assert t.tolist() == [0.1, 0.2, 0.3]
    np.testing.assert_allclose(T[:, 0, 3], [0, 1, 2])
    rows[2] = "0.2, 1.5, 0, 0, 0, 0, 0, 1"
    with pytest.raises(ValueError, match="two different poses at the same time"):
        hecal.read_pose_csv(write(tmp_path, "\n".join(rows)), sort=True)


def test_other_format_errors(tmp_path):
    with pytest.raises(ValueError, match="list of 4x4 matrices"):
        hecal.read_pose_json(write(tmp_path, "[[1, 2], [3, 4]]", "a.json"))
    with pytest.raises(ValueError, match="not valid JSON"):
        hecal.read_pose_json(write(tmp_path, "[[1, 2", "b.json"))
    skewed = np.eye(4)
    skewed[0, 1] = 0.1
    (tmp_path / "c.json").write_text(json.dumps([skewed.tolist()]))
    with pytest.raises(ValueError, match="not orthonormal"):
        hecal.read_pose_json(tmp_path / "c.json")
    with pytest.raises(ValueError, match="rotations but .* translations"):
        hecal.from_opencv([np.eye(3)] * 3, [np.zeros(3)] * 2)
    with pytest.raises(ValueError, match="3x3 matrix or a Rodrigues vector"):
        hecal.from_opencv([np.eye(2)], [np.zeros(3)])
    with pytest.raises(ValueError, match="not orthonormal"):
        hecal.from_opencv([2 * np.eye(3)], [np.zeros(3)])
    with pytest.raises(ValueError, match="npz to keep the times"):
        hecal.write_pose_numpy(tmp_path / "p.npy", np.eye(4)[None], t=[0.0])
    with pytest.raises(ValueError, match="poses of shape|t has 2 times"):
        hecal.write_pose_csv(tmp_path / "x.csv", [0.0, 1.0], np.eye(4)[None])


def test_tum_files_and_named_columns(tmp_path):
    """TUM trajectories (whitespace, '#' header) and CSVs whose header names the columns."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    n = 5
    q = Rotation.random(n, random_state=3).as_quat()  # scipy: xyzw
    xyz = rng.normal(size=(n, 3))
    t = np.arange(n) * 0.1 + 1e9  # epoch-like stamps keep their resolution
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = xyz
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [" ".join(f"{v:.17g}" for v in (t[i], *xyz[i], *q[i])) + "  " for i in range(n)]
    (tmp_path / "traj.tum").write_text("\n".join(lines) + "\n")
    t2, T2 = hecal.data.io.read_pose_tum(tmp_path / "traj.tum")
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    # named columns in another order, an extra column, the quaternion scalar first
    rows = ["frame;qw;qx;qy;qz;time;pos_x;pos_y;pos_z"]
    rows += [
        ";".join(f"{v:.17g}" for v in (i, q[i, 3], *q[i, :3], t[i], *xyz[i])) for i in range(n)
    ]
    (tmp_path / "named.csv").write_text("\n".join(rows) + "\n")
    t3, T3 = hecal.read_pose_csv(tmp_path / "named.csv", delimiter=";")
    np.testing.assert_allclose(T3, T, atol=1e-12)
    np.testing.assert_allclose(t3, t, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="whitespace"):
        hecal.read_pose_csv(tmp_path / "traj.tum")  # a TUM file read as comma-separated
