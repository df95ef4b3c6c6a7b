"""The results folder of a sweep: a zarr store written chunk by chunk, with completion records.

Layout of ``OUT/``::

    spec.json        the specification, its hash, the layout, package versions, git revision;
                     written last when the folder is created (its presence = folder initialised)
    trials.zarr      xarray dataset over ``slot`` (one slot per trial, padded per chunk), plus the
                     per-cell table over ``cell``; zarr chunks along ``slot`` equal the sweep's
                     chunks, so each chunk is written once, to its own zarr chunk files
    done/chunk_K     completion record of chunk K, written (atomically: temp file + rename) only
                     after chunk K's data has been written

Resume therefore never trusts data without its record: a chunk killed mid-write has no record and
is recomputed, overwriting its own zarr chunk files only. :func:`open_results` turns the slots into
a labelled dataset over ``(cell, trial, ...)`` with the factor values as coordinates of ``cell``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

__all__ = ["Store", "open_results", "package_versions", "git_revision"]

SPEC_FILE = "spec.json"
DATA = "trials.zarr"
DONE = "done"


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


class Store:
    """A results folder. ``Store.create_or_open`` refuses a folder of another specification."""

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
        """
        path = Path(path)
        spec_file = path / SPEC_FILE
        if spec_file.exists():
            meta = json.loads(spec_file.read_text())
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
            return cls(path, meta)
        if path.exists() and any(path.iterdir()):
            leftovers = {p.name for p in path.iterdir()}
            if not leftovers <= {DATA, DONE}:
                raise ValueError(
                    f"{path} exists and is not a sweep results folder (no {SPEC_FILE}; contains "
                    f"{', '.join(sorted(leftovers))}). Choose an empty or new --out folder."
                )
            # A creation interrupted before spec.json: nothing in it can be trusted.
            shutil.rmtree(path / DATA, ignore_errors=True)
            shutil.rmtree(path / DONE, ignore_errors=True)
        path.mkdir(parents=True, exist_ok=True)
        (path / DONE).mkdir(exist_ok=True)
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
        # Small variables (coordinates, the cell table) are written eagerly by compute=False too
        # only if they are numpy-backed; write them explicitly to be sure.
        g = zarr.open_group(str(path / DATA), mode="r+")
        for name, var in ds.variables.items():
            if not hasattr(var.data, "dask"):
                g[name][...] = np.asarray(var.values)
        _atomic_write(spec_file, json.dumps(meta, indent=1))
        return cls(path, meta)

    # -- chunk bookkeeping ------------------------------------------------------------------------
    def done_chunks(self) -> set[int]:
        out = set()
        for p in (self.path / DONE).iterdir():
            if p.name.startswith("chunk_") and ".tmp" not in p.name:
                out.add(int(p.name[6:]))
        return out

    def write_chunk(
        self,
        chunk: int,
        start: int,
        stop: int,
        data: dict[str, np.ndarray],
        info: dict | None = None,
    ) -> None:
        """Write one chunk's slots ``[start, stop)``, then its completion record.

        ``info`` (who computed it: process id, device) goes into the record.
        """
        if self._group is None:
            self._group = zarr.open_group(str(self.path / DATA), mode="r+")
        for name, arr in data.items():
            self._group[name][start:stop] = arr
        record = {"slots": [start, stop], **(info or {})}
        _atomic_write(self.path / DONE / f"chunk_{chunk}", json.dumps(record))

    def records(self) -> dict[int, dict]:
        """The completion record of every finished chunk."""
        return {
            k: json.loads((self.path / DONE / f"chunk_{k}").read_text()) for k in self.done_chunks()
        }


def open_results(path, complete: bool = True) -> xr.Dataset:
    """The results of a sweep as a labelled dataset over ``(cell, trial, ...)``.

    ``cell`` carries the factor values as coordinates (``rot_range``, ``n_poses``, ...);
    padding slots are dropped. With ``complete=True`` an unfinished sweep is refused; with
    ``False`` its missing trials are NaN (``trial_done`` says which are there).
    """
    path = Path(path)
    if not (path / SPEC_FILE).exists():
        raise ValueError(f"{path} is not a sweep results folder (no {SPEC_FILE}).")
    meta = json.loads((path / SPEC_FILE).read_text())
    raw = xr.open_zarr(path / DATA, consolidated=False, zarr_format=3).load()
    n_chunks = meta["layout"]["n_chunks"]
    store = Store(path, meta)
    done = store.done_chunks()
    if complete and len(done) < n_chunks:
        raise ValueError(
            f"{path}: the sweep is unfinished ({len(done)} of {n_chunks} chunks); run it again "
            "to resume, or pass complete=False."
        )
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
