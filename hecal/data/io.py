"""Readers and writers of pose lists, validated once at the boundary.

Every function returns or takes poses as ``(N, 4, 4)`` homogeneous transforms ``T_a_b``
(``p_a = T_a_b @ p_b``; which frames ``a`` and ``b`` are is the caller's knowledge: a file does not
say). Conventions made explicit in the signatures:

* ``quat_order``: ``"xyzw"`` (scalar last: ROS, the ethz hand-eye files, scipy) or ``"wxyz"``
  (scalar first: jaxlie, Eigen's constructor). Hamilton quaternions in both cases.
* ``units``: ``"m"`` (default) or ``"mm"`` for the translations of the file; poses in memory are
  always in metres. Nothing is guessed from the magnitudes.

Formats:

* CSV (or any delimiter, whitespace included), one pose per row, ``t, x, y, z, q1, q2, q3, q4``
  or columns named by a header row (:func:`read_pose_csv`, :func:`write_pose_csv`); lines starting
  with ``#`` are comments.
* TUM trajectory files, ``timestamp tx ty tz qx qy qz qw`` (:func:`read_pose_tum`).
* JSON, a list of 4x4 matrices (nested lists, row-major) (:func:`read_pose_json`,
  :func:`write_pose_json`).
* numpy, ``.npy`` (an ``(N, 4, 4)`` array) or ``.npz`` (arrays ``poses`` and optionally ``t``)
  (:func:`read_pose_numpy`, :func:`write_pose_numpy`).
* OpenCV-style lists of rotations (3x3 matrices or Rodrigues vectors) and translations ``(3, 1)``,
  as ``cv2.calibrateHandEye`` takes them (:func:`to_opencv`, :func:`from_opencv`).

Bad input (wrong column count, NaN, quaternions that are not unit, times that do not increase,
non-orthonormal rotations) raises ``ValueError`` naming the row and the fix.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from jaxtyping import Float

from robocal.lie import check_poses
from robocal.se3 import rotation_vectors

__all__ = [
    "QUAT_ORDERS",
    "UNITS",
    "quat_to_matrix",
    "matrix_to_quat",
    "poses_from_quaternions",
    "quaternions_from_poses",
    "rodrigues_to_matrix",
    "COLUMN_NAMES",
    "read_pose_csv",
    "read_pose_tum",
    "write_pose_csv",
    "read_pose_json",
    "write_pose_json",
    "read_pose_numpy",
    "write_pose_numpy",
    "to_opencv",
    "from_opencv",
]

QUAT_ORDERS = ("xyzw", "wxyz")
UNITS = {"m": 1.0, "mm": 1e-3}
#: largest accepted | |q| - 1 | in a file; within it quaternions are renormalised (files carry
#: ~1e-9 rounding), beyond it the row is refused (a wrong column order or a corrupt row).
QUAT_TOL = 1e-6


def _scale(units: str) -> float:
    if units not in UNITS:
        raise ValueError(f"units={units!r} is not supported; use one of {tuple(UNITS)} (metres).")
    return UNITS[units]


def _check_order(quat_order: str) -> None:
    if quat_order not in QUAT_ORDERS:
        raise ValueError(
            f"quat_order={quat_order!r} is not supported; use 'xyzw' (scalar last, ROS / ethz "
            "files) or 'wxyz' (scalar first, jaxlie)."
        )


# --------------------------------------------------------------------------------------------
# Quaternions and Rodrigues vectors (numpy, float64-exact: files must round-trip bit-for-bit-ish)
# --------------------------------------------------------------------------------------------


def quat_to_matrix(q: Float[np.ndarray, "... 4"], quat_order: str = "xyzw"):
    """Rotation matrices of unit Hamilton quaternions (numpy, batched), ``R v = q v q^*``."""
    _check_order(quat_order)
    q = np.asarray(q, dtype=np.float64)
    if quat_order == "xyzw":
        x, y, z, w = np.moveaxis(q, -1, 0)
    else:
        w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )
    return R


def matrix_to_quat(R: Float[np.ndarray, "... 3 3"], quat_order: str = "xyzw"):
    """Unit quaternions of rotation matrices (numpy, batched), sign fixed so that ``w >= 0``.

    Shepperd's method: of the four algebraically equivalent formulas the one with the largest
    pivot is used, so the result is accurate at every angle, 180 degrees included.
    """
    _check_order(quat_order)
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=-2, axis2=-1)
    d = np.diagonal(m, axis1=-2, axis2=-1)
    pivots = np.stack(
        [1 + tr, 1 + 2 * d[:, 0] - tr, 1 + 2 * d[:, 1] - tr, 1 + 2 * d[:, 2] - tr], -1
    )
    k = np.argmax(pivots, axis=-1)
    r = lambda i, j: m[:, i, j]  # noqa: E731
    cands = np.stack(
        [
            np.stack([1 + tr, r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)], -1),
            np.stack([r(2, 1) - r(1, 2), pivots[:, 1], r(0, 1) + r(1, 0), r(0, 2) + r(2, 0)], -1),
            np.stack([r(0, 2) - r(2, 0), r(0, 1) + r(1, 0), pivots[:, 2], r(1, 2) + r(2, 1)], -1),
            np.stack([r(1, 0) - r(0, 1), r(0, 2) + r(2, 0), r(1, 2) + r(2, 1), pivots[:, 3]], -1),
        ],
        axis=1,
    )  # (n, 4 candidates, wxyz)
    q = cands[np.arange(m.shape[0]), k]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    if quat_order == "xyzw":
        q = q[:, [1, 2, 3, 0]]
    return q.reshape(R.shape[:-2] + (4,))


def rodrigues_to_matrix(rvec: Float[np.ndarray, "... 3"]) -> Float[np.ndarray, "... 3 3"]:
    """Rotation matrices of Rodrigues (rotation) vectors ``theta * axis``, as ``cv2.Rodrigues``.

    ``R = I + sin(theta)/theta [r]_x + (1 - cos(theta))/theta^2 [r]_x^2``, with the Taylor
    expansions of the coefficients below 1e-4 rad.
    """
    r = np.asarray(rvec, dtype=np.float64)
    th = np.linalg.norm(r, axis=-1)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1 - th**2 / 6, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(ths)) / ths**2)
    z = np.zeros_like(th)
    K = np.stack(
        [
            np.stack([z, -r[..., 2], r[..., 1]], -1),
            np.stack([r[..., 2], z, -r[..., 0]], -1),
            np.stack([-r[..., 1], r[..., 0], z], -1),
        ],
        axis=-2,
    )
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def poses_from_quaternions(xyz, q, quat_order: str = "xyzw", quat_tol: float = QUAT_TOL):
    """``(N, 4, 4)`` poses from translations ``(N, 3)`` (m) and quaternions ``(N, 4)``.

    Quaternions within ``quat_tol`` of unit norm are renormalised; others raise ``ValueError``.
    """
    _check_order(quat_order)
    xyz = np.asarray(xyz, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if not (np.isfinite(xyz).all() and np.isfinite(q).all()):
        row = int(np.argwhere(~(np.isfinite(xyz).all(-1) & np.isfinite(q).all(-1)))[0, 0])
        raise ValueError(f"pose {row}: NaN or infinity in the position or quaternion.")
    norm = np.linalg.norm(q, axis=-1)
    bad = np.abs(norm - 1.0) > quat_tol
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise ValueError(
            f"pose {row}: quaternion {q[row].tolist()} has norm {norm[row]:.9g}, not 1 "
            f"(tolerance {quat_tol:g}). Check the column order (expected quat_order="
            f"{quat_order!r}) or normalise the quaternions."
        )
    R = quat_to_matrix(q / norm[..., None], quat_order)
    T = np.zeros(xyz.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = xyz
    T[..., 3, 3] = 1.0
    return T


def quaternions_from_poses(T, quat_order: str = "xyzw"):
    """Translations ``(N, 3)`` (m) and unit quaternions ``(N, 4)`` (``w >= 0``) of poses."""
    T = check_poses(T, "poses")
    return T[..., :3, 3].astype(np.float64), matrix_to_quat(T[..., :3, :3], quat_order)


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------


#: the names a header may give each column (lower case), in the order the reader returns them
COLUMN_NAMES = {
    "t": ("t", "time", "timestamp", "stamp", "#timestamp", "# timestamp", "sec", "seconds"),
    "x": ("x", "tx", "pos_x", "p_x", "position_x", "px"),
    "y": ("y", "ty", "pos_y", "p_y", "position_y", "py"),
    "z": ("z", "tz", "pos_z", "p_z", "position_z", "pz"),
    "qx": ("qx", "q_x", "quat_x", "orientation_x", "rx"),
    "qy": ("qy", "q_y", "quat_y", "orientation_y", "ry"),
    "qz": ("qz", "q_z", "quat_z", "orientation_z", "rz"),
    "qw": ("qw", "q_w", "quat_w", "orientation_w", "rw", "w"),
}


def _split(line: str, delimiter: str | None) -> list[str]:
    return [f.strip() for f in (line.split() if delimiter is None else line.split(delimiter))]


def _header_columns(fields: list[str]) -> list[int] | None:
    """Column indices of ``t, x, y, z, qx, qy, qz, qw`` named by a header row (or None)."""
    names = [f.strip().lower().lstrip("#").strip() for f in fields]
    idx = []
    for aliases in COLUMN_NAMES.values():
        known = {a.lstrip("#").strip() for a in aliases}
        hit = [i for i, nm in enumerate(names) if nm in known]
        if not hit:
            return None
        idx.append(hit[0])
    return idx


def _parse_csv(path: Path, delimiter: str | None, quat_order: str) -> np.ndarray:
    """Rows of ``t, x, y, z`` and the quaternion in ``quat_order``. A first row of column names
    (``t, x, y, z, qx, qy, qz, qw`` and the aliases of ``COLUMN_NAMES``, any order, more columns
    allowed) selects the columns by name; without one the file has exactly those 8 columns."""
    rows = []
    cols = None
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        fields = _split(s.lstrip("#") if s.startswith("#") else s, delimiter)
        if not rows and cols is None:
            named = _header_columns(fields)
            if named is not None:
                cols = named
                if quat_order == "wxyz":  # the file's named columns, returned in our order
                    cols = cols[:4] + [cols[7], cols[4], cols[5], cols[6]]
                continue
        if s.startswith("#"):
            continue
        if cols is None and len(fields) != 8:
            sep = "whitespace" if delimiter is None else repr(delimiter)
            raise ValueError(
                f"{path}:{lineno}: {len(fields)} columns, expected 8 (t, x, y, z and a "
                f"quaternion, separated by {sep}), or a header row naming the columns (t, x, y, "
                "z, qx, qy, qz, qw). Pass delimiter=None for whitespace-separated files (TUM: "
                "hecal.data.io.read_pose_tum)."
            )
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise ValueError(
                f"{path}:{lineno}: a field is not a number: {s!r}. Header lines must start "
                "with '#' or name the columns (t, x, y, z, qx, qy, qz, qw)."
            ) from None
        if cols is not None:
            if len(values) <= max(cols):
                raise ValueError(
                    f"{path}:{lineno}: {len(values)} columns, the header names {max(cols) + 1}."
                )
            values = [values[i] for i in cols]
        rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no pose rows found.")
    return np.array(rows, dtype=np.float64)


def read_pose_tum(path, units: str = "m", sort: bool = False, quat_tol: float = QUAT_TOL):
    """Read a TUM trajectory file: ``timestamp tx ty tz qx qy qz qw`` separated by whitespace,
    ``#`` comments (the exchange format of the TUM RGB-D benchmark, evo and most SLAM / hand-eye
    tools). Returns ``(t, poses)`` like :func:`read_pose_csv`."""
    return read_pose_csv(
        path, quat_order="xyzw", units=units, sort=sort, delimiter=None, quat_tol=quat_tol
    )


def read_pose_csv(
    path,
    quat_order: str = "xyzw",
    units: str = "m",
    sort: bool = False,
    delimiter: str | None = ",",
    quat_tol: float = QUAT_TOL,
):
    """Read a pose stream ``t, x, y, z, q..`` (one pose per row; ``#`` lines are comments).

    A first row that names the columns (``t, x, y, z, qx, qy, qz, qw``, or aliases such as
    ``timestamp``, ``tx``, ``pos_x``, ``orientation_w``: ``hecal.data.io.COLUMN_NAMES``; in any
    order, other columns ignored) selects them by name; the quaternion order is then the header's.

    ``path``: the CSV file.
    ``quat_order``: order of the four quaternion columns, ``"xyzw"`` (default, as in the ethz
    hand-eye files) or ``"wxyz"``.
    ``units``: ``"m"`` or ``"mm"`` for the ``x, y, z`` columns (returned in metres).
    ``sort``: if False (default), times must increase strictly and anything else raises. If
    True, rows are sorted by time and exact repeats (same time, same pose: the ethz
    simulated ``hand.csv`` has 1,364 of them) are dropped; two different poses at the same
    time still raise.
    ``delimiter``: field separator; ``None`` for any whitespace (TUM files).
    ``quat_tol``: accepted deviation of the quaternion norm from 1.

    Returns ``(t, poses)``: times ``(N,)`` in seconds and poses ``(N, 4, 4)`` in metres.
    """
    path = Path(path)
    s = _scale(units)
    _check_order(quat_order)
    data = _parse_csv(path, delimiter, quat_order)
    t = data[:, 0]
    if not np.isfinite(data).all():
        row = int(np.argwhere(~np.isfinite(data).all(axis=1))[0, 0])
        raise ValueError(f"{path}: pose row {row} contains NaN or infinity: {data[row].tolist()}.")
    if sort:
        order = np.argsort(t, kind="stable")
        data = data[order]
        t = data[:, 0]
        same = np.diff(t) == 0
        if same.any():
            conflict = same & (np.abs(np.diff(data[:, 1:], axis=0)).max(axis=1) > 0)
            if conflict.any():
                k = int(np.argwhere(conflict)[0, 0])
                raise ValueError(
                    f"{path}: two different poses at the same time t = {float(t[k])!r}: "
                    f"{data[k].tolist()} and {data[k + 1].tolist()}. Remove one of them."
                )
            data = data[np.concatenate([[True], ~same])]
            t = data[:, 0]
    else:
        dt = np.diff(t)
        if (dt <= 0).any():
            k = int(np.argwhere(dt <= 0)[0, 0])
            raise ValueError(
                f"{path}: time does not increase strictly at pose row {k + 1} "
                f"(t = {float(t[k])!r} then "
                f"{float(t[k + 1])!r}). Pass sort=True to sort by time and drop exact repeats."
            )
    T = poses_from_quaternions(data[:, 1:4] * s, data[:, 4:8], quat_order, quat_tol)
    return t.copy(), check_poses(T, str(path))


def write_pose_csv(
    path,
    t,
    poses,
    quat_order: str = "xyzw",
    units: str = "m",
    delimiter: str = ",",
    header: bool = True,
) -> None:
    """Write ``t, x, y, z, q..`` rows (full float64 precision; ``w >= 0``).

    ``header`` writes a ``#`` comment line naming the columns (readers here skip it; the ethz files
    have none). ``units`` is the unit of ``x, y, z`` in the file; ``poses`` are in metres.
    """
    s = _scale(units)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    T = check_poses(poses, "poses")
    if T.ndim != 3 or T.shape[0] != t.shape[0]:
        raise ValueError(
            f"t has {t.shape[0]} times but poses has shape {T.shape}; expected (N, 4, 4)."
        )
    if not np.isfinite(t).all():
        raise ValueError("t contains NaN or infinity.")
    xyz, q = quaternions_from_poses(T, quat_order)
    data = np.concatenate([t[:, None], xyz / s, q], axis=1)
    qnames = ["q" + c for c in quat_order]
    names = ["t", "x", "y", "z"] + qnames
    hdr = delimiter.join(names) + f"  (seconds, {units}, Hamilton quaternion {quat_order})"
    np.savetxt(
        Path(path),
        data,
        fmt="%.17g",
        delimiter=delimiter,
        header=hdr if header else "",
        comments="# ",
    )


# --------------------------------------------------------------------------------------------
# JSON and numpy
# --------------------------------------------------------------------------------------------


def read_pose_json(path, units: str = "m"):
    """Read a JSON list of 4x4 matrices (nested lists, row-major); returns ``(N, 4, 4)`` in m."""
    path = Path(path)
    s = _scale(units)
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}).") from None
    try:
        T = np.array(obj, dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(
            f"{path}: expected a list of 4x4 matrices (nested lists of numbers)."
        ) from None
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(
            f"{path}: expected a list of 4x4 matrices, got an array of shape {T.shape}."
        )
    T[:, :3, 3] *= s
    return check_poses(T, str(path))


def write_pose_json(path, poses, units: str = "m", indent: int | None = None) -> None:
    """Write poses ``(N, 4, 4)`` (m) as a JSON list of 4x4 matrices (translations in ``units``)."""
    T = check_poses(poses, "poses").astype(np.float64)
    if T.ndim != 3:
        raise ValueError(f"poses must have shape (N, 4, 4), got {T.shape}.")
    T = T.copy()
    T[:, :3, 3] /= _scale(units)
    # json writes floats with repr (shortest round-trip), so float64 survives exactly
    Path(path).write_text(json.dumps(T.tolist(), indent=indent))


def read_pose_numpy(path, units: str = "m", return_time: bool = False):
    """Read ``.npy`` (an ``(N, 4, 4)`` array) or ``.npz`` (arrays ``poses`` and optional ``t``).

    Returns poses ``(N, 4, 4)`` in metres in the file's floating dtype (checked at its tolerance,
    ``robocal.lie.pose_tolerance``; the problem builders convert them to the working dtype), or
    ``(t, poses)`` with ``return_time=True`` (``t`` is None when the file has no ``t``).
    """
    path = Path(path)
    s = _scale(units)
    t = None
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            if "poses" not in f:
                raise ValueError(f"{path}: no array named 'poses' (found {list(f.keys())}).")
            T = np.array(f["poses"])
            t = np.array(f["t"]) if "t" in f else None
    elif path.suffix == ".npy":
        T = np.load(path, allow_pickle=False)
    else:
        raise ValueError(f"{path}: expected a .npy or .npz file.")
    T = check_poses(T, str(path)).copy()
    if T.ndim != 3:
        raise ValueError(f"{path}: expected poses of shape (N, 4, 4), got {T.shape}.")
    T[:, :3, 3] *= s
    if t is not None and t.shape != (T.shape[0],):
        raise ValueError(f"{path}: t has shape {t.shape}, expected ({T.shape[0]},).")
    return (t, T) if return_time else T


def write_pose_numpy(path, poses, t=None, units: str = "m") -> None:
    """Write poses ``(N, 4, 4)`` (m) to ``.npy``, or with optional times ``t`` to ``.npz``."""
    path = Path(path)
    T = check_poses(poses, "poses").copy()
    T[..., :3, 3] /= _scale(units)
    if path.suffix == ".npz":
        arrays = {"poses": T} if t is None else {"poses": T, "t": np.asarray(t)}
        np.savez(path, **arrays)
    elif path.suffix == ".npy":
        if t is not None:
            raise ValueError("a .npy file holds one array: write to .npz to keep the times t.")
        np.save(path, T)
    else:
        raise ValueError(f"{path}: expected a .npy or .npz file name.")


# --------------------------------------------------------------------------------------------
# OpenCV-style lists
# --------------------------------------------------------------------------------------------


def to_opencv(poses, rotation: str = "matrix", units: str = "m"):
    """Split poses into OpenCV-style lists ``(R_list, t_list)``, as ``cv2.calibrateHandEye`` takes.

    ``rotation="matrix"`` gives 3x3 matrices, ``"rodrigues"`` rotation vectors of shape ``(3, 1)``
    (as ``cv2.Rodrigues`` returns). Translations are ``(3, 1)`` float64 in ``units``. The frames
    are kept: a pose ``T_base_gripper`` gives OpenCV's ``R_gripper2base, t_gripper2base``.
    """
    T = check_poses(poses, "poses").astype(np.float64)
    if T.ndim != 3:
        raise ValueError(f"poses must have shape (N, 4, 4), got {T.shape}.")
    s = _scale(units)
    if rotation == "matrix":
        Rs = [np.ascontiguousarray(R) for R in T[:, :3, :3]]
    elif rotation == "rodrigues":
        Rs = [w.reshape(3, 1) for w in rotation_vectors(T[:, :3, :3])]
    else:
        raise ValueError(f"rotation={rotation!r}: use 'matrix' or 'rodrigues'.")
    ts = [np.ascontiguousarray(t.reshape(3, 1) / s) for t in T[:, :3, 3]]
    return Rs, ts


def from_opencv(R_list, t_list, units: str = "m"):
    """Poses ``(N, 4, 4)`` (m) from OpenCV-style lists of rotations and translations.

    Each rotation is a 3x3 matrix or a Rodrigues vector (shape ``(3,)``, ``(3, 1)`` or ``(1, 3)``);
    each translation has 3 entries (in ``units``). Inverse of :func:`to_opencv`.
    """
    R_list, t_list = list(R_list), list(t_list)
    if len(R_list) != len(t_list):
        raise ValueError(
            f"{len(R_list)} rotations but {len(t_list)} translations: the lists must match."
        )
    if not R_list:
        raise ValueError("empty lists: no poses given.")
    s = _scale(units)
    T = np.zeros((len(R_list), 4, 4))
    for i, (R, t) in enumerate(zip(R_list, t_list, strict=True)):
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        if R.shape == (3, 3):
            T[i, :3, :3] = R
        elif R.size == 3 and R.ndim <= 2:
            T[i, :3, :3] = rodrigues_to_matrix(R.reshape(3))
        else:
            raise ValueError(
                f"rotation {i} has shape {R.shape}: expected a 3x3 matrix or a Rodrigues vector "
                "of 3 entries."
            )
        if t.size != 3:
            raise ValueError(f"translation {i} has shape {t.shape}: expected 3 entries.")
        T[i, :3, 3] = t.reshape(3) * s
        T[i, 3, 3] = 1.0
    return check_poses(T, "OpenCV poses")
