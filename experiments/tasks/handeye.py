"""The hand-eye trial of a sweep: draw a problem, solve it with every method, score it.

One trial (pure JAX, vmapped over a chunk, jit-compiled once per ``n_poses``):

1. key = ``fold_in(fold_in(PRNGKey(seed), cell), trial)``;
2. a problem of the seed's rig from :func:`hecal.batch.sample_problem` with the cell's
   noise (``noise_scale`` times each level), rotation range and translation range; a fraction
   ``outlier_fraction`` of the tracker poses (each independently) replaced by gross outliers ``B_i
   exp(xi)``, ``xi`` a uniformly random rotation and a 0.1 m random translation;
3. every hecal closed form (``AX = XB`` methods on all ``N (N - 1) / 2`` motion pairs, the pairs
   OpenCV uses, so that the two are compared like for like; ``AX = ZB``
   methods on the absolute poses), optionally followed by the maximum-likelihood refinement of
   ``(X, Z)`` on the absolute poses (``hecal.batch.refine_fast``, the batched solver of the
   same ML problem as ``hecal.calibrate``, started from that closed form; for an ``AX = XB``
   method ``Z`` is started from ``hecal.batch.z_from_x``);
4. errors against the truth: geodesic rotation error (rad) and translation error (m) of X and Z;
5. the Cramer-Rao bound at the true X, Z and poses (``hecal.crlb``): the traces of its rotation
   and translation blocks (rad^2, m^2), the floor of the mean squared error of any unbiased
   estimator.

The OpenCV peers (``cv2.calibrateHandEye`` / ``cv2.calibrateRobotWorldHandEye``) run in a Python
loop on exactly the measured poses of the same trials, returned by the same compiled call.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments.opencv import OPENCV_AXXB, OPENCV_AXZB
from experiments.opencv import estimate as opencv_estimate
from experiments.task import (
    Factor,
    SweepSpec,
    Task,
    check_sweep,
    check_value,
    chunk_arguments,
    register,
    table_items,
    task_class,
)
from hecal.batch import (
    closed_forms,
    crlb_arrays,
    random_pose,
    refine_batch,
    sample_problem,
    z_from_x,
)
from robocal.lie import rotation_error, translation_error
from robocal.se3 import mm

__all__ = ["FACTORS", "HandEyeTask", "available_methods", "draw", "opencv_estimate"]

# The hand-eye factors: name -> (default, low, high, kind); bounds inclusive.
FACTORS: dict[str, Factor] = {
    "rot_A": (0.0, 0.0, 0.5, "float"),  # rad, robot rotation noise (std per axis)
    "trans_A": (0.0, 0.0, 0.1, "float"),  # m, robot translation noise
    "rot_B": (0.0, 0.0, 0.5, "float"),  # rad, tracker rotation noise
    "trans_B": (0.0, 0.0, 0.1, "float"),  # m, tracker translation noise
    "noise_scale": (1.0, 0.0, 1000.0, "float"),  # multiplies the four noise levels
    "n_poses": (20, 3, 100_000, "int"),  # poses per problem
    "rot_range": (0.5, 1e-4, math.pi, "float"),  # rad, max rotation of a pose about the nominal
    "trans_range": (0.2, 0.0, 2.0, "float"),  # m, half side of the translation cube
    "outlier_fraction": (0.0, 0.0, 0.5, "float"),  # fraction of tracker poses replaced
}
# keys of a sub-sweep table of a hand-eye spec ([dynid_sweep], [timing_sweep])
_SUB_SWEEP_KEYS = {"trials", "chunk_size", "design", "baseline", "sweep"}


def available_methods() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(hecal.batch.AXXB_METHODS, hecal.batch.AXZB_METHODS)``: the closed forms a sweep may
    name."""
    from hecal.batch import AXXB_METHODS, AXZB_METHODS

    return tuple(AXXB_METHODS), tuple(AXZB_METHODS)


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
    gross = mm(prob.B, jax.vmap(lambda k: random_pose(k, jnp.pi, 0.1))(jax.random.split(kb, n)))
    B = jnp.where(outlier[:, None, None], gross, prob.B)
    return prob._replace(B=B), outlier.sum()


def _bound(A_true, B_true, X, Z, noise):
    """Traces of the rotation / translation blocks of the CRLB of X and of Z (jaxlie order)."""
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
    start (``hecal.batch.refine_batch``, with its Gauss-Newton fallback), the errors and the
    bound (vmapped per trial).
    """

    def start(seed_key, cell, trial, v):
        key = jax.random.fold_in(jax.random.fold_in(seed_key, cell), trial)
        prob, n_out = draw(key, v, n, outliers)
        ests = closed_forms(prob.A, prob.B, axxb, axzb, _noise(v))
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
            est = refine_batch(prob.A, prob.B, X0, Z0, jax.vmap(_noise)(values))
            ref = (est.X, est.Z, est.converged)
        return jax.vmap(score)(prob, n_out, values, X0, Z0, ref)

    return jax.jit(chunk)


def _sub_sweep_items(d: dict | None, table: str):
    """A sub-sweep table (``[dynid_sweep]``, ``[timing_sweep]``) as hashable items (its
    ``baseline`` and ``sweep`` tuples of (factor, value) / (factor, values))."""
    if d is None:
        return ()
    if not isinstance(d, dict):
        raise ValueError(f"{table} must be a table (trials, design, [{table}.sweep]), got {d!r}.")
    items = [(k, v) for k, v in d.items() if k not in ("baseline", "sweep")]
    if "baseline" in d:
        items.append(("baseline", table_items(d["baseline"], f"{table}.baseline")))
    items.append(("sweep", table_items(d.get("sweep", {}), f"{table}.sweep", sequence=True)))
    return tuple(items)


def _sub_sweep_dict(items) -> dict:
    """The plain dict of :func:`_sub_sweep_items`'s items (what the spec's TOML holds)."""
    d = {k: v for k, v in items if k not in ("baseline", "sweep")}
    ds = dict(items)
    if "baseline" in ds:
        d["baseline"] = dict(ds["baseline"])
    d["sweep"] = {k: list(v) for k, v in ds.get("sweep", ())}
    return d


def _quick_sub_sweep(items, trials: int = 2) -> dict:
    """The quick version of a sub-sweep: at most ``trials`` trials and 2 values per factor."""
    d = _sub_sweep_dict(items)
    d["trials"] = min(int(d.get("trials", 4)), trials)
    d["chunk_size"] = min(int(d.get("chunk_size", 4)), 4)
    d["sweep"] = {k: [v[0], v[-1]] if len(v) > 1 else list(v) for k, v in d["sweep"].items()}
    return d


def _np_rot_err(T1, T2):
    R = T1[:3, :3].T @ T2[:3, :3]
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.arctan2(s, c))


@register
class HandEyeTask(Task):
    """Hand-eye sweep task: its factors and spec keys; output variables, coordinates, chunks.

    A hand-eye spec may carry the dynid part of the same study: the ``[dynid]`` table (factors of
    the dynid task) and a ``[dynid_sweep]`` (:meth:`experiments.spec.SweepSpec.dynid_sweep_spec`);
    and a clock sweep, ``[timing_sweep]`` (:meth:`experiments.spec.SweepSpec.timing_sweep_spec`).
    """

    kind = "handeye"
    factor_table = FACTORS
    keys = ("methods", "opencv", "refine", "bound", "dynid", "dynid_sweep", "timing_sweep")

    @classmethod
    def spec_fields(cls, d: dict[str, Any]) -> dict[str, Any]:
        methods = d.get("methods", ())
        if methods == "all" or methods == ["all"]:
            axxb, axzb = available_methods()
            methods = (*axxb, *axzb)
        opencv = d.get("opencv", ())
        if opencv == "all" or opencv == ["all"]:
            opencv = (*OPENCV_AXXB, *OPENCV_AXZB)
        refine = d.get("refine", (False,))
        if isinstance(refine, bool):
            refine = (refine,)
        for key, val in (("methods", methods), ("opencv", opencv), ("refine", refine)):
            if isinstance(val, str) or not isinstance(val, list | tuple):
                raise ValueError(f"{key} = {val!r}: expected a list.")
        return dict(
            methods=tuple(methods),
            opencv=tuple(opencv),
            refine=tuple(refine),
            bound=d.get("bound", False),
            dynid=table_items(d.get("dynid"), "dynid"),
            dynid_sweep=_sub_sweep_items(d.get("dynid_sweep"), "dynid_sweep"),
            timing_sweep=_sub_sweep_items(d.get("timing_sweep"), "timing_sweep"),
        )

    @classmethod
    def spec_dict(cls, spec: SweepSpec, common: dict[str, Any]) -> dict[str, Any]:
        d = {
            **common,
            "methods": list(spec.methods),
            "opencv": list(spec.opencv),
            "refine": list(spec.refine),
            "bound": spec.bound,
            "baseline": dict(spec.baseline),
            "sweep": {k: list(v) for k, v in spec.sweep},
        }
        if spec.dynid:
            d["dynid"] = dict(spec.dynid)
        if spec.dynid_sweep:
            d["dynid_sweep"] = _sub_sweep_dict(spec.dynid_sweep)
        if spec.timing_sweep:
            d["timing_sweep"] = _sub_sweep_dict(spec.timing_sweep)
        return d

    @classmethod
    def validate(cls, spec: SweepSpec) -> None:
        s = spec
        for k, v in s.baseline:
            if k not in FACTORS:
                raise ValueError(
                    f"baseline: unknown factor {k!r}. Known factors: {', '.join(FACTORS)}."
                )
            check_value("baseline", k, v, FACTORS[k])
        for k, values in s.sweep:
            if k not in FACTORS:
                raise ValueError(
                    f"sweep: unknown factor {k!r}. Known factors: {', '.join(FACTORS)}."
                )
            check_sweep(k, values, FACTORS)
        dynid_factors = task_class("dynid").factor_table
        for k, v in s.dynid:
            if k not in dynid_factors:
                raise ValueError(
                    f"dynid: unknown factor {k!r}. Known factors: {', '.join(dynid_factors)}."
                )
            check_value("dynid", k, v, dynid_factors[k])
        if not s.refine or any(not isinstance(r, bool) for r in s.refine):
            raise ValueError(f"refine = {list(s.refine)!r}: expected a list of true / false.")
        if not isinstance(s.bound, bool):
            raise ValueError(f"bound = {s.bound!r}: expected true or false.")
        if s.methods:
            axxb, axzb = available_methods()
            known = set(axxb) | set(axzb)
            if not known:
                raise ValueError(
                    "methods: hecal offers no closed-form solver yet (hecal.batch.AXXB_METHODS is "
                    "missing); use opencv peers only or update hecal."
                )
            for m in s.methods:
                if m not in known:
                    raise ValueError(
                        f"methods: unknown method {m!r}. Known: {', '.join(sorted(known))}."
                    )
            if len(set(s.methods)) != len(s.methods):
                raise ValueError(f"methods = {list(s.methods)}: a method is listed twice.")
        for m in s.opencv:
            if m not in OPENCV_AXXB and m not in OPENCV_AXZB:
                raise ValueError(
                    f"opencv: unknown OpenCV method {m!r}. Known: "
                    f"{', '.join([*OPENCV_AXXB, *OPENCV_AXZB])}."
                )
        if len(set(s.opencv)) != len(s.opencv):
            raise ValueError(f"opencv = {list(s.opencv)}: a method is listed twice.")
        if not s.methods and not s.opencv:
            raise ValueError("methods and opencv are both empty: name at least one method to run.")
        if True in s.refine and not s.methods:
            raise ValueError(
                "refine = true needs at least one hecal method to start from (methods)."
            )
        for table, sub in (("dynid_sweep", s.dynid_sweep), ("timing_sweep", s.timing_sweep)):
            if not sub:
                continue
            # a dynid sweep's baseline is the [dynid] table; a timing sweep has its own
            known = _SUB_SWEEP_KEYS - ({"baseline"} if table == "dynid_sweep" else set())
            unknown = set(dict(sub)) - known
            if unknown:
                raise ValueError(
                    f"{table}: unknown key(s) {', '.join(sorted(unknown))}. Known keys: "
                    f"{', '.join(sorted(known))} (factor values go in [{table}.sweep])."
                )
            try:
                getattr(s, f"{table}_spec")()
            except ValueError as e:
                raise ValueError(f"{table}: {e}") from None

    @classmethod
    def shape(cls, cell: dict[str, Any]) -> int:
        """``n_poses``, the only hand-eye factor that changes array shapes."""
        return int(cell["n_poses"])

    @classmethod
    def quick(cls, spec: SweepSpec) -> SweepSpec:
        """At most 6 trials, Park and Shah where listed, 2 values per factor, 12 poses; the
        ``[dynid]`` table and ``[dynid_sweep]`` as the dynid task's quick version, the
        ``[timing_sweep]`` as the timing task's."""
        dynid_task = task_class("dynid")
        sweep = {}
        for k, v in spec.sweep:
            sweep[k] = [v[0], v[-1]] if len(v) > 1 else list(v)
        base = dict(spec.baseline)
        if "n_poses" in sweep:
            sweep["n_poses"] = sorted({min(int(n), 12) for n in sweep["n_poses"]})
        base["n_poses"] = min(int(spec.baseline_values["n_poses"]), 12)
        if "n_poses" in sweep and base["n_poses"] not in sweep["n_poses"]:
            sweep["n_poses"] = sorted({*sweep["n_poses"], base["n_poses"]})
        dyn = dynid_task.quick_baseline(dict(spec.dynid), spec.dynid_values)
        extra = {}
        for table in ("dynid_sweep", "timing_sweep"):
            if getattr(spec, table):
                extra[table] = _quick_sub_sweep(getattr(spec, table))
        if spec.timing_sweep:  # the timing task's quick streams
            quick = task_class("timing").quick(spec.timing_sweep_spec())
            extra["timing_sweep"]["baseline"] = dict(quick.baseline)
            extra["timing_sweep"]["sweep"] = {k: list(v) for k, v in quick.sweep}
        # Few solvers (compile time dominates small runs): Park and Shah where listed.
        ours = [m for m in ("park", "shah") if m in spec.methods] or list(spec.methods[:1])
        peers = [m for m in ("park", "shah") if m in spec.opencv] or list(spec.opencv[:1])
        return spec.replace(
            methods=ours,
            opencv=peers,
            name=spec.name + "_quick",
            trials=min(spec.trials, 6),
            chunk_size=min(spec.chunk_size, 8),
            sweep=sweep,
            baseline=base,
            dynid=dyn,
            **extra,
        )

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
