"""The sweep specification: factors, methods, trials, seed; validated before anything runs.

A specification is a frozen dataclass (:class:`SweepSpec`), read from TOML with
:func:`load_spec` / :func:`spec_from_dict` or built in Python. Units are SI (rad, m); no reader
guesses degrees. A TOML file looks like::

    name = "my_study"       # the results folder, results/<name>: a plain name ([A-Za-z0-9_.-],
                            # no leading dot, no "..")
    seed = 0
    trials = 200            # trials per cell
    chunk_size = 64         # trials per compiled batch (results do not depend on it)
    design = "one_at_a_time"  # or "grid"
    methods = ["park", "shah"]        # hecal.batch.AXXB_METHODS / hecal.batch.AXZB_METHODS, or
    "all"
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

What a kind means (its factors, its extra keys, validation, the static shape of a cell, the quick
version) is its task's (:mod:`experiments.task`: ``kind = "handeye"`` is
:class:`experiments.tasks.handeye.HandEyeTask`, ``kind = "dynid"``
:class:`experiments.tasks.dynid.DynidTask`); this module holds what all kinds share.

Dynid sweeps. ``kind = "dynid"`` makes the factors of ``[baseline]`` / ``[sweep]`` the dynid
impairments (:data:`DYNID_FACTORS`; same designs, trials, seed, chunks) and the task the TX90
identification of :mod:`experiments.tasks.dynid`; ``methods`` / ``opencv`` / ``refine`` / ``bound``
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
not enter the hand-eye sweep's hash (those results do not depend on it). Likewise the clock
sweep, ``[timing_sweep]`` (``kind = "timing"``, :class:`experiments.tasks.timing.TimingTask`:
the time offset, clock drift and rate ratio of two timestamped streams, with a
``[timing_sweep.baseline]`` of its own over the hand-eye baseline's noise and ranges;
:meth:`SweepSpec.timing_sweep_spec`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
import tomllib
from pathlib import Path
from typing import Any

# The task modules register their kinds (experiments.task's registry) on import, in this order
# (the order messages list them in: hand-eye, the default kind, first).
# isort: off
from experiments.tasks.handeye import FACTORS, HandEyeTask, available_methods
from experiments.tasks.dynid import DYNID_FACTORS, EXCITATION_FACTORS, DynidTask
from experiments.tasks.timing import TIMING_FACTORS, TimingTask

# isort: on
from experiments.opencv import OPENCV_AXXB, OPENCV_AXZB
from experiments.task import COMMON_KEYS, Factor, kinds, table_items, task_class

__all__ = [
    "FACTORS",
    "DYNID_FACTORS",
    "EXCITATION_FACTORS",
    "TIMING_FACTORS",
    "KINDS",
    "OPENCV_AXXB",
    "OPENCV_AXZB",
    "SweepSpec",
    "load_spec",
    "spec_from_dict",
    "available_methods",
]

KINDS = kinds()
_TOP_KEYS = {*COMMON_KEYS, *(k for kind in KINDS for k in task_class(kind).keys)}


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
    # the [timing_sweep] table: trials, chunk_size, design, baseline, sweep (as dynid_sweep)
    timing_sweep: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self):
        _validate(self)

    # -- derived ------------------------------------------------------------------------------
    @property
    def task(self):
        """The task class of this kind (:func:`experiments.task.task_class`)."""
        return task_class(self.kind)

    @property
    def factors(self) -> dict[str, Factor]:
        """The factor table of this kind: :data:`FACTORS` or :data:`DYNID_FACTORS`."""
        return self.task.factor_table

    @property
    def baseline_values(self) -> dict[str, Any]:
        """Every factor's baseline value (defaults of :attr:`factors` where not given)."""
        out = self.task.defaults()
        out.update(dict(self.baseline))
        return out

    def shape(self, cell: dict[str, Any]):
        """The static shape of a cell's compiled chunk (cells of equal shape share a compile).

        Hand-eye: ``n_poses``. Dynid: the rows of the identification log and of the held-out
        log, ``(round(duration rate), round(min(duration, period) rate))``.
        """
        return self.task.shape(cell)

    def _sub_sweep(self, table, kind: str, baseline) -> SweepSpec:
        """The sweep of a sub-sweep table's items (trials, chunk_size, design, sweep) of this
        spec's seed, with ``baseline``."""
        d = dict(table)
        return SweepSpec(
            name=f"{self.name}_{kind}",
            seed=self.seed,
            trials=d.get("trials", 4),
            chunk_size=d.get("chunk_size", 4),
            design=d.get("design", "one_at_a_time"),
            baseline=tuple(baseline),
            sweep=d.get("sweep", ()),
            kind=kind,
        )

    def dynid_sweep_spec(self) -> SweepSpec | None:
        """The dynid sweep of ``[dynid_sweep]`` (baseline ``[dynid]``, this seed), or ``None``."""
        if not self.dynid_sweep:
            return None
        return self._sub_sweep(self.dynid_sweep, DynidTask.kind, self.dynid)

    def timing_sweep_spec(self) -> SweepSpec | None:
        """The clock sweep of ``[timing_sweep]``, or ``None``: kind ``"timing"``, this seed; its
        baseline the hand-eye baseline's values of the factors both tables have (the noise, the
        motion's ranges), then ``[timing_sweep.baseline]``."""
        if not self.timing_sweep:
            return None
        base = self.baseline_values
        shared = {k: base[k] for k in TIMING_FACTORS if k in base}
        own = dict(dict(self.timing_sweep).get("baseline", ()))
        return self._sub_sweep(self.timing_sweep, TimingTask.kind, {**shared, **own}.items())

    @property
    def dynid_values(self) -> dict[str, Any]:
        """Every dynid factor's value of the ``[dynid]`` table (defaults where not given)."""
        out = DynidTask.defaults()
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
        common = {
            "name": self.name,
            "seed": self.seed,
            "trials": self.trials,
            "chunk_size": self.chunk_size,
            "design": self.design,
        }
        return self.task.spec_dict(self, common)

    def science_hash(self) -> str:
        """Hash of everything that determines the results (not the name, not the chunk size;
        not ``[dynid_sweep]`` / ``[timing_sweep]``, sweeps of their own with their own hash)."""
        d = self.to_dict()
        d.pop("name")
        d.pop("chunk_size")
        d.pop("dynid_sweep", None)
        d.pop("timing_sweep", None)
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
        return self.task.quick(self)


# A name is the results folder's (``results/<name>``): a plain file name, nothing that a path
# would read as a folder (a separator, ``..``) or a hidden file (a leading dot)
_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def _check_name(name) -> None:
    if not isinstance(name, str) or not name:
        raise ValueError(f"name = {name!r}: give the sweep a non-empty name.")
    if "/" in name or "\\" in name:
        problem = "contains a path separator"
    elif ".." in name:
        problem = "contains '..'"
    elif name.startswith("."):
        problem = "starts with a dot (a hidden folder)"
    elif not _NAME.fullmatch(name):
        bad = "".join(sorted(set(re.sub(r"[A-Za-z0-9_.-]", "", name))))
        problem = f"contains characters outside [A-Za-z0-9_.-] ({bad!r})"
    else:
        return
    plain = re.sub(r"\.\.+", ".", re.sub(r"[^A-Za-z0-9_.-]+", "_", name)).strip("._") or "sweep"
    raise ValueError(
        f"name = {name!r} {problem}: the name is the results folder's (results/<name>), so it "
        f"must be a plain name of letters, digits, '_', '-' and '.' (no leading dot, no '..'), "
        f"e.g. name = {plain!r}; pass --out to choose where the results go."
    )


def _validate(s: SweepSpec) -> None:
    _check_name(s.name)
    for field, lo, hi in (("seed", 0, 2**31 - 1), ("trials", 1, 10**8), ("chunk_size", 1, 65536)):
        v = getattr(s, field)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{field} = {v!r}: expected an integer in [{lo}, {hi}].")
    if s.design not in ("grid", "one_at_a_time"):
        raise ValueError(f"design = {s.design!r}: expected 'grid' or 'one_at_a_time'.")
    task_class(s.kind).validate(s)  # ValueError naming the known kinds for an unknown one


def spec_from_dict(d: dict[str, Any]) -> SweepSpec:
    """Validate a plain dict (as read from TOML) into a :class:`SweepSpec`; unknown keys refused."""
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(sorted(unknown))} in the sweep specification. "
            f"Known keys: {', '.join(sorted(_TOP_KEYS))}; factors go in [baseline] / [sweep]."
        )
    kind = d.get("kind", HandEyeTask.kind)
    task = task_class(kind)
    fields = task.spec_fields(d)
    return SweepSpec(
        name=d.get("name", "sweep"),
        seed=d.get("seed", 0),
        trials=d.get("trials", 100),
        chunk_size=d.get("chunk_size", 64),
        design=d.get("design", "one_at_a_time"),
        baseline=table_items(d.get("baseline"), "baseline"),
        sweep=table_items(d.get("sweep"), "sweep", sequence=True),
        kind=kind,
        **fields,
    )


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
