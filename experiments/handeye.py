"""The hand-eye trial of a sweep: draw a problem, solve it with every method, score it.

One trial (pure JAX, vmapped over a chunk, jit-compiled once per ``n_poses``):

1. key = ``fold_in(fold_in(PRNGKey(seed), cell), trial)``;
2. a problem of the seed's rig from :func:`hecal.synthetic.sample_problem` with the cell's noise
   (``noise_scale`` times each level), rotation range and translation range; a fraction
   ``outlier_fraction`` of the tracker poses (each independently) replaced by gross outliers
   ``B_i exp(xi)``, ``xi`` a uniformly random rotation and a 0.1 m random translation;
3. every hecal closed form (``AX = XB`` methods on consecutive relative motions, ``AX = ZB``
   methods on the absolute poses), optionally followed by the maximum-likelihood refinement of
   ``(X, Z)`` on the absolute poses (``hecal.ml.refine_fast``, the batched solver of the
   same ML problem as ``hecal.refine``, started from that closed form; for an ``AX = XB``
   method ``Z`` is started from :func:`z_from_x`);
4. errors against the truth: geodesic rotation error (rad) and translation error (m) of X and Z;
5. the Cramer-Rao bound at the true X, Z and poses (``hecal.crlb``): the traces of its rotation
   and translation blocks (rad^2, m^2), the floor of the mean squared error of any unbiased
   estimator.

The OpenCV peers (``cv2.calibrateHandEye`` / ``cv2.calibrateRobotWorldHandEye``) run in a Python
loop on exactly the measured poses of the same trials, returned by the same compiled call.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from hecal.lie import rotation_error, translation_error
from hecal.losses import _compose, _inv_rt, _mm, _split
from hecal.synthetic import random_pose, sample_problem

from .engine import chunk_arguments
from .spec import FACTORS, OPENCV_AXXB, OPENCV_AXZB, SweepSpec, available_methods

__all__ = ["HandEyeTask", "draw", "z_from_x", "opencv_estimate"]

_F = {k: i for i, k in enumerate(FACTORS)}


def draw(key, v, n: int, outliers: bool = True):
    """One trial's problem: ``(A, B, X, Z, A_true, B_true)`` for factor values ``v``.

    ``outliers=False`` (static) skips drawing the gross outliers, for sweeps whose outlier
    fraction is zero in every cell; the other draws are the same either way.
    """
    kp, ko, kb = jax.random.split(key, 3)
    s = v[_F["noise_scale"]]
    prob = sample_problem(
        kp,
        n,
        rot_range=v[_F["rot_range"]],
        trans_range=v[_F["trans_range"]],
        rot_A=s * v[_F["rot_A"]],
        trans_A=s * v[_F["trans_A"]],
        rot_B=s * v[_F["rot_B"]],
        trans_B=s * v[_F["trans_B"]],
    )
    if not outliers:
        return prob, jnp.zeros((), jnp.int32)
    outlier = jax.random.uniform(ko, (n,)) < v[_F["outlier_fraction"]]
    gross = _mm(prob.B, jax.vmap(lambda k: random_pose(k, jnp.pi, 0.1))(jax.random.split(kb, n)))
    B = jnp.where(outlier[:, None, None], gross, prob.B)
    return prob._replace(B=B), outlier.sum()


def z_from_x(A, B, X):
    """Least-squares ``Z`` given ``X`` from ``Z = A_i X B_i^-1``: chordal mean rotation, mean t."""
    # (R, t) products as broadcast sums: batched 4x4 matmuls are slow under vmap on CPU
    R_i, t_i = _compose(*_compose(*_split(A), *_split(X)), *_inv_rt(*_split(B)))
    M = R_i.sum(0)
    U, _, Vt = jnp.linalg.svd(M)
    d = jnp.sign(jnp.linalg.det(U @ Vt))
    R = U @ jnp.diag(jnp.array([1.0, 1.0, 1.0], dtype=M.dtype).at[2].set(d)) @ Vt
    return jnp.eye(4, dtype=A.dtype).at[:3, :3].set(R).at[:3, 3].set(t_i.mean(0))


def _closed_forms(A, B, axxb: tuple[str, ...], axzb: tuple[str, ...]):
    """``[(X, Z or None)]`` of every closed form, in the order ``axxb + axzb``."""
    from hecal import axxb as axxb_mod
    from hecal import axzb as axzb_mod
    from hecal import relative_motions

    out = []
    if axxb:
        Ar, Br = relative_motions(A, B, "consecutive")
        for m in axxb:
            out.append((axxb_mod.solve(Ar, Br, m), None))
    for m in axzb:
        out.append(tuple(axzb_mod.solve(A, B, m)))
    return out


def _refine_chunk(A, B, X0, Z0, noise):
    """ML refinement of ``(X, Z)`` on the absolute poses for a chunk: ``(X, Z, converged)``.

    Shapes: ``A, B (C, N, 4, 4)``, starts ``X0, Z0 (C, M, 4, 4)`` (M closed forms per trial).
    ``hecal.ml.refine_fast`` with its fixed first-order Hessian for every start; where that
    has not converged in 12 steps (gross outliers make the first-order model poor), the same
    solver with the Gauss-Newton Hessian recomputed at every step, from the same start, replaces
    it. The fallback is a branch at the chunk level (``lax.cond`` on "any identifiable member
    failed"), so chunks of clean trials never pay for the Jacobians; every member's result
    depends on its own data only (finished members are frozen), whatever else is in its chunk.
    """
    from hecal.ml import refine_fast

    per_start = (None, None, 0, 0, None)
    per_trial = (0, 0, 0, 0, 0)

    def solve(**kw):
        def one(A, B, X0, Z0, nz):
            e = refine_fast(A, B, X0, Z0, nz, **kw)
            return e.X, e.Z, e.converged, e.identifiable

        return jax.vmap(jax.vmap(one, per_start), per_trial)(A, B, X0, Z0, noise)

    Xf, Zf, okf, ident = solve()
    # an unidentifiable member (degenerate motions) converges under no Hessian: it keeps its
    # first-order iterate, reported not converged, and does not send its chunk to the fallback
    keep = okf | ~ident

    def fallback(_):
        Xg, Zg, okg, _ = solve(hessian="gauss_newton", max_steps=50)
        m = keep[..., None, None]
        return jnp.where(m, Xf, Xg), jnp.where(m, Zf, Zg), jnp.where(keep, okf, okg)

    return jax.lax.cond(jnp.all(keep), lambda _: (Xf, Zf, okf), fallback, None)


def _bound(A_true, B_true, X, Z, noise):
    """Traces of the rotation / translation blocks of the CRLB of X and of Z (jaxlie order)."""
    from hecal.bound import crlb_arrays

    d = jnp.diagonal(crlb_arrays(A_true, B_true, X, Z, noise).covariance)
    return d[3:6].sum(), d[0:3].sum(), d[9:12].sum(), d[6:9].sum()


def _noise(v):
    import hecal

    s = v[_F["noise_scale"]]
    return hecal.NoiseModel(
        rot_A=s * v[_F["rot_A"]],
        trans_A=s * v[_F["trans_A"]],
        rot_B=s * v[_F["rot_B"]],
        trans_B=s * v[_F["trans_B"]],
    )


@functools.cache
def batched_trial(
    n: int, axxb: tuple, axzb: tuple, refine: bool, bound: bool, draws: bool, outliers: bool = True
):
    """The compiled chunk function ``(seed_key, cells, trials, values) -> dict of arrays``.

    Three stages: the draw and the closed forms (vmapped per trial), the refinement of every
    start (a chunk-level function, see :func:`_refine_chunk`), the errors and the bound
    (vmapped per trial).
    """

    def start(seed_key, cell, trial, v):
        key = jax.random.fold_in(jax.random.fold_in(seed_key, cell), trial)
        prob, n_out = draw(key, v, n, outliers)
        ests = _closed_forms(prob.A, prob.B, axxb, axzb)
        if ests:
            X0 = jnp.stack([X for X, _ in ests])  # (M, 4, 4)
            Z0 = jnp.stack([z_from_x(prob.A, prob.B, X) if Z is None else Z for X, Z in ests])
        else:
            X0 = Z0 = jnp.zeros((0, 4, 4), prob.A.dtype)
        return prob, n_out, X0, Z0

    has_z = np.array([m not in axxb for m in axxb + axzb], bool)
    M = len(has_z)

    def score(prob, n_out, v, X0, Z0, ref):
        out = {}
        if M:
            stages = [(X0, Z0, jnp.asarray(has_z), jnp.full(M, -1, jnp.int8))]
            if ref is not None:
                Xr, Zr, ok = ref
                stages.append((Xr, Zr, jnp.ones(M, bool), ok.astype(jnp.int8)))
            cols = {k: [] for k in ("rot_err_X", "trans_err_X", "rot_err_Z", "trans_err_Z")}
            conv = []
            for X, Z, zmask, c in stages:
                cols["rot_err_X"].append(rotation_error(X, prob.X))
                cols["trans_err_X"].append(translation_error(X, prob.X))
                cols["rot_err_Z"].append(jnp.where(zmask, rotation_error(Z, prob.Z), jnp.nan))
                cols["trans_err_Z"].append(jnp.where(zmask, translation_error(Z, prob.Z), jnp.nan))
                conv.append(c)
            out = {k: jnp.stack(c, axis=-1) for k, c in cols.items()}  # (M, S)
            out["conv"] = jnp.stack(conv, axis=-1)
        out["n_outliers"] = n_out.astype(jnp.int32)
        if bound:
            out["crlb_rot_X"], out["crlb_trans_X"], out["crlb_rot_Z"], out["crlb_trans_Z"] = _bound(
                prob.A_true, prob.B_true, prob.X, prob.Z, _noise(v)
            )
        if draws:
            out.update(A=prob.A, B=prob.B, X=prob.X, Z=prob.Z)
        return out

    def chunk(seed_key, cells, trials, values):
        prob, n_out, X0, Z0 = jax.vmap(start, in_axes=(None, 0, 0, 0))(
            seed_key, cells, trials, values
        )
        ref = None
        if refine and M:
            # every start gets (X, Z) from the absolute-pose ML problem
            ref = _refine_chunk(prob.A, prob.B, X0, Z0, jax.vmap(_noise)(values))
        return jax.vmap(score)(prob, n_out, values, X0, Z0, ref)

    return jax.jit(chunk)


def opencv_estimate(A: np.ndarray, B: np.ndarray, method: str):
    """OpenCV's estimate of ``(X, Z)`` (``Z`` None for hand-eye methods) on our frames.

    ``A_i X = Z B_i`` with ``A_i = T_r_h``, ``B_i = T_c_e``. ``calibrateHandEye`` (eye-in-hand
    form ``T_b_g X T_c_t = const``): gripper2base = ``A_i``, target2cam = ``B_i^-1``, so its
    cam2gripper is our ``X``. ``calibrateRobotWorldHandEye`` (``T_c_w T_w_b = T_c_g T_g_b``):
    world2cam = ``A_i``, base2gripper = ``B_i``, so base2world is our ``X`` and gripper2cam our
    ``Z``.
    """
    import cv2

    def pose(R, t):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.ravel(t)
        return T

    if method in OPENCV_AXXB:
        Bi = np.linalg.inv(B)
        R, t = cv2.calibrateHandEye(
            list(A[:, :3, :3]),
            list(A[:, :3, 3:]),
            list(Bi[:, :3, :3]),
            list(Bi[:, :3, 3:]),
            method=getattr(cv2, OPENCV_AXXB[method]),
        )
        return pose(R, t), None
    Rx, tx, Rz, tz = cv2.calibrateRobotWorldHandEye(
        list(A[:, :3, :3]),
        list(A[:, :3, 3:]),
        list(B[:, :3, :3]),
        list(B[:, :3, 3:]),
        method=getattr(cv2, OPENCV_AXZB[method]),
    )
    return pose(Rx, tx), pose(Rz, tz)


def _np_rot_err(T1, T2):
    R = T1[:3, :3].T @ T2[:3, :3]
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.arctan2(s, c))


class HandEyeTask:
    """Hand-eye sweep task for the engine: output variables, coordinates, chunk computation."""

    def __init__(self, spec: SweepSpec):
        axxb_all, _ = available_methods()
        self.axxb = tuple(m for m in spec.methods if m in axxb_all)
        self.axzb = tuple(m for m in spec.methods if m not in axxb_all)
        self.cv = tuple(spec.opencv)
        self.stages = spec.stages
        self.refine = "refined" in self.stages
        self.bound = spec.bound
        self.seed = spec.seed
        self.outliers = any(float(c["outlier_fraction"]) > 0 for c in spec.cells())
        self.methods = self.axxb + self.axzb + tuple(f"opencv_{m}" for m in self.cv)
        self.coords = {"solver": list(self.methods), "stage": list(self.stages)}

    def variables(self):
        f8 = np.dtype("float64")
        ms = ("solver", "stage")  # not "method": DataArray.sel(method=...) is taken
        v = {
            "rot_err_X": (ms, f8, {"units": "rad", "long_name": "rotation error of X"}),
            "trans_err_X": (ms, f8, {"units": "m", "long_name": "translation error of X"}),
            "rot_err_Z": (ms, f8, {"units": "rad", "long_name": "rotation error of Z"}),
            "trans_err_Z": (ms, f8, {"units": "m", "long_name": "translation error of Z"}),
            "converged": (
                ms,
                np.dtype("int8"),
                {"long_name": "refinement converged (1), not (0), not applicable (-1)"},
            ),
            "n_outliers": ((), np.dtype("int32"), {"long_name": "gross outliers among B"}),
        }
        if self.bound:
            for k, u in (
                ("rot_X", "rad^2"),
                ("trans_X", "m^2"),
                ("rot_Z", "rad^2"),
                ("trans_Z", "m^2"),
            ):
                v[f"crlb_{k}"] = ((), f8, {"units": u, "long_name": f"trace of the CRLB block {k}"})
        return v

    def launch(self, cells, trials, values, n: int, device=None):
        fn = batched_trial(
            n, self.axxb, self.axzb, self.refine, self.bound, bool(self.cv), self.outliers
        )
        return fn(*chunk_arguments(self.seed, cells, trials, values, device))

    def finish(self, handle) -> dict[str, np.ndarray]:
        res = {k: np.asarray(v) for k, v in jax.device_get(handle).items()}
        C = len(res["n_outliers"])
        M, S = len(self.methods), len(self.stages)
        n_ours = len(self.axxb) + len(self.axzb)
        out = {
            k: np.full((C, M, S), np.nan)
            for k in ("rot_err_X", "trans_err_X", "rot_err_Z", "trans_err_Z")
        }
        out["converged"] = np.full((C, M, S), -1, np.int8)
        if n_ours:
            for k in ("rot_err_X", "trans_err_X", "rot_err_Z", "trans_err_Z"):
                out[k][:, :n_ours] = res[k]
            out["converged"][:, :n_ours] = res["conv"]
        if self.cv:
            A = res["A"].astype(np.float64)
            B = res["B"].astype(np.float64)
            for i in range(C):
                for j, m in enumerate(self.cv):
                    X, Z = opencv_estimate(A[i], B[i], m)
                    col = n_ours + j
                    out["rot_err_X"][i, col, 0] = _np_rot_err(X, res["X"][i])
                    out["trans_err_X"][i, col, 0] = np.linalg.norm(X[:3, 3] - res["X"][i][:3, 3])
                    if Z is not None:
                        out["rot_err_Z"][i, col, 0] = _np_rot_err(Z, res["Z"][i])
                        out["trans_err_Z"][i, col, 0] = np.linalg.norm(
                            Z[:3, 3] - res["Z"][i][:3, 3]
                        )
        out["n_outliers"] = res["n_outliers"]
        if self.bound:
            for k in ("crlb_rot_X", "crlb_trans_X", "crlb_rot_Z", "crlb_trans_Z"):
                out[k] = res[k].astype(np.float64)
        return out
