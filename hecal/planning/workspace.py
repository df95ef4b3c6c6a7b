r"""Candidate robot poses for pose planning: a small workspace, what the tracker sees, and why
each rejected pose is rejected.

A :class:`Workspace` is a nominal gripper pose ``T_base_nominal`` (m), a cone of orientations about
it and a translation box:

    T_base_gripper = [[R_nom exp([w]_x), p_nom + t], [0, 1]],
    |w| <= max_angle,  |t_i| <= half_extent_i,

so the gripper turns about its own axes by at most ``max_angle`` (rad) and its origin moves within a
box aligned with the base's axes. :func:`candidate_poses` draws the vertices of that set (the
identity and ``max_angle`` about each of the gripper's axes and the four body diagonals, both ways,
at the centre and the eight corners of the box: optimal designs sit on the boundary) and uniform
interior samples.

Every candidate then passes, or is refused with the reason in words:

* **visibility** (:class:`TrackerView`, eye-to-hand: the tracker fixed at ``T_base_cam``, the
  marker at ``T_gripper_target`` on the gripper): the marker's origin inside the measurement
  volume, a cone about the tracker's viewing axis between ``near`` and ``far`` (m), and the
  marker's normal within ``max_facing`` (rad) of the line to the tracker;
* **reachability**: a callable that maps the poses ``(M, 4, 4)`` to one reason per pose, ``""``
  where the robot reaches it within its joint limits. hecal has no robot model: dynid's
  ``dynid.dynamics.ik.Reachability`` (damped least-squares inverse kinematics with the joint limits
  of a ``dynid.Robot``, e.g. the TX90) is one.

The measurement volume of an NDI Polaris is a truncated pyramid; the cone here is a simpler
stand-in (``TrackerView.polaris_like`` takes near 0.95 m, far 2.4 m, 25 deg, markers facing
within 60 deg: check the volume and marker specifications of the actual tracker).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence

import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float

from robocal import lie
from robocal.se3 import numpy_inverse

__all__ = [
    "Workspace",
    "TrackerView",
    "Candidates",
    "candidate_poses",
    "vertex_rotations",
    "workspace_from_dict",
]

#: a reachability filter: robot poses (M, 4, 4) -> one reason per pose ("" = reachable)
Reachability = Callable[[np.ndarray], Sequence[str]]


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a nonzero 3-vector, got {v.tolist()}.")
    return v / np.linalg.norm(v)


class Workspace(eqx.Module):
    """A nominal gripper pose with a cone of orientations and a translation box about it.

    Attributes:
        T_base_nominal: ``(4, 4)`` nominal ``T_base_gripper`` (m).
        max_angle: largest rotation of the gripper about its own axes (rad).
        half_extent: ``(3,)`` half-sides of the translation box along the base's axes (m).
    """

    T_base_nominal: Float[np.ndarray, "4 4"]
    max_angle: float
    half_extent: Float[np.ndarray, " 3"]

    def __init__(self, T_base_nominal, max_angle: float, half_extent):
        self.T_base_nominal = lie.check_poses(T_base_nominal, "T_base_nominal").astype(np.float64)
        self.max_angle = float(max_angle)
        self.half_extent = np.broadcast_to(np.asarray(half_extent, np.float64), (3,)).copy()

    def __check_init__(self):
        if self.T_base_nominal.shape != (4, 4):
            raise ValueError(f"T_base_nominal: one pose (4, 4), got {self.T_base_nominal.shape}.")
        if not 0 <= self.max_angle <= np.pi:
            raise ValueError(
                f"max_angle = {self.max_angle} rad; give the cone's half-angle in radians in "
                "[0, pi] (np.deg2rad(10) for 10 deg)."
            )
        if np.any(self.half_extent < 0) or np.any(self.half_extent > 2.0):
            raise ValueError(
                f"half_extent = {self.half_extent.tolist()} m: the half-sides of the translation "
                "box in metres, >= 0 (0.05 for +-5 cm; was it given in mm?)."
            )


class TrackerView(eqx.Module):
    """Where a fixed tracker sees a marker on the gripper (eye-to-hand); see the module docstring.

    Attributes:
        T_base_cam: the tracker in the robot base (``Z`` of eye-to-hand, prior), m.
        T_gripper_target: the marker on the gripper (``X``, prior), m.
        near, far: the measurement volume along the viewing axis (m).
        half_angle: the volume's half-angle about the viewing axis (rad).
        max_facing: largest angle between the marker's normal and the line to the tracker (rad).
        view_axis: the viewing axis in the tracker's frame (unit; ``+z`` by default).
        normal: the marker's normal in its own frame (unit; ``+z`` by default).
    """

    T_base_cam: Float[np.ndarray, "4 4"]
    T_gripper_target: Float[np.ndarray, "4 4"]
    near: float
    far: float
    half_angle: float
    max_facing: float
    view_axis: Float[np.ndarray, " 3"]
    normal: Float[np.ndarray, " 3"]

    def __init__(
        self,
        T_base_cam,
        T_gripper_target,
        near: float,
        far: float,
        half_angle: float,
        max_facing: float,
        view_axis=(0.0, 0.0, 1.0),
        normal=(0.0, 0.0, 1.0),
    ):
        self.T_base_cam = lie.check_poses(T_base_cam, "T_base_cam").astype(np.float64)
        self.T_gripper_target = lie.check_poses(T_gripper_target, "T_gripper_target").astype(
            np.float64
        )
        self.near, self.far = float(near), float(far)
        self.half_angle, self.max_facing = float(half_angle), float(max_facing)
        self.view_axis = _unit(view_axis, "view_axis")
        self.normal = _unit(normal, "normal")

    def __check_init__(self):
        if not 0 <= self.near < self.far:
            raise ValueError(
                f"near = {self.near} m, far = {self.far} m: the measurement volume needs "
                "0 <= near < far (metres)."
            )
        for name in ("half_angle", "max_facing"):
            v = getattr(self, name)
            if not 0 < v <= np.pi:
                raise ValueError(
                    f"{name} = {v}: an angle in radians in (0, pi] (np.deg2rad(60) for 60 deg)."
                )

    @classmethod
    def polaris_like(cls, T_base_cam, T_gripper_target, **kw) -> TrackerView:
        """A Polaris-like volume (module docstring): near 0.95 m, far 2.4 m, 25 deg, markers
        facing within 60 deg; keywords override."""
        args = dict(near=0.95, far=2.4, half_angle=np.deg2rad(25.0), max_facing=np.deg2rad(60.0))
        args.update(kw)
        return cls(T_base_cam, T_gripper_target, **args)

    def reasons(self, T_base_gripper: Float[np.ndarray, "M 4 4"]) -> list[str]:
        """Why each pose's marker is not visible (``""`` where it is)."""
        T_ct = numpy_inverse(self.T_base_cam) @ np.asarray(T_base_gripper) @ self.T_gripper_target
        p = T_ct[:, :3, 3]
        dist = np.linalg.norm(p, axis=1)
        depth = p @ self.view_axis
        off = np.degrees(np.arccos(np.clip(depth / np.maximum(dist, 1e-12), -1, 1)))
        n_cam = T_ct[:, :3, :3] @ self.normal
        facing = np.degrees(
            np.arccos(np.clip(np.sum(n_cam * -p, 1) / np.maximum(dist, 1e-12), -1, 1))
        )
        out = []
        for d, o, f in zip(depth, off, facing, strict=True):
            if not self.near <= d <= self.far:
                out.append(
                    f"not visible: the marker is {d:.3f} m along the tracker's axis, outside "
                    f"[{self.near:.3g}, {self.far:.3g}] m"
                )
            elif o > np.degrees(self.half_angle):
                out.append(
                    f"not visible: the marker is {o:.1f} deg off the tracker's axis "
                    f"(> {np.degrees(self.half_angle):.3g} deg)"
                )
            elif f > np.degrees(self.max_facing):
                out.append(
                    f"not visible: the marker faces {f:.1f} deg away from the tracker "
                    f"(> {np.degrees(self.max_facing):.3g} deg)"
                )
            else:
                out.append("")
        return out


class Candidates(eqx.Module):
    """Generated poses, those that passed, and why each of the others did not.

    Attributes:
        T_base_gripper: ``(M, 4, 4)`` the accepted candidates (m), for ``hecal.plan_poses``.
        generated: ``(K, 4, 4)`` every generated pose.
        accepted: ``(K,)`` which of them passed.
        reasons: ``K`` strings, ``""`` for the accepted, else why (``"not visible: ..."``,
            ``"joint limit: ..."``, ``"unreachable: ..."``).
    """

    T_base_gripper: Float[np.ndarray, "M 4 4"]
    generated: Float[np.ndarray, "K 4 4"]
    accepted: Bool[np.ndarray, " K"]
    reasons: tuple[str, ...] = eqx.field(static=True)

    def summary(self) -> str:
        """Counts of accepted and rejected poses, by kind of reason."""
        kinds = Counter(r.split(":")[0] for r in self.reasons if r)
        rej = ", ".join(f"{v} {k}" for k, v in sorted(kinds.items()))
        return f"{int(self.accepted.sum())} of {len(self.reasons)} candidates accepted" + (
            f"; rejected: {rej}" if rej else ""
        )


def vertex_rotations(max_angle: float) -> Float[np.ndarray, "15 3"]:
    """Rotation vectors of the cone's vertices: zero, and ``max_angle`` about +-x, +-y, +-z and
    the four body diagonals both ways (rad)."""
    axes = [np.eye(3)[k] * s for k in range(3) for s in (1, -1)]
    axes += [
        np.array([a, b, 1.0]) / np.sqrt(3) * s for a in (1, -1) for b in (1, -1) for s in (1, -1)
    ]
    return np.vstack([np.zeros(3), max_angle * np.asarray(axes)])


def _box_vertices(half: np.ndarray) -> np.ndarray:
    corners = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], float)
    return np.vstack([np.zeros(3), corners * half])


def candidate_poses(
    workspace: Workspace,
    view: TrackerView | None = None,
    reachable: Reachability | None = None,
    n_random: int = 400,
    seed: int = 0,
) -> Candidates:
    """Candidate robot poses of ``workspace`` that the tracker sees and the robot reaches.

    ``workspace``: the nominal pose, cone and box (module docstring).
    ``view``: the tracker's visibility model (``None``: not checked).
    ``reachable``: a reachability filter, poses ``(M, 4, 4)`` -> one reason per pose (``""``:
    reachable), e.g. ``dynid.dynamics.ik.Reachability(dynid.models.tx90(), q_nominal)``
    (``None``: not checked; hecal has no robot model).
    ``n_random``: interior samples beside the 135 vertices: rotation vectors uniform in the
    ball of radius ``max_angle``, translations uniform in the box.
    ``seed``: of the interior samples (numpy ``default_rng``).

    Returns :class:`Candidates`; every rejected pose has its reasons (visibility first, then
    reachability, joined by ``"; "``).
    """
    from scipy.spatial.transform import Rotation

    if not isinstance(n_random, int | np.integer) or n_random < 0:
        raise ValueError(f"n_random must be an int >= 0, got {n_random!r}.")
    rng = np.random.default_rng(seed)
    w_v, t_v = vertex_rotations(workspace.max_angle), _box_vertices(workspace.half_extent)
    w = np.repeat(w_v, len(t_v), axis=0)
    t = np.tile(t_v, (len(w_v), 1))
    u = rng.normal(size=(n_random, 3))
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    r = workspace.max_angle * rng.uniform(size=(n_random, 1)) ** (1 / 3)  # uniform in the ball
    w = np.vstack([w, u * r])
    t = np.vstack([t, rng.uniform(-1, 1, (n_random, 3)) * workspace.half_extent])
    T = np.tile(np.eye(4), (len(w), 1, 1))
    T[:, :3, :3] = workspace.T_base_nominal[:3, :3] @ Rotation.from_rotvec(w).as_matrix()
    T[:, :3, 3] = workspace.T_base_nominal[:3, 3] + t
    reasons = [[] for _ in range(len(T))]
    if view is not None:
        for k, why in enumerate(view.reasons(T)):
            if why:
                reasons[k].append(why)
    if reachable is not None:
        why_all = list(reachable(T))
        if len(why_all) != len(T):
            raise ValueError(
                f"the reachability filter returned {len(why_all)} reasons for {len(T)} poses; "
                "it must return one string per pose ('' where the pose is reachable)."
            )
        for k, why in enumerate(why_all):
            if why:
                reasons[k].append(why)
    joined = tuple("; ".join(r) for r in reasons)
    accepted = np.array([not r for r in joined])
    return Candidates(T_base_gripper=T[accepted], generated=T, accepted=accepted, reasons=joined)


def workspace_from_dict(doc: dict, T_gripper_target=None, T_base_cam=None):
    """The workspace file of ``hecal plan`` / ``python -m experiments candidates`` (JSON; m, deg,
    mm as named):

    ``{"T_base_nominal": 4x4 (m), "max_angle_deg": 10, "half_extent_mm": 50 or [x, y, z],
    "tracker": {"near_m": 0.95, "far_m": 2.4, "half_angle_deg": 25, "max_facing_deg": 60,
    "view_axis": [0, 0, 1], "normal": [0, 0, 1]}, "n_random": 400, "seed": 0}``

    ``"tracker"`` is optional (no visibility check without it) and needs the prior ``X``
    (``T_gripper_target``) and ``Z`` (``T_base_cam``). ``T_base_nominal`` may be missing when
    the caller computes it (``python -m experiments candidates`` from ``"q_nominal"``): pass it in
    ``doc``.

    Returns ``(Workspace, TrackerView or None, {"n_random": ..., "seed": ...})``.
    """
    known = {"T_base_nominal", "q_nominal", "max_angle_deg", "half_extent_mm", "tracker"}
    known |= {"n_random", "seed", "frame"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ValueError(f"workspace: unknown keys {unknown}; expected some of {sorted(known)}.")
    for key in ("T_base_nominal", "max_angle_deg", "half_extent_mm"):
        if key not in doc:
            raise ValueError(
                f"workspace: {key!r} is missing (T_base_nominal: the nominal gripper pose, 4x4 "
                "in m; max_angle_deg: the cone's half-angle; half_extent_mm: the box)."
            )
    ws = Workspace(
        np.asarray(doc["T_base_nominal"], float),
        np.deg2rad(float(doc["max_angle_deg"])),
        np.asarray(doc["half_extent_mm"], float) / 1e3,
    )
    view = None
    if "tracker" in doc:
        tr = dict(doc["tracker"])
        if T_gripper_target is None or T_base_cam is None:
            raise ValueError("workspace: the tracker's visibility needs the prior X and Z.")
        keys = {"near_m", "far_m", "half_angle_deg", "max_facing_deg", "view_axis", "normal"}
        if set(tr) - keys:
            raise ValueError(f"workspace.tracker: unknown keys {sorted(set(tr) - keys)}.")
        base = TrackerView.polaris_like(T_base_cam, T_gripper_target)
        view = TrackerView(
            T_base_cam,
            T_gripper_target,
            near=tr.get("near_m", base.near),
            far=tr.get("far_m", base.far),
            half_angle=np.deg2rad(tr.get("half_angle_deg", np.rad2deg(base.half_angle))),
            max_facing=np.deg2rad(tr.get("max_facing_deg", np.rad2deg(base.max_facing))),
            view_axis=tr.get("view_axis", (0.0, 0.0, 1.0)),
            normal=tr.get("normal", (0.0, 0.0, 1.0)),
        )
    return ws, view, {"n_random": int(doc.get("n_random", 400)), "seed": int(doc.get("seed", 0))}
