"""The sweep engine: every cell's trials, jit + vmap in fixed-size chunks, resumable, distributable.

* Plan. The cells of the specification are ordered by their static shape
  (:meth:`~experiments.spec.SweepSpec.shape`: ``n_poses`` for hand-eye, the log lengths
  ``round(duration rate)`` for dynid, the only factors that change array shapes); the trials of a
  group of equal shape are laid out cell-major in *slots*, padded to a whole number of chunks of
  ``chunk_size`` slots. A chunk is therefore one compiled call of fixed shape: the cell's factor
  values enter as traced arrays, only the shape and the method set are static, so a sweep
  compiles once per distinct shape.
* Tasks. The spec's ``kind`` names its task (:mod:`experiments.task`'s registry: ``"handeye"``
  :class:`experiments.handeye.HandEyeTask`, ``"dynid"`` :class:`experiments.dynid_task.DynidTask`),
  an :class:`experiments.task.Task` with ``coords``, ``variables()``,
  ``launch(cells, trials, values, shape, device)`` (asynchronous) and ``finish(handle)`` (host).
  The engine knows no kind.
* Randomness. Trial ``t`` of cell ``c`` uses ``fold_in(fold_in(PRNGKey(seed), c), t)``: its draws
  depend on nothing else, so results are the same for any chunk size, device count or scheduler.
* Devices. Chunks go round-robin to ``jax.devices()`` with one chunk in flight per device (JAX
  dispatches asynchronously); the OpenCV peers run on the host while the devices compute.
* Storage and resume: :mod:`experiments.store`. A chunk counts only once its completion record is
  on disk; a restarted sweep computes exactly the chunks without one.
* Beyond one machine: ``scheduler="tcp://host:8786"`` submits the pending chunks as Dask tasks
  (``dask.distributed.Client``); this process collects the results and writes them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
from collections import deque
from pathlib import Path

import numpy as np
import xarray as xr

from hecal.cache import use_compilation_cache

from .spec import SweepSpec, spec_from_dict
from .store import Store, open_results
from .task import chunk_arguments  # re-exported: every task builds its chunk call with it

__all__ = [
    "Plan",
    "make_plan",
    "run",
    "compute_chunk",
    "chunk_arguments",
    "use_compilation_cache",
]


@dataclasses.dataclass(frozen=True)
class Plan:
    """Where every (cell, trial) lives and which chunks exist. Pure function of the spec."""

    cells: tuple[dict, ...]  # in engine order (sorted by shape)
    trials: int
    chunk_size: int
    chunks: tuple[tuple, ...]  # (shape, first slot, stop slot); shape = spec.shape(cell)
    slot_cell: np.ndarray  # (slots,)
    slot_trial: np.ndarray
    slot_valid: np.ndarray
    slot_index: np.ndarray  # (cells, trials) -> slot
    factors: tuple[str, ...] = ()  # column order of :attr:`table` (the spec kind's factors)

    @property
    def n_slots(self) -> int:
        return len(self.slot_cell)

    @property
    def layout(self) -> dict:
        return {
            "chunk_size": self.chunk_size,
            "n_chunks": len(self.chunks),
            "n_slots": self.n_slots,
        }

    @functools.cached_property
    def table(self) -> np.ndarray:
        """``(cells, factors)`` table of factor values, columns in :attr:`factors` order."""
        return np.array([[float(c[k]) for k in self.factors] for c in self.cells])


def make_plan(spec: SweepSpec) -> Plan:
    cells = sorted(spec.cells(), key=spec.shape)  # stable: keeps design order
    T, C = spec.trials, spec.chunk_size
    slot_cell, slot_trial, slot_valid, chunks = [], [], [], []
    index = np.zeros((len(cells), T), dtype=np.int64)
    start = 0
    while start < len(cells):
        n = spec.shape(cells[start])
        stop = start
        while stop < len(cells) and spec.shape(cells[stop]) == n:
            stop += 1
        items = [(c, t) for c in range(start, stop) for t in range(T)]
        pad = -len(items) % C
        first = len(slot_cell)
        for i, (c, t) in enumerate(items):
            index[c, t] = first + i
        items += [items[-1]] * pad  # padding repeats the last trial; its results are dropped
        slot_cell += [c for c, _ in items]
        slot_trial += [t for _, t in items]
        slot_valid += [True] * (len(items) - pad) + [False] * pad
        for a in range(first, first + len(items), C):
            chunks.append((n, a, a + C))
        start = stop
    return Plan(
        cells=tuple(cells),
        trials=T,
        chunk_size=C,
        chunks=tuple(chunks),
        slot_cell=np.array(slot_cell, dtype=np.int64),
        slot_trial=np.array(slot_trial, dtype=np.int64),
        slot_valid=np.array(slot_valid, dtype=bool),
        slot_index=index,
        factors=tuple(spec.factors),
    )


def _make_task(spec: SweepSpec):
    """The task of ``spec.kind`` (the registry of :mod:`experiments.task`) for this spec."""
    return spec.task(spec)


def _template(spec: SweepSpec, plan: Plan, task) -> xr.Dataset:
    """The empty dataset (dask-backed per-slot variables, eager small ones)."""
    import dask.array as da

    S, C = plan.n_slots, plan.chunk_size
    coords = {k: np.asarray(v, dtype=object) for k, v in task.coords.items()}
    data = {}
    for name, (dims, dtype, attrs) in task.variables().items():
        shape = (S,) + tuple(len(coords[d]) for d in dims)
        fill = np.nan if np.issubdtype(dtype, np.floating) else -1
        arr = da.full(shape, fill, dtype=dtype, chunks=(C,) + shape[1:])
        data[name] = (("slot",) + tuple(dims), arr, attrs)
    data["slot_cell"] = ("slot", plan.slot_cell)
    data["slot_trial"] = ("slot", plan.slot_trial)
    data["slot_valid"] = ("slot", plan.slot_valid)
    data["slot_index"] = (("cell", "trial"), plan.slot_index)
    vals = plan.table
    for j, k in enumerate(plan.factors):
        v = vals[:, j].astype(np.int64) if spec.factors[k][3] == "int" else vals[:, j]
        data[k] = ("cell", v)
    ds = xr.Dataset(data, coords=coords)
    # constants of the task (e.g. dynid's true parameters): non-index coordinates, written once
    for name, (dim, values) in getattr(task, "constant_coords", {}).items():
        ds = ds.assign_coords({name: (dim, np.asarray(values))})
    for name in ds.variables:
        ds[name].encoding = {}
    return ds


def compute_chunk(task, plan: Plan, k: int, device=None) -> dict[str, np.ndarray]:
    """Compute chunk ``k`` (blocking) and return its per-slot arrays."""
    return task.finish(_launch(task, plan, k, device))


def _launch(task, plan: Plan, k: int, device):
    n, a, b = plan.chunks[k]
    cell = plan.slot_cell[a:b]
    return task.launch(cell, plan.slot_trial[a:b], plan.table[cell], n, device)


# Worker-side cache for Dask tasks: one plan and task (and thus compiled functions) per spec.
@functools.lru_cache(maxsize=8)
def _worker_state(spec_json: str):
    import json

    spec = spec_from_dict(json.loads(spec_json))
    return _make_task(spec), make_plan(spec)


def _dask_chunk(spec_json: str, k: int) -> dict[str, np.ndarray]:
    task, plan = _worker_state(spec_json)
    return compute_chunk(task, plan, k)


def _progress(total: int, initial: int, name: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="trial",
        desc=name,
        disable=not enabled,
        dynamic_ncols=True,
        smoothing=0.1,
    )


def run(
    spec: SweepSpec,
    out,
    scheduler: str | None = None,
    progress: bool = True,
    devices=None,
    max_chunks: int | None = None,
) -> xr.Dataset | None:
    """Run (or resume) ``spec`` into the folder ``out``; return the labelled results.

    Args:
        spec: a validated :class:`~experiments.spec.SweepSpec`.
        out: results folder; created if new, resumed if it holds the same specification, refused
            (``ValueError``) if it holds another one.
        scheduler: a Dask distributed scheduler address (``"tcp://host:8786"``) or a
            ``dask.distributed.Client``; ``None`` computes in this process on ``jax.devices()``.
        progress: show a tqdm progress bar (trials, with the estimated time left).
        devices: JAX devices to spread chunks over (default ``jax.devices()``).
        max_chunks: stop after this many new chunks (returns ``None``; for staged runs).
    """
    import jax

    if not isinstance(spec, SweepSpec):
        raise TypeError(f"spec must be an experiments.SweepSpec, got {type(spec).__name__}.")
    out = Path(out)
    plan = make_plan(spec)
    task = _make_task(spec)
    store = Store.create_or_open(
        out, spec.to_dict(), spec.science_hash(), plan.layout, lambda: _template(spec, plan, task)
    )
    done = store.done_chunks()
    pending = [k for k in range(len(plan.chunks)) if k not in done]
    if max_chunks is not None:
        pending = pending[:max_chunks]

    def n_valid(k):
        _, a, b = plan.chunks[k]
        return int(plan.slot_valid[a:b].sum())

    total = int(plan.slot_valid.sum())
    bar = _progress(
        total,
        total - sum(n_valid(k) for k in range(len(plan.chunks)) if k not in done),
        spec.name,
        progress,
    )

    def write(k, data, where):
        _, a, b = plan.chunks[k]
        store.write_chunk(k, a, b, data, {"pid": os.getpid(), "device": where})
        bar.update(n_valid(k))

    try:
        if scheduler is not None:
            _run_dask(spec, scheduler, pending, write)
        else:
            devs = list(devices) if devices is not None else jax.devices()
            inflight: deque = deque()
            for i, k in enumerate(pending):
                dev = devs[i % len(devs)]
                inflight.append((k, _launch(task, plan, k, dev), str(dev)))
                if len(inflight) >= len(devs):
                    kk, h, where = inflight.popleft()
                    write(kk, task.finish(h), where)
            while inflight:
                kk, h, where = inflight.popleft()
                write(kk, task.finish(h), where)
    except KeyboardInterrupt:
        bar.close()
        print(
            f"\ninterrupted: {len(store.done_chunks())} of {len(plan.chunks)} chunks are on "
            f"disk in {out}; run the same command again to resume.",
            file=sys.stderr,
        )
        raise
    bar.close()
    if len(store.done_chunks()) < len(plan.chunks):
        return None
    return open_results(out)


def _run_dask(spec: SweepSpec, scheduler, pending: list[int], write) -> None:
    import json

    from dask.distributed import Client, as_completed

    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        spec_json = json.dumps(spec.to_dict())  # key order = cell order: never sort
        futures = {client.submit(_dask_chunk, spec_json, k, pure=False): k for k in pending}
        for fut in as_completed(futures):
            write(futures[fut], fut.result(), "dask")
            fut.release()
    finally:
        if own:
            client.close()
