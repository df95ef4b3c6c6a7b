"""The sweep engine: every cell's trials, jit + vmap in fixed-size chunks, resumable, distributable.

* Plan. The cells of the specification are ordered by their static shape
  (:meth:`~experiments.spec.SweepSpec.shape`: ``n_poses`` for hand-eye, the log lengths
  ``round(duration rate)`` for dynid, the only factors that change array shapes); the trials of a
  group of equal shape are laid out cell-major in *slots*, padded to a whole number of chunks of
  ``chunk_size`` slots. A chunk is therefore one compiled call of fixed shape: the cell's factor
  values enter as traced arrays, only the shape and the method set are static, so a sweep
  compiles once per distinct shape.
* Tasks. The spec's ``kind`` names its task (:mod:`experiments.task`'s registry: ``"handeye"``
  :class:`experiments.tasks.handeye.HandEyeTask`, ``"dynid"``
  :class:`experiments.tasks.dynid.DynidTask`),
  an :class:`experiments.task.Task` with ``coords``, ``variables()``,
  ``launch(cells, trials, values, shape, device)`` (asynchronous) and ``finish(handle)`` (host).
  The engine knows no kind.
* Randomness. Trial ``t`` of cell ``c`` uses ``fold_in(fold_in(PRNGKey(seed), c), t)``: its draws
  depend on nothing else, so results are the same for any chunk size, device count or scheduler.
* Devices. Chunks go round-robin to ``jax.devices()`` with one chunk in flight per device (JAX
  dispatches asynchronously); the OpenCV peers run on the host while the devices compute.
* Storage, resume and sharing: :mod:`experiments.store`. A chunk counts once its completion record
  is on disk and its data reads back as recorded; a restarted sweep computes exactly the chunks
  that are not complete, naming any recorded chunk whose data is gone. Several processes (devices,
  machines on a shared disk) may run one sweep into one folder: each claims a chunk before it
  computes it, so every chunk is computed once, and each returns the whole sweep, waiting at the
  end for the chunks the others still compute (``run(wait=False)`` returns instead).
* Beyond one machine: ``scheduler="tcp://host:8786"`` submits the pending chunks as Dask tasks
  (``dask.distributed.Client``); this process collects the results and writes them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import socket
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import xarray as xr

from experiments.spec import SweepSpec, spec_from_dict
from experiments.store import NO_RECORD, Store, open_results
from experiments.task import (
    chunk_arguments,  # re-exported: every task builds its chunk call with it
)
from robocal.cache import use_compilation_cache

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


def _chunk_list(ks) -> str:
    ks = sorted(ks)
    head = ", ".join(str(k) for k in ks[:8])
    return head + (f" and {len(ks) - 8} more" if len(ks) > 8 else "")


def run(
    spec: SweepSpec,
    out,
    scheduler: str | None = None,
    progress: bool = True,
    devices=None,
    max_chunks: int | None = None,
    wait: bool = True,
) -> xr.Dataset | None:
    """Run (or resume) ``spec`` into the folder ``out``; return the labelled results.

    Several processes may run one sweep into one folder at once (a second device or machine,
    or a sweep started twice): each computes the chunks it claims first
    (:meth:`~experiments.store.Store.claim`), so every chunk is computed once and the results
    are those of a single process. A chunk whose claim belongs to a process that is gone (on
    this host) is taken over. A chunk recorded as done whose data is missing or damaged is
    named on stderr and recomputed.

    ``spec``: a validated :class:`~experiments.spec.SweepSpec`.
    ``out``: results folder; created if new, resumed if it holds the same specification, refused
    (``ValueError``) if it holds another one.
    ``scheduler``: a Dask distributed scheduler address (``"tcp://host:8786"``) or a
    ``dask.distributed.Client``; ``None`` computes in this process on ``jax.devices()``.
    ``progress``: show a tqdm progress bar (trials, with the estimated time left).
    ``devices``: JAX devices to spread chunks over (default ``jax.devices()``).
    ``max_chunks``: stop after this many new chunks (returns ``None``; for staged runs).
    ``wait``: when every chunk left is claimed by another process, wait for that process to
    finish them (polling the folder, at most every 2 s; a line on stderr says which
    chunks and processes) and return the whole sweep, as a researcher who started two
    runs on one folder expects of each. ``False`` returns ``None`` at once instead,
    with a line naming them. A claim from another host is waited for until its
    process removes it: delete its file under ``out/claims`` if that process is gone.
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

    def n_valid(k):
        _, a, b = plan.chunks[k]
        return int(plan.slot_valid[a:b].sum())

    def damaged_line(k, why):
        _, a, b = plan.chunks[k]
        return f"chunk {k} (slots {a}-{b}) is recorded as done but {why}: recomputing it."

    complete, damaged, _ = store.verify()
    for k, why in sorted(damaged.items()):
        print(damaged_line(k, why), file=sys.stderr)
    todo = [k for k in range(len(plan.chunks)) if k not in complete]  # by anyone, in order
    total = int(plan.slot_valid.sum())
    bar = _progress(total, total - sum(n_valid(k) for k in todo), spec.name, progress)
    mine: set[int] = set()  # claimed by this process, not yet written
    busy: set[int] = set()  # claimed by others when last tried
    started = 0  # chunks this process took on (what max_chunks counts)

    def say(line):
        bar.write(line, file=sys.stderr)

    def finished(k):
        todo.remove(k)
        bar.update(n_valid(k))

    def take():
        """Claim the next chunk to compute; ``None`` when every chunk left is someone's."""
        nonlocal started
        if max_chunks is not None and started >= max_chunks:
            return None
        for k in list(todo):
            if k in mine or k in busy:
                continue
            ok, stale = store.claim(k)
            if not ok:
                busy.add(k)
                continue
            if stale is not None:
                say(
                    f"chunk {k}: its claim by pid {stale.get('pid')} on {stale.get('host')} is "
                    "stale (that process is gone): taking it over."
                )
            # another process may have written it between the verification and the claim
            why = store.check_chunk(k)
            if why is None:
                store.release(k)
                finished(k)
                continue
            if why != NO_RECORD:
                if k not in damaged:
                    say(damaged_line(k, why))
                store.log(f"chunk {k}: recorded as done but {why}; recomputing it")
                store.discard_record(k)
            mine.add(k)
            started += 1
            return k
        return None

    def write(k, data, where):
        _, a, b = plan.chunks[k]
        store.write_chunk(
            k, a, b, data, {"pid": os.getpid(), "host": socket.gethostname(), "device": where}
        )
        store.release(k)
        mine.discard(k)
        finished(k)

    devs = list(devices) if devices is not None else jax.devices()
    n_launched = 0

    def compute_here() -> int:
        """Claim and compute chunks, one in flight per device, until none is left to claim."""
        nonlocal n_launched
        count = 0
        inflight: deque = deque()
        while (k := take()) is not None:
            dev = devs[n_launched % len(devs)]
            n_launched += 1
            count += 1
            inflight.append((k, _launch(task, plan, k, dev), str(dev)))
            if len(inflight) >= len(devs):
                kk, h, where = inflight.popleft()
                write(kk, task.finish(h), where)
        while inflight:
            kk, h, where = inflight.popleft()
            write(kk, task.finish(h), where)
        return count

    def compute_dask() -> int:
        batch = []
        while (k := take()) is not None:
            batch.append(k)
        if batch:
            _run_dask(spec, scheduler, batch, write)
        return len(batch)

    delay, announced = 0.05, False
    try:
        while True:
            computed = compute_dask() if scheduler is not None else compute_here()
            if not todo or (max_chunks is not None and started >= max_chunks):
                break
            # the rest is claimed by others: look which they finished, try the rest again
            # (a claim whose process has gone is taken over then)
            for k in list(todo):
                if store.check_chunk(k) is None:
                    finished(k)
            busy.clear()
            if not todo:
                break
            if computed:
                delay = 0.05
                continue
            holders = sorted(
                {
                    f"pid {c.get('pid')} on {c.get('host')}"
                    for k, c in store.claims().items()
                    if k in todo
                }
            )
            who = ", ".join(holders) or "another process"
            held = f"chunk(s) {_chunk_list(todo)} claimed by {who}"
            if not wait:
                say(
                    f"{held}: not waiting for them (wait=False). Run again later to collect "
                    f"the whole sweep, or read what is there with open_results({str(out)!r}, "
                    "complete=False)."
                )
                break
            if not announced:
                say(
                    f"waiting for {held}: that process computes them. If it is gone for good "
                    f"(on another host, where this one cannot tell), delete its claim files in "
                    f"{out / 'claims'}."
                )
                announced = True
            time.sleep(delay)
            delay = min(2 * delay, 2.0)
    except KeyboardInterrupt:
        bar.close()
        print(
            f"\ninterrupted: {len(plan.chunks) - len(todo)} of {len(plan.chunks)} chunks are "
            f"on disk in {out}; run the same command again to resume.",
            file=sys.stderr,
        )
        raise
    finally:
        for k in list(mine):  # chunks claimed and not written go back to whoever comes next
            store.release(k)
    bar.close()
    if todo:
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
