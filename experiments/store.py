"""The results folder of a sweep: a zarr store written chunk by chunk, with completion records,
shared safely by several processes.

Layout of ``OUT/``::

    spec.json        the specification, its hash, the layout, package versions, git revision;
                     written last when the folder is created (its presence = folder initialised)
    trials.zarr      xarray dataset over ``slot`` (one slot per trial, padded per chunk), plus the
                     per-cell table over ``cell``; zarr chunks along ``slot`` equal the sweep's
                     chunks, so each chunk is written once, to its own zarr chunk files
    done/chunk_K     completion record of chunk K: its slots, who computed it, and the SHA-256 of
                     every variable's slots as read back from disk; written (atomically: temp
                     file + rename) only after chunk K's data has been written
    claims/chunk_K   the claim of the process computing chunk K (pid, host, process start time);
                     removed once chunk K's record is written
    lock             held (``fcntl.flock``) while the folder is created or its metadata checked
    log              one line per chunk written, recomputed or taken over: who, where, when

Completion is read from the data, not from the record alone: chunk K is complete when its record
exists and every variable's slots read back with the record's checksums. A zarr chunk file that is
missing reads back as the fill value (NaN), so a deleted or damaged data file would otherwise pass
for results; here it makes the chunk incomplete (:meth:`Store.check_chunk` says why), the engine
recomputes it on resume, and :func:`open_results` refuses to present the sweep as complete.
Every chunk file is written, even one that holds only fill values, so a missing file is always a
loss. Records written before checksums were kept (older folders) are checked for readability only.

Sharing. Two processes may run one sweep into one folder (a second device, a second machine on a
shared disk). Creating the folder and checking its specification happen under the exclusive
lock, so a second process waits for the first to finish creating the folder and then opens it.
A process computes a chunk only while holding its claim, created atomically (a hard link of a
fully written file: exclusive, and never seen half-written), so no chunk is computed twice. A claim
whose process is gone (same host, and the pid no longer runs, is a zombie, or runs a newer process:
its start time differs) is stale and taken over, under the lock so that only one process takes it
over. A claim from another host cannot be checked: it holds until its process removes it, or until
someone deletes the claim file. Resume never trusts data without its record: a chunk killed
mid-write has no record and is recomputed, overwriting its own zarr chunk files only.
:func:`open_results` turns the slots into a labelled dataset over ``(cell, trial, ...)`` with the
factor values as coordinates of ``cell``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import itertools
import json
import os
import shutil
import socket
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr

__all__ = ["Store", "open_results", "package_versions", "git_revision", "process_stat"]

SPEC_FILE = "spec.json"
DATA = "trials.zarr"
DONE = "done"
CLAIMS = "claims"
LOCK = "lock"
LOG = "log"
# what a results folder may hold before its spec.json (a creation that was interrupted)
_OURS = {DATA, DONE, CLAIMS, LOCK, LOG}


def package_versions() -> dict[str, str]:
    names = [
        "robocal",
        "jax",
        "jaxlib",
        "jaxlie",
        "optimistix",
        "numpy",
        "xarray",
        "zarr",
        "dask",
        "distributed",
        "opencv-python-headless",
        "opencv-python",
        "emcee",
        "matplotlib",
    ]
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            continue
    try:
        import cv2

        out["cv2"] = cv2.__version__
    except ImportError:  # pragma: no cover - OpenCV is a test extra
        pass
    return out


def git_revision() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@contextlib.contextmanager
def _locked(folder: Path):
    """Hold the exclusive lock of ``folder`` (blocking until it is free).

    ``flock`` is released when the file is closed, and so also when the process dies: a killed
    process never leaves the folder locked.
    """
    fd = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def process_stat(pid: int) -> tuple[str, str] | None:
    """``(state, start time in clock ticks after boot)`` of process ``pid`` from ``/proc``, or
    ``None`` where there is no such entry (no such process, or no ``/proc``: macOS)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the command name (field 2) is in parentheses and may hold spaces: count after its ')'
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], fields[19]


def _identity() -> dict:
    """Who this process is, as a claim names it: pid, host, and the process's start time (so
    that a later process given the same pid is not taken for this one)."""
    stat = process_stat(os.getpid())
    return {"pid": os.getpid(), "host": socket.gethostname(), "start": stat[1] if stat else None}


def _is_me(claim: dict) -> bool:
    me = _identity()
    return all(claim.get(f) == me[f] for f in ("pid", "host", "start"))


def _gone(claim: dict) -> bool:
    """Whether the process of ``claim`` is known to have ended. Only a process on this host can
    be checked; one on another host counts as running."""
    pid = claim.get("pid")
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return True  # not a claim this module wrote: nobody holds it
    if claim.get("host") != socket.gethostname():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass  # a process of another user: it runs
    stat = process_stat(pid)
    if stat is None:
        return False  # no /proc: the pid runs, and whether it is the same process is unknown
    state, start = stat
    # a zombie has finished (it only waits for its parent); a new start time, a reused pid
    return state in ("Z", "X") or (claim.get("start") is not None and start != claim["start"])


def _digest(values: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest()


def _fill(arr) -> Any:
    """What the slots of an incomplete chunk read as: NaN for floats, else zarr's fill value
    (what a chunk never written reads back as)."""
    return np.nan if np.issubdtype(arr.dtype, np.floating) else arr.fill_value


def _refuse_foreign(path: Path) -> None:
    """Refuse a folder that holds something other than a sweep, before writing anything there."""
    if not path.exists() or (path / SPEC_FILE).exists():
        return
    if not path.is_dir():
        raise ValueError(f"{path} exists and is not a folder. Choose a new --out folder.")
    leftovers = {p.name for p in path.iterdir() if not p.name.startswith(SPEC_FILE + ".tmp")}
    if not leftovers <= _OURS:
        raise ValueError(
            f"{path} exists and is not a sweep results folder (no {SPEC_FILE}; contains "
            f"{', '.join(sorted(leftovers))}). Choose an empty or new --out folder."
        )


NO_RECORD = "it has no completion record"


class Store:
    """A results folder. ``Store.create_or_open`` refuses a folder of another specification.

    Several processes may hold a ``Store`` of one folder at once (the module docstring says
    how): a chunk is written only by the process that holds its claim (:meth:`claim`).
    """

    def __init__(self, path: Path, meta: dict):
        self.path = Path(path)
        self.meta = meta
        self._group = None

    # -- creation / opening ---------------------------------------------------------------------
    @classmethod
    def create_or_open(cls, path, spec_dict: dict, spec_hash: str, layout: dict, template):
        """Open ``path`` for ``spec``; create it (from ``template()``, an xarray Dataset) if new.

        ``layout`` (chunk size, slot count) must match an existing folder's: the spec hash says
        whether the results are the same experiment, the layout whether its chunks line up.
        Creation runs under the folder's lock: a second process waits for it, then opens the
        folder (and checks its specification) as created by the first.
        """
        path = Path(path)
        _refuse_foreign(path)  # before the lock file would be written into someone's folder
        path.mkdir(parents=True, exist_ok=True)
        with _locked(path):
            spec_file = path / SPEC_FILE
            if spec_file.exists():
                meta = json.loads(spec_file.read_text())
                cls._check_meta(path, meta, spec_dict, spec_hash, layout)
                return cls(path, meta)
            _refuse_foreign(path)
            # A creation interrupted before spec.json: nothing in it can be trusted. Under the
            # lock nobody else is creating it, so what is here was left by a dead process.
            for leftover in (DATA, DONE, CLAIMS):
                shutil.rmtree(path / leftover, ignore_errors=True)
            for tmp in path.glob(SPEC_FILE + ".tmp*"):
                tmp.unlink(missing_ok=True)
            (path / DONE).mkdir()
            (path / CLAIMS).mkdir()
            meta = {
                "spec": spec_dict,
                "spec_hash": spec_hash,
                "layout": layout,
                "versions": package_versions(),
                "git_revision": git_revision(),
            }
            ds = template()
            ds.attrs.update(
                {
                    "spec": json.dumps(spec_dict),
                    "spec_hash": spec_hash,
                    "versions": json.dumps(meta["versions"]),
                    "git_revision": meta["git_revision"],
                }
            )
            ds.to_zarr(path / DATA, mode="w", compute=False, zarr_format=3, consolidated=False)
            # Small variables (coordinates, the cell table) are written eagerly by compute=False
            # too only if they are numpy-backed; write them explicitly to be sure.
            g = zarr.open_group(str(path / DATA), mode="r+")
            for name, var in ds.variables.items():
                if not hasattr(var.data, "dask"):
                    g[name][...] = np.asarray(var.values)
            _atomic_write(spec_file, json.dumps(meta, indent=1))
            store = cls(path, meta)
            store.log(f"created the folder for specification {spec_hash}")
            return store

    @staticmethod
    def _check_meta(path: Path, meta: dict, spec_dict: dict, spec_hash: str, layout: dict):
        if meta.get("spec_hash") != spec_hash:
            old = meta.get("spec", {})
            diff = sorted(
                k
                for k in set(old) | set(spec_dict)
                if k not in ("name", "chunk_size") and old.get(k) != spec_dict.get(k)
            )
            raise ValueError(
                f"{path} holds results of a different specification (hash "
                f"{meta.get('spec_hash')} vs {spec_hash}; differing keys: {', '.join(diff)}). "
                "Results are never mixed: choose another --out folder or delete this one."
            )
        if meta.get("layout") != layout:
            raise ValueError(
                f"{path} was written with layout {meta.get('layout')}, this run asks for "
                f"{layout}. Resume with chunk_size = {meta['layout'].get('chunk_size')} "
                "(results do not depend on it) or use another --out folder."
            )

    # -- chunk bookkeeping ------------------------------------------------------------------------
    def done_chunks(self) -> set[int]:
        """The chunks with a completion record (whether their data is intact: :meth:`verify`)."""
        out = set()
        for p in (self.path / DONE).iterdir():
            if p.name.startswith("chunk_") and ".tmp" not in p.name:
                out.add(int(p.name[6:]))
        return out

    def records(self) -> dict[int, dict]:
        """The completion record of every finished chunk."""
        return {k: self._record(k) for k in self.done_chunks()}

    def _record(self, k: int) -> dict | None:
        """Chunk ``k``'s completion record; ``None`` without one; ``ValueError`` if unreadable."""
        try:
            text = (self.path / DONE / f"chunk_{k}").read_text()
        except FileNotFoundError:
            return None
        try:
            record = json.loads(text)
            a, b = record["slots"]
            if not (isinstance(a, int) and isinstance(b, int)):
                raise ValueError(f"slots {record['slots']!r}")
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"its completion record is unreadable ({e})") from e
        return record

    def discard_record(self, k: int) -> None:
        """Remove chunk ``k``'s record before it is recomputed (the caller holds its claim)."""
        (self.path / DONE / f"chunk_{k}").unlink(missing_ok=True)

    def write_chunk(
        self,
        chunk: int,
        start: int,
        stop: int,
        data: dict[str, np.ndarray],
        info: dict | None = None,
    ) -> None:
        """Write one chunk's slots ``[start, stop)``, then its completion record.

        ``info`` (who computed it: process id, device) goes into the record, with the checksum
        of every variable's slots as read back from disk (what :meth:`verify` compares with).
        """
        if self._group is None:
            self._group = zarr.open_group(str(self.path / DATA), mode="r+")
        sums = {}
        for name, arr in data.items():
            # every chunk file is written, also one of fill values only (which zarr skips by
            # default): a missing file then always means lost data
            z = self._group[name].with_config({"write_empty_chunks": True})
            z[start:stop] = arr
            sums[name] = _digest(z[start:stop])
        record = {"slots": [start, stop], **(info or {}), "sha256": sums}
        _atomic_write(self.path / DONE / f"chunk_{chunk}", json.dumps(record))
        where = f" on {info['device']}" if info and "device" in info else ""
        self.log(f"chunk {chunk} (slots {start}-{stop}) computed{where} and written")

    # -- completion from the data -----------------------------------------------------------------
    def result_names(self, group=None) -> list[str]:
        """The per-slot result variables (over ``slot``; not the plan's ``slot_*`` arrays)."""
        group = group if group is not None else zarr.open_group(str(self.path / DATA), mode="r")
        return sorted(
            name
            for name, arr in group.arrays()
            if tuple(arr.metadata.dimension_names or ())[:1] == ("slot",)
            and not name.startswith("slot_")
        )

    def _check_var(self, arr, name: str, k: int, record: dict, values=None) -> str | None:
        """Why variable ``name`` of chunk ``k`` is not what its record says (``None``: it is).

        ``values``: the variable's whole array as read; ``None``, or the exception that reading
        it whole raised (a damaged chunk somewhere): the chunk's slots are read here.
        """
        if arr is None:
            return f"its variable {name} is missing from {DATA}"
        a, b = record["slots"]
        sums = record.get("sha256")
        if sums is not None:
            # a missing file reads back as fill values: name it rather than report a mismatch
            rest = itertools.product(
                *(range(-(-s // c)) for s, c in zip(arr.shape[1:], arr.chunks[1:], strict=True))
            )
            for idx in rest:
                key = arr.metadata.encode_chunk_key((a // arr.chunks[0], *idx))
                if not (self.path / DATA / name / key).is_file():
                    return f"its data file {DATA}/{name}/{key} is missing"
        try:
            whole = values is not None and not isinstance(values, Exception)
            chunk = values[a:b] if whole else arr[a:b]
        except Exception as e:  # a damaged file raises whatever its codec raises
            return f"its data of {name} is unreadable ({type(e).__name__}: {e})"
        if sums is not None and _digest(chunk) != sums.get(name):
            return f"its data of {name} is not what was written (checksum mismatch)"
        return None

    def _names_of(self, record: dict, group) -> list[str]:
        sums = record.get("sha256")
        # a record written before checksums were kept: every result variable, readability only
        return sorted(sums) if sums is not None else self.result_names(group)

    def _array(self, group, name):
        try:
            return group[name]
        except KeyError:
            return None

    def check_chunk(self, k: int) -> str | None:
        """``None`` when chunk ``k`` is complete (its record is there and its data reads back as
        recorded), else why not (:data:`NO_RECORD` when it was never finished)."""
        try:
            record = self._record(k)
        except ValueError as e:
            return str(e)
        if record is None:
            return NO_RECORD
        group = zarr.open_group(str(self.path / DATA), mode="r")
        for name in self._names_of(record, group):
            why = self._check_var(self._array(group, name), name, k, record)
            if why is not None:
                return why
        return None

    def verify(self, keep: bool = False) -> tuple[set[int], dict[int, str], dict]:
        """Check every recorded chunk's data against its record, each variable read once.

        Returns ``(complete, damaged, arrays)``: the complete chunks; ``{chunk: why}`` for the
        chunks recorded as done whose data is not what was written (or whose record cannot be
        read); with ``keep``, ``{name: array}`` of every result variable as read, the slots of
        every incomplete chunk set to NaN (integers: the fill value), else ``{}``.
        """
        group = zarr.open_group(str(self.path / DATA), mode="r")
        records, damaged = {}, {}
        for k in self.done_chunks():
            try:
                records[k] = self._record(k)
            except ValueError as e:
                damaged[k] = str(e)
        names = set(self.result_names(group))
        wanted = {k: self._names_of(r, group) for k, r in records.items()}
        arrays = {}
        for name in sorted(names.union(*wanted.values())):
            arr = self._array(group, name)
            values = None
            if arr is not None:
                try:
                    values = arr[...]
                except Exception as e:  # a damaged chunk: each chunk is read on its own
                    values = e
            for k, record in records.items():
                if k not in damaged and name in wanted[k]:
                    why = self._check_var(arr, name, k, record, values)
                    if why is not None:
                        damaged[k] = why
            if keep and arr is not None and name in names:
                arrays[name] = values
        complete = set(records) - set(damaged)
        if keep:
            size = self.meta["layout"]["chunk_size"]
            for name, values in arrays.items():
                arr = group[name]
                if isinstance(values, Exception):
                    values = np.full(arr.shape, _fill(arr), dtype=arr.dtype)
                    for k in complete:
                        values[k * size : (k + 1) * size] = arr[k * size : (k + 1) * size]
                else:
                    for k in set(range(self.meta["layout"]["n_chunks"])) - complete:
                        values[k * size : (k + 1) * size] = _fill(arr)
                arrays[name] = values
        return complete, damaged, arrays

    # -- claims: one process per chunk ------------------------------------------------------------
    def _claim_path(self, k: int) -> Path:
        return self.path / CLAIMS / f"chunk_{k}"

    def _read_claim(self, k: int) -> dict | None:
        try:
            text = self._claim_path(k).read_text()
        except FileNotFoundError:
            return None
        try:
            claim = json.loads(text)
        except ValueError:
            claim = None
        # a file this module did not write (claims are never seen half-written): nobody's
        return claim if isinstance(claim, dict) else {"unreadable": text}

    def claims(self) -> dict[int, dict]:
        """The claims present: ``{chunk: claim}`` (pid, host, start, since)."""
        out = {}
        if not (self.path / CLAIMS).is_dir():
            return out
        for p in (self.path / CLAIMS).iterdir():
            if p.name.startswith("chunk_") and ".tmp" not in p.name:
                claim = self._read_claim(int(p.name[6:]))
                if claim is not None:
                    out[int(p.name[6:])] = claim
        return out

    def claim(self, k: int) -> tuple[bool, dict | None]:
        """Claim chunk ``k`` for this process.

        Returns ``(True, None)`` when claimed; ``(True, old)`` when ``old``, a stale claim (its
        process gone), was taken over; ``(False, holder)`` when another process holds it (one
        that runs, or one on another host, whose state cannot be known).
        """
        (self.path / CLAIMS).mkdir(exist_ok=True)
        me = {**_identity(), "since": time.strftime("%Y-%m-%dT%H:%M:%S")}
        path = self._claim_path(k)
        tmp = path.with_name(f"{path.name}.tmp{me['pid']}")
        tmp.write_text(json.dumps(me))  # closed (complete) before it is linked
        try:
            while True:
                try:
                    # a hard link of a complete file: exclusive like O_CREAT|O_EXCL, and no
                    # reader ever finds the claim empty or half-written
                    os.link(tmp, path)
                    return True, None
                except FileExistsError:
                    pass
                holder = self._read_claim(k)
                if holder is None:
                    continue  # released since the link failed: try again
                if _is_me(holder):
                    return True, None
                if not _gone(holder):
                    return False, holder
                with _locked(self.path):
                    # another process may have taken it over since it was read
                    if self._read_claim(k) == holder:
                        # replaced, never removed: the name exists throughout, so no exclusive
                        # claim can slip in between
                        os.replace(tmp, path)
                        self.log(f"chunk {k}: took over the stale claim {json.dumps(holder)}")
                        return True, holder
        finally:
            tmp.unlink(missing_ok=True)

    def release(self, k: int) -> None:
        """Remove this process's claim of chunk ``k`` (a claim not its own is left alone)."""
        holder = self._read_claim(k)
        if holder is not None and _is_me(holder):
            self._claim_path(k).unlink(missing_ok=True)

    def log(self, message: str) -> None:
        """Append a line to the folder's log: when, which host and pid, ``message``."""
        me = _identity()
        line = f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {me['host']} pid {me['pid']}: {message}\n"
        # one write() with O_APPEND: lines of concurrent processes never interleave
        fd = os.open(self.path / LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)


def open_results(path, complete: bool = True) -> xr.Dataset:
    """The results of a sweep as a labelled dataset over ``(cell, trial, ...)``.

    ``cell`` carries the factor values as coordinates (``rot_range``, ``n_poses``, ...);
    padding slots are dropped. With ``complete=True`` an unfinished sweep is refused, and so is
    one whose recorded chunks' data is missing or damaged (``ValueError`` naming the chunk:
    running the sweep again recomputes it); with ``False`` the trials of incomplete chunks are
    NaN (``trial_done`` says which are there).
    """
    path = Path(path)
    if not (path / SPEC_FILE).exists():
        raise ValueError(f"{path} is not a sweep results folder (no {SPEC_FILE}).")
    meta = json.loads((path / SPEC_FILE).read_text())
    n_chunks = meta["layout"]["n_chunks"]
    store = Store(path, meta)
    done, damaged, values = store.verify(keep=True)
    if complete and len(done) < n_chunks:
        parts = []
        if damaged:
            k, why = min(damaged.items())
            n = len(damaged) - 1
            more = f" (and {n} more chunk(s) whose data is missing or damaged)" if n else ""
            parts.append(f"chunk {k} is recorded as done but {why}{more}")
        missing = n_chunks - len(done) - len(damaged)
        if missing:
            parts.append(f"{missing} chunk(s) not computed yet")
        raise ValueError(
            f"{path}: the sweep is unfinished ({len(done)} of {n_chunks} chunks complete; "
            f"{'; '.join(parts)}). Run it again (the same `python -m experiments run` command, "
            f"--out {path}) to resume: that recomputes what is missing. Or pass complete=False."
        )
    raw = xr.open_zarr(path / DATA, consolidated=False, zarr_format=3)
    # the results as verified (one damaged chunk file would fail loading the whole variable);
    # replaced in place, so the variables keep their order
    for name, arr in values.items():
        raw[name] = (raw[name].dims, arr, raw[name].attrs)
    raw = raw.load()
    chunk = meta["layout"]["chunk_size"]
    slot_done = np.zeros(raw.sizes["slot"], bool)
    for k in done:
        slot_done[k * chunk : (k + 1) * chunk] = True
    index = raw["slot_index"].values  # (cell, trial) -> slot
    per_slot = [v for v in raw.data_vars if "slot" in raw[v].dims and not v.startswith("slot_")]
    # String coordinates come back as numpy StringDType, whose index xarray's .sel mishandles
    # (selecting a label returns the whole axis); fixed-width unicode behaves.
    out = xr.Dataset(
        coords={
            k: (
                raw[k].dims,
                np.asarray(raw[k].values.tolist())
                if raw[k].dtype.kind not in "iufb"
                else raw[k].values,
            )
            for k in raw.coords
            if "slot" not in raw[k].dims
        }
    )
    for k in raw.data_vars:
        if "cell" in raw[k].dims and "slot" not in raw[k].dims and k != "slot_index":
            out = out.assign_coords({k: raw[k]})
    for v in per_slot:
        da = raw[v]
        vals = da.values[index]
        out[v] = (("cell", "trial") + da.dims[1:], vals, da.attrs)
    out["trial_done"] = (("cell", "trial"), slot_done[index])
    out = out.assign_coords(trial=np.arange(index.shape[1]), cell=np.arange(index.shape[0]))
    out.attrs.update(raw.attrs)
    out.attrs["n_chunks_done"] = len(done)
    return out
