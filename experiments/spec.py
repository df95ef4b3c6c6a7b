"""The sweep specification: factors, methods, trials, seed; validated before anything runs.

A specification is a frozen dataclass (:class:`SweepSpec`), read from TOML with
:func:`load_spec` / :func:`spec_from_dict` or built in Python. Units are SI (rad, m); no reader
guesses degrees. A TOML file looks like::

    name = "my_study"
    seed = 0
    trials = 200            # trials per cell
    chunk_size = 64         # trials per compiled batch (results do not depend on it)
    design = "one_at_a_time"  # or "grid"
    methods = ["park", "shah"]        # hecal.AXXB_METHODS / hecal.AXZB_METHODS, or "all"
    opencv = ["park", "shah"]         # peers run on the same draws (OPENCV_AXXB / OPENCV_AXZB)
    refine = [false, true]            # closed form alone, and followed by ML refinement
    bound = true                      # Cramer-Rao bound of every trial (hecal.crlb)

    [baseline]                        # value of every factor in the reference cell
    rot_B = 0.0005
    n_poses = 20

    [sweep]                           # factors that vary, with their values
    rot_range = [0.05, 0.1, 0.3]

Designs: ``"grid"`` is the Cartesian product of every swept factor (the baseline value of a factor
not swept); ``"one_at_a_time"`` is the baseline cell plus, for each swept factor, the cells where
only that factor departs from the baseline. ``noise_scale`` multiplies all four noise levels.
Outliers: a fraction of the tracker poses is replaced by gross outliers (uniform random rotation
error, 0.1 m translation error).

The optional ``[dynid]`` table holds the controller-log impairments of the identification part of
the default study (see :data:`DYNID_FACTORS`).

Dynid sweeps. ``kind = "dynid"`` makes the factors of ``[baseline]`` / ``[sweep]`` the dynid
impairments (:data:`DYNID_FACTORS`; same designs, trials, seed, chunks) and the task the TX90
identification of :mod:`experiments.dynid_task`; ``methods`` / ``opencv`` / ``refine`` / ``bound``
/ ``[dynid]`` do not apply there. The excitation is designed once per sweep, so its factors
(:data:`EXCITATION_FACTORS`) go in ``[baseline]`` only::

    kind = "dynid"
    name = "dynid_impairments"
    seed = 0
    trials = 8
    chunk_size = 4

    [baseline]
    noise_tau = 0.5

    [sweep]
    noise_tau = [0.1, 0.5, 2.0]
    jitter = [0.0, 0.002]

A hand-eye specification may carry the dynid sweep of the same study in ``[dynid_sweep]``
(``trials``, ``chunk_size``, ``design`` and a ``[dynid_sweep.sweep]`` table): its baseline is
the ``[dynid]`` table, its seed the specification's (:meth:`SweepSpec.dynid_sweep_spec`). It does
not enter the hand-eye sweep's hash (those results do not depend on it).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = [
    "FACTORS",
    "DYNID_FACTORS",
    "EXCITATION_FACTORS",
    "KINDS",
    "OPENCV_AXXB",
    "OPENCV_AXZB",
    "SweepSpec",
    "load_spec",
    "spec_from_dict",
    "available_methods",
]

# name -> (default, low, high, kind); bounds inclusive. kind "int" or "float".
FACTORS: dict[str, tuple[Any, float, float, str]] = {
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

# Impairments of the simulated controller log (dynid part of the default study).
DYNID_FACTORS: dict[str, tuple[Any, float, float, str]] = {
    "duration": (20.0, 1.0, 3600.0, "float"),  # s, log length
    "rate": (250.0, 1.0, 10_000.0, "float"),  # Hz, mean query rate
    "jitter": (0.0005, 0.0, 1.0, "float"),  # s, std of the intervals between queries
    "latency": (0.002, 0.0, 1.0, "float"),  # s, age of the reported position
    "torque_delay": (0.004, -1.0, 1.0, "float"),  # s, torque read after the position
    "torque_jitter": (0.001, 0.0, 1.0, "float"),  # s, std of a further random torque offset
    "repeat_prob": (0.05, 0.0, 0.9, "float"),  # probability that a row repeats the previous
    "quantization_q": (1e-5, 0.0, 0.1, "float"),  # rad, position rounding step
    "quantization_tau": (0.01, 0.0, 10.0, "float"),  # N m, torque rounding step
    "noise_q": (1e-5, 0.0, 0.1, "float"),  # rad, std of the position noise
    "noise_tau": (0.5, 0.0, 100.0, "float"),  # N m, std of the torque noise
    "harmonics": (5, 1, 20, "int"),  # Fourier harmonics of the excitation
    "base_frequency": (0.075, 0.01, 10.0, "float"),  # Hz, fundamental of the excitation
    "optimize_steps": (100, 0, 10_000, "int"),  # gradient steps of the excitation design
}

# The excitation of a dynid sweep is designed once (not per cell): these are not swept.
EXCITATION_FACTORS = ("harmonics", "base_frequency", "optimize_steps")
PREPROCESS_CUTOFF = 10.0  # Hz, dynid.preprocess's default low-pass (needs rate > 2 cutoff)
MAX_LOG_ROWS = 2_000_000  # rows of one simulated log (memory of a chunk)

KINDS = ("handeye", "dynid")

# OpenCV peers: our name -> cv2 constant name.
OPENCV_AXXB = {
    "tsai": "CALIB_HAND_EYE_TSAI",
    "park": "CALIB_HAND_EYE_PARK",
    "horaud": "CALIB_HAND_EYE_HORAUD",
    "andreff": "CALIB_HAND_EYE_ANDREFF",
    "daniilidis": "CALIB_HAND_EYE_DANIILIDIS",
}
OPENCV_AXZB = {"shah": "CALIB_ROBOT_WORLD_HAND_EYE_SHAH", "li": "CALIB_ROBOT_WORLD_HAND_EYE_LI"}

_TOP_KEYS = {
    "name",
    "seed",
    "trials",
    "chunk_size",
    "design",
    "methods",
    "opencv",
    "refine",
    "bound",
    "baseline",
    "sweep",
    "dynid",
    "dynid_sweep",
    "kind",
}
_HANDEYE_ONLY = ("methods", "opencv", "refine", "bound", "dynid", "dynid_sweep")
_DYNID_SWEEP_KEYS = {"trials", "chunk_size", "design", "sweep"}


def available_methods() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(hecal.AXXB_METHODS, hecal.AXZB_METHODS)``; empty tuples where hecal has none yet."""
    import importlib

    import hecal

    out = []
    for public, module in (("AXXB_METHODS", "hecal.axxb"), ("AXZB_METHODS", "hecal.axzb")):
        names = getattr(hecal, public, None)
        if names is None:  # before the closed forms are re-exported: the module's own list
            try:
                names = importlib.import_module(module).METHODS
            except (ImportError, AttributeError):
                names = ()
        out.append(tuple(names))
    return out[0], out[1]


def _check_sweep(k: str, values, factors) -> None:
    """A swept factor's values: at least one, none repeated, each in range."""
    if len(values) == 0:
        raise ValueError(f"sweep.{k}: give at least one value.")
    if len(set(values)) != len(values):
        raise ValueError(f"sweep.{k} = {list(values)}: values repeat; list each value once.")
    for v in values:
        _check_value("sweep", k, v, factors[k])


def _check_value(table: str, name: str, value, spec: tuple[Any, float, float, str]):
    _, lo, hi, kind = spec
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{table}.{name} = {value!r}: expected a number in [{lo}, {hi}].")
    if kind == "int" and (not isinstance(value, int) and not float(value).is_integer()):
        raise ValueError(f"{table}.{name} = {value!r}: expected an integer in [{lo}, {hi}].")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ValueError(
            f"{table}.{name} = {value!r} is out of range: expected a value in [{lo}, {hi}] "
            f"({'SI units: rad, m, s' if kind == 'float' else 'count'})."
        )
    return int(value) if kind == "int" else float(value)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep (see the module docstring). Build with :func:`spec_from_dict`."""

    name: str = "sweep"
    seed: int = 0
    trials: int = 100
    chunk_size: int = 64
    design: str = "one_at_a_time"
    methods: tuple[str, ...] = ()
    opencv: tuple[str, ...] = ()
    refine: tuple[bool, ...] = (False,)
    bound: bool = False
    baseline: tuple[tuple[str, Any], ...] = ()
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    dynid: tuple[tuple[str, Any], ...] = ()
    kind: str = "handeye"
    # the [dynid_sweep] table: (("trials", T), ("design", ...), ("sweep", ((factor, values),)))
    dynid_sweep: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self):
        _validate(self)

    # -- derived ------------------------------------------------------------------------------
    @property
    def factors(self) -> dict[str, tuple[Any, float, float, str]]:
        """The factor table of this kind: :data:`FACTORS` or :data:`DYNID_FACTORS`."""
        return DYNID_FACTORS if self.kind == "dynid" else FACTORS

    @property
    def baseline_values(self) -> dict[str, Any]:
        """Every factor's baseline value (defaults of :attr:`factors` where not given)."""
        out = {k: v[0] for k, v in self.factors.items()}
        out.update(dict(self.baseline))
        return out

    def shape(self, cell: dict[str, Any]):
        """The static shape of a cell's compiled chunk (cells of equal shape share a compile).

        Hand-eye: ``n_poses``. Dynid: the rows of the identification log and of the held-out
        log, ``(round(duration rate), round(min(duration, period) rate))``.
        """
        if self.kind == "dynid":
            rate, duration = float(cell["rate"]), float(cell["duration"])
            period = 1.0 / float(cell["base_frequency"])
            return (int(round(duration * rate)), int(round(min(duration, period) * rate)))
        return int(cell["n_poses"])

    def dynid_sweep_spec(self) -> SweepSpec | None:
        """The dynid sweep of ``[dynid_sweep]`` (baseline ``[dynid]``, this seed), or ``None``."""
        if not self.dynid_sweep:
            return None
        d = dict(self.dynid_sweep)
        return SweepSpec(
            name=self.name + "_dynid",
            seed=self.seed,
            trials=d.get("trials", 4),
            chunk_size=d.get("chunk_size", 4),
            design=d.get("design", "one_at_a_time"),
            baseline=self.dynid,
            sweep=d.get("sweep", ()),
            kind="dynid",
        )

    @property
    def dynid_values(self) -> dict[str, Any]:
        out = {k: v[0] for k, v in DYNID_FACTORS.items()}
        out.update(dict(self.dynid))
        return out

    @property
    def stages(self) -> tuple[str, ...]:
        """Output stages: ``closed_form`` always, ``refined`` when ``True in refine``."""
        return ("closed_form", "refined") if True in self.refine else ("closed_form",)

    def cells(self) -> list[dict[str, Any]]:
        """The cells of the design, each a dict of every factor's value, in a fixed order."""
        base = self.baseline_values
        sweep = dict(self.sweep)
        if self.design == "grid":
            names = list(sweep)
            cells = []
            for combo in itertools.product(*(sweep[n] for n in names)):
                cell = dict(base)
                cell.update(zip(names, combo, strict=True))
                cells.append(cell)
            return cells
        cells = [dict(base)]
        for name, values in sweep.items():
            for v in values:
                if v == base[name]:
                    continue
                cell = dict(base)
                cell[name] = v
                cells.append(cell)
        return cells

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML / JSON compatible) that :func:`spec_from_dict` reads back."""
        if self.kind == "dynid":
            return {
                "kind": "dynid",
                "name": self.name,
                "seed": self.seed,
                "trials": self.trials,
                "chunk_size": self.chunk_size,
                "design": self.design,
                "baseline": dict(self.baseline),
                "sweep": {k: list(v) for k, v in self.sweep},
            }
        d = {
            "name": self.name,
            "seed": self.seed,
            "trials": self.trials,
            "chunk_size": self.chunk_size,
            "design": self.design,
            "methods": list(self.methods),
            "opencv": list(self.opencv),
            "refine": list(self.refine),
            "bound": self.bound,
            "baseline": dict(self.baseline),
            "sweep": {k: list(v) for k, v in self.sweep},
        }
        if self.dynid:
            d["dynid"] = dict(self.dynid)
        if self.dynid_sweep:
            ds = dict(self.dynid_sweep)
            d["dynid_sweep"] = {k: v for k, v in ds.items() if k != "sweep"}
            d["dynid_sweep"]["sweep"] = {k: list(v) for k, v in ds.get("sweep", ())}
        return d

    def science_hash(self) -> str:
        """Hash of everything that determines the results (not the name, not the chunk size;
        not ``[dynid_sweep]``, a sweep of its own with its own hash)."""
        d = self.to_dict()
        d.pop("name")
        d.pop("chunk_size")
        d.pop("dynid_sweep", None)
        blob = json.dumps(d, separators=(",", ":"))  # order matters: sweep order = cell order
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def replace(self, **changes) -> SweepSpec:
        d = self.to_dict()
        d.update(changes)
        return spec_from_dict(d)

    def quick(self) -> SweepSpec:
        """A small version of the same sweep for tests: few trials and solvers, at most 2 values
        per factor, at most 12 poses; dynid: at most 3 trials, logs of at most one period of the
        excitation, at most 5 design steps (the ``[dynid_sweep]`` of a hand-eye spec likewise)."""
        sweep = {}
        for k, v in self.sweep:
            sweep[k] = [v[0], v[-1]] if len(v) > 1 else list(v)
        if self.kind == "dynid":
            return self.replace(
                name=self.name + "_quick",
                trials=min(self.trials, 3),
                chunk_size=min(self.chunk_size, 4),
                sweep=sweep,
                baseline=_quick_dynid(dict(self.baseline), self.baseline_values),
            )
        base = dict(self.baseline)
        if "n_poses" in sweep:
            sweep["n_poses"] = sorted({min(int(n), 12) for n in sweep["n_poses"]})
        base["n_poses"] = min(int(self.baseline_values["n_poses"]), 12)
        if "n_poses" in sweep and base["n_poses"] not in sweep["n_poses"]:
            sweep["n_poses"] = sorted({*sweep["n_poses"], base["n_poses"]})
        dyn = _quick_dynid(dict(self.dynid), self.dynid_values)
        extra = {}
        if self.dynid_sweep:
            ds = dict(self.dynid_sweep)
            extra["dynid_sweep"] = {
                "trials": min(int(ds.get("trials", 4)), 2),
                "chunk_size": min(int(ds.get("chunk_size", 4)), 4),
                "design": ds.get("design", "one_at_a_time"),
                "sweep": {
                    k: [v[0], v[-1]] if len(v) > 1 else list(v) for k, v in ds.get("sweep", ())
                },
            }
        # Few solvers (compile time dominates small runs): Park and Shah where listed.
        ours = [m for m in ("park", "shah") if m in self.methods] or list(self.methods[:1])
        peers = [m for m in ("park", "shah") if m in self.opencv] or list(self.opencv[:1])
        return self.replace(
            methods=ours,
            opencv=peers,
            name=self.name + "_quick",
            trials=min(self.trials, 6),
            chunk_size=min(self.chunk_size, 8),
            sweep=sweep,
            baseline=base,
            dynid=dyn,
            **extra,
        )


def _quick_dynid(d: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """``d`` (a dynid baseline) with the log at most one excitation period long and at most 5
    excitation design steps."""
    d["duration"] = min(float(values["duration"]), 1.0 / float(values["base_frequency"]))
    d["optimize_steps"] = min(int(values["optimize_steps"]), 5)
    return d


def _validate(s: SweepSpec) -> None:
    if not isinstance(s.name, str) or not s.name:
        raise ValueError(f"name = {s.name!r}: give the sweep a non-empty name.")
    for field, lo, hi in (("seed", 0, 2**31 - 1), ("trials", 1, 10**8), ("chunk_size", 1, 65536)):
        v = getattr(s, field)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{field} = {v!r}: expected an integer in [{lo}, {hi}].")
    if s.design not in ("grid", "one_at_a_time"):
        raise ValueError(f"design = {s.design!r}: expected 'grid' or 'one_at_a_time'.")
    if s.kind not in KINDS:
        raise ValueError(f"kind = {s.kind!r}: expected one of {', '.join(KINDS)}.")
    if s.kind == "dynid":
        _validate_dynid(s)
        return
    for k, v in s.baseline:
        if k not in FACTORS:
            raise ValueError(
                f"baseline: unknown factor {k!r}. Known factors: {', '.join(FACTORS)}."
            )
        _check_value("baseline", k, v, FACTORS[k])
    for k, values in s.sweep:
        if k not in FACTORS:
            raise ValueError(f"sweep: unknown factor {k!r}. Known factors: {', '.join(FACTORS)}.")
        _check_sweep(k, values, FACTORS)
    for k, v in s.dynid:
        if k not in DYNID_FACTORS:
            raise ValueError(
                f"dynid: unknown factor {k!r}. Known factors: {', '.join(DYNID_FACTORS)}."
            )
        _check_value("dynid", k, v, DYNID_FACTORS[k])
    if not s.refine or any(not isinstance(r, bool) for r in s.refine):
        raise ValueError(f"refine = {list(s.refine)!r}: expected a list of true / false.")
    if not isinstance(s.bound, bool):
        raise ValueError(f"bound = {s.bound!r}: expected true or false.")
    if s.methods:
        axxb, axzb = available_methods()
        known = set(axxb) | set(axzb)
        if not known:
            raise ValueError(
                "methods: hecal offers no closed-form solver yet (hecal.AXXB_METHODS is missing); "
                "use opencv peers only or update hecal."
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
        raise ValueError("refine = true needs at least one hecal method to start from (methods).")
    if s.dynid_sweep:
        unknown = set(dict(s.dynid_sweep)) - _DYNID_SWEEP_KEYS
        if unknown:
            raise ValueError(
                f"dynid_sweep: unknown key(s) {', '.join(sorted(unknown))}. Known keys: "
                f"{', '.join(sorted(_DYNID_SWEEP_KEYS))} (factor values go in [dynid_sweep.sweep])."
            )
        try:
            s.dynid_sweep_spec()
        except ValueError as e:
            raise ValueError(f"dynid_sweep: {e}") from None


def _validate_dynid(s: SweepSpec) -> None:
    """A dynid sweep: impairment factors only, in range; the excitation fixed; usable logs."""
    for table, items in (("baseline", s.baseline), ("sweep", s.sweep)):
        for k, _ in items:
            if k not in DYNID_FACTORS:
                raise ValueError(
                    f"{table}: unknown dynid factor {k!r}. Known factors: "
                    f"{', '.join(DYNID_FACTORS)}."
                )
    for k, v in s.baseline:
        _check_value("baseline", k, v, DYNID_FACTORS[k])
    for k, values in s.sweep:
        if k in EXCITATION_FACTORS:
            raise ValueError(
                f"sweep.{k}: the excitation is designed once per dynid sweep; set {k} in "
                f"[baseline] (swept factors: the impairments, not {', '.join(EXCITATION_FACTORS)})."
            )
        _check_sweep(k, values, DYNID_FACTORS)
    for cell in s.cells():
        rate, duration = float(cell["rate"]), float(cell["duration"])
        if rate <= 2 * PREPROCESS_CUTOFF:
            raise ValueError(
                f"rate = {rate:g} Hz is too low: preprocessing low-passes at "
                f"{PREPROCESS_CUTOFF:g} Hz and needs a log rate above {2 * PREPROCESS_CUTOFF:g} Hz."
            )
        rows = max(s.shape(cell))
        if rows > MAX_LOG_ROWS:
            raise ValueError(
                f"duration = {duration:g} s at rate = {rate:g} Hz gives {rows} log rows per trial, "
                f"more than {MAX_LOG_ROWS}; shorten the log or lower the rate."
            )


def _as_tuple_items(d: dict | None, name: str, sequence: bool = False):
    if d is None:
        return ()
    if not isinstance(d, dict):
        raise ValueError(f"{name} must be a table of factor = value, got {d!r}.")
    if sequence:
        items = []
        for k, v in d.items():
            if not isinstance(v, list | tuple):
                raise ValueError(f"sweep.{k} = {v!r}: expected a list of values.")
            items.append((k, tuple(v)))
        return tuple(items)
    return tuple(d.items())


def spec_from_dict(d: dict[str, Any]) -> SweepSpec:
    """Validate a plain dict (as read from TOML) into a :class:`SweepSpec`; unknown keys refused."""
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(sorted(unknown))} in the sweep specification. "
            f"Known keys: {', '.join(sorted(_TOP_KEYS))}; factors go in [baseline] / [sweep]."
        )
    kind = d.get("kind", "handeye")
    common = dict(
        name=d.get("name", "sweep"),
        seed=d.get("seed", 0),
        trials=d.get("trials", 100),
        chunk_size=d.get("chunk_size", 64),
        design=d.get("design", "one_at_a_time"),
    )
    if kind == "dynid":
        given = sorted(k for k in _HANDEYE_ONLY if k in d)
        if given:
            raise ValueError(
                f'{", ".join(given)}: not used by a dynid sweep (kind = "dynid"); its factors '
                "are the impairments of [baseline] / [sweep] (experiments.spec.DYNID_FACTORS)."
            )
        return SweepSpec(
            **common,
            baseline=_as_tuple_items(d.get("baseline"), "baseline"),
            sweep=_as_tuple_items(d.get("sweep"), "sweep", sequence=True),
            kind="dynid",
        )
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
    return SweepSpec(
        **common,
        methods=tuple(methods),
        opencv=tuple(opencv),
        refine=tuple(refine),
        bound=d.get("bound", False),
        baseline=_as_tuple_items(d.get("baseline"), "baseline"),
        sweep=_as_tuple_items(d.get("sweep"), "sweep", sequence=True),
        dynid=_as_tuple_items(d.get("dynid"), "dynid"),
        kind=kind,
        dynid_sweep=_dynid_sweep_items(d.get("dynid_sweep")),
    )


def _dynid_sweep_items(d: dict | None):
    """The ``[dynid_sweep]`` table as hashable items (its ``sweep`` a tuple of (factor, values))."""
    if d is None:
        return ()
    if not isinstance(d, dict):
        raise ValueError(
            f"dynid_sweep must be a table (trials, design, [dynid_sweep.sweep]), got {d!r}."
        )
    items = [(k, v) for k, v in d.items() if k != "sweep"]
    items.append(("sweep", _as_tuple_items(d.get("sweep", {}), "dynid_sweep.sweep", sequence=True)))
    return tuple(items)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a TOML specification."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"specification {path} does not exist.")
    with path.open("rb") as f:
        try:
            d = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML ({e}).") from e
    return spec_from_dict(d)
