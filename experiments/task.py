"""The abstract sweep task, the registry of task kinds, and what every task shares.

Layers (each imports only those below it)::

    engine, default, report        run and present sweeps
    spec                           SweepSpec: common fields, designs; asks the task of its kind
    handeye, dynid_task            the tasks (each registers its kind here)
    task, opencv, store            this module: Task, the registry, chunk_arguments

A task kind is a subclass of :class:`Task` decorated with :func:`register`. The class owns
everything the specification needs to know about its kind (its factor table and their defaults,
its extra top-level keys, validation, the static shape of a cell, the quick version); an
instance, built from a validated spec, computes chunks for the engine (``launch`` asynchronous,
``finish`` on the host).
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar

# The specification a task receives is an experiments.spec.SweepSpec. That module sits above the
# tasks (it asks the registry for them), so the tasks name its type through this alias and never
# import it, not even for type checking: the layers stay acyclic for every reader of the imports.
SweepSpec = Any

__all__ = [
    "SweepSpec",
    "Factor",
    "Task",
    "register",
    "task_class",
    "kinds",
    "chunk_arguments",
    "check_value",
    "check_sweep",
    "check_factors",
    "table_items",
    "COMMON_KEYS",
]

# top-level keys of every specification; a task kind adds its own (:attr:`Task.keys`)
COMMON_KEYS = ("name", "seed", "trials", "chunk_size", "design", "kind", "baseline", "sweep")

# a factor: (default, low, high, kind); bounds inclusive; kind "int" or "float"
Factor = tuple[Any, float, float, str]

_REGISTRY: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    """Class decorator: make ``cls`` the task of ``cls.kind``."""
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise TypeError(f"{cls!r} is not a Task subclass")
    if cls.kind in _REGISTRY and _REGISTRY[cls.kind] is not cls:
        raise ValueError(f"task kind {cls.kind!r} is registered twice")
    _REGISTRY[cls.kind] = cls
    return cls


def kinds() -> tuple[str, ...]:
    """The registered task kinds, in registration order."""
    return tuple(_REGISTRY)


def task_class(kind: str) -> type[Task]:
    """The task class of ``kind`` (``ValueError`` naming the known kinds otherwise)."""
    try:
        return _REGISTRY[kind]
    except (KeyError, TypeError):
        raise ValueError(f"kind = {kind!r}: expected one of {', '.join(_REGISTRY)}.") from None


class Task(abc.ABC):
    """One kind of sweep trial.

    Class level (used by :class:`~experiments.spec.SweepSpec` before anything runs):

    * :attr:`kind`: the spec's ``kind``; :attr:`factor_table`: name -> ``(default, low, high,
      "int" | "float")`` of the factors of ``[baseline]`` / ``[sweep]``, in column order;
      :attr:`keys`: the top-level keys of this kind beyond :data:`COMMON_KEYS`;
    * :meth:`spec_fields` / :meth:`spec_dict`: this kind's fields of a spec from a plain dict,
      and back (the dict is what the results folder stores and the hash is taken of);
    * :meth:`validate`, :meth:`shape`, :meth:`quick`.

    Instance level (the engine): :attr:`coords`, :meth:`variables`, :meth:`launch` and
    :meth:`finish`; :attr:`constant_coords` for constants written once with the results.
    """

    kind: ClassVar[str]
    factor_table: ClassVar[dict[str, Factor]]
    keys: ClassVar[tuple[str, ...]] = ()  # top-level spec keys beyond COMMON_KEYS
    coords: dict[str, list]
    constant_coords: dict[str, tuple[str, Any]] = {}

    # -- the specification of this kind -------------------------------------------------------
    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Every factor's default value."""
        return {k: v[0] for k, v in cls.factor_table.items()}

    @classmethod
    def spec_fields(cls, d: dict[str, Any]) -> dict[str, Any]:
        """The :class:`SweepSpec` fields of this kind (beyond :data:`COMMON_KEYS`) from a plain
        dict, as read from TOML; ``ValueError`` on a key this kind does not use. By default a
        kind has none: its factors are all in ``[baseline]`` / ``[sweep]``."""
        given = sorted(k for k in d if k not in COMMON_KEYS)
        if given:
            raise ValueError(
                f'{", ".join(given)}: not used by a {cls.kind} sweep (kind = "{cls.kind}"); its '
                f"factors go in [baseline] / [sweep] ({cls.__module__}.{cls.__name__}"
                ".factor_table)."
            )
        return {}

    @classmethod
    def spec_dict(cls, spec: SweepSpec, common: dict[str, Any]) -> dict[str, Any]:
        """The plain dict of ``spec`` (``common``: its name, seed, trials, chunk size, design)
        that :meth:`spec_fields` reads back. Key order matters (the science hash). By default
        the kind, ``common``, ``[baseline]`` and ``[sweep]``."""
        return {
            "kind": cls.kind,
            **common,
            "baseline": dict(spec.baseline),
            "sweep": {k: list(v) for k, v in spec.sweep},
        }

    @classmethod
    def validate(cls, spec: SweepSpec) -> None:
        """``ValueError`` naming the problem; by default the factors of ``[baseline]`` and
        ``[sweep]`` against :attr:`factor_table`."""
        check_factors(spec, cls.factor_table)

    @classmethod
    @abc.abstractmethod
    def shape(cls, cell: dict[str, Any]):
        """The static shape of a cell's compiled chunk (cells of equal shape share a compile)."""

    @classmethod
    @abc.abstractmethod
    def quick(cls, spec: SweepSpec) -> SweepSpec:
        """A small version of ``spec`` for tests (same code path)."""

    # -- computing chunks ---------------------------------------------------------------------
    @abc.abstractmethod
    def __init__(self, spec: SweepSpec): ...

    @abc.abstractmethod
    def variables(self) -> dict[str, tuple[tuple[str, ...], Any, dict]]:
        """Per-slot output variables: name -> ``(dims beyond "slot", dtype, attrs)``."""

    @abc.abstractmethod
    def launch(self, cells, trials, values, shape, device=None):
        """Start one chunk (asynchronous); returns a handle for :meth:`finish`."""

    @abc.abstractmethod
    def finish(self, handle) -> dict:
        """Wait for a chunk and return its per-slot numpy arrays (host work here)."""


def chunk_arguments(seed: int, cells, trials, values, device=None) -> tuple:
    """``(seed key, cells, trials, values)`` of a chunk call, on ``device`` when given.

    Values in the default float dtype (float64 under x64, float32 otherwise); every trial's key
    is derived from the seed key inside the compiled call.
    """
    import jax
    import jax.numpy as jnp

    dtype = jnp.zeros(()).dtype
    args = (
        jax.random.PRNGKey(seed),
        jnp.asarray(cells, jnp.int32),
        jnp.asarray(trials, jnp.int32),
        jnp.asarray(values, dtype),
    )
    return args if device is None else jax.device_put(args, device)


# -- validation helpers shared by the tasks ---------------------------------------------------
def check_value(table: str, name: str, value, spec: Factor):
    """``value`` of factor ``name`` (in ``[table]``) checked against its range; returned as
    ``int`` or ``float``."""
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


def check_sweep(k: str, values, factors: dict[str, Factor]) -> None:
    """A swept factor's values: at least one, none repeated, each in range."""
    if len(values) == 0:
        raise ValueError(f"sweep.{k}: give at least one value.")
    if len(set(values)) != len(values):
        raise ValueError(f"sweep.{k} = {list(values)}: values repeat; list each value once.")
    for v in values:
        check_value("sweep", k, v, factors[k])


def check_factors(spec: SweepSpec, factors: dict[str, Factor], label: str = "") -> None:
    """The factors of ``[baseline]`` and ``[sweep]``: known (``label`` names the table's kind in
    the message, e.g. ``"dynid "``) and in range."""
    for table, items in (("baseline", spec.baseline), ("sweep", spec.sweep)):
        for k, _ in items:
            if k not in factors:
                raise ValueError(
                    f"{table}: unknown {label}factor {k!r}. Known factors: {', '.join(factors)}."
                )
    for k, v in spec.baseline:
        check_value("baseline", k, v, factors[k])
    for k, values in spec.sweep:
        check_sweep(k, values, factors)


def table_items(d: dict | None, name: str, sequence: bool = False) -> tuple:
    """A TOML table of ``factor = value`` (``sequence``: ``factor = [values]``) as hashable
    items, in the table's order."""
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
