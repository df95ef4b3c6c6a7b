"""Results folders shared safely: two processes on one folder, lost data found, plain names.

The sweeps are the small ones of ``test_experiments_engine`` (same shapes: nothing new compiles).
Who computed what is read from the folder's log, one line per chunk written.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from collections import Counter

import pytest
from test_experiments_engine import BASE, ROOT, _env, _same, _spec, _toml

from experiments.engine import make_plan, run
from experiments.spec import spec_from_dict
from experiments.store import Store, open_results, process_stat

WRITTEN = re.compile(r" pid (\d+): chunk (\d+) \(slots \d+-\d+\) computed")


def _written(out) -> list[tuple[int, int]]:
    """``(pid, chunk)`` of every chunk written into ``out``, from its log."""
    text = (out / "log").read_text()
    return [(int(p), int(k)) for p, k in WRITTEN.findall(text)]


def _claim(out, k, proc):
    """Claim chunk ``k`` of ``out`` in the name of the process ``proc`` (as a run would)."""
    import socket

    claim = {"pid": proc.pid, "host": socket.gethostname(), "start": process_stat(proc.pid)[1]}
    (out / "claims" / f"chunk_{k}").write_text(json.dumps(claim))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return run(_spec(), tmp_path_factory.mktemp("ref") / "res", progress=False)


def test_two_processes_on_one_new_folder(tmp_path, tmp_path_factory):
    """Started together on a folder that does not exist yet: neither crashes, every chunk is
    computed once (by one of them), and the results are those of one process alone."""
    d = json.loads(json.dumps(BASE))
    d.update(trials=40, sweep=dict(rot_range=[0.2, 0.4]))  # 20 chunks of 4, one compiled shape
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(_toml(d))
    spec = spec_from_dict(d)
    n_chunks = len(make_plan(spec).chunks)
    out = tmp_path / "shared"
    cmd = [sys.executable, "-m", "experiments", "run", str(spec_file), "--out", str(out)]
    env = _env(tmp_path_factory)
    procs = [
        subprocess.Popen(
            [*cmd, "--no-progress"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (stdout, stderr) in zip(procs, results, strict=True):
        assert p.returncode == 0, stderr
        assert "Traceback" not in stderr, stderr
        assert "results in" in stdout
    written = _written(out)
    assert Counter(k for _, k in written) == Counter(range(n_chunks))  # each exactly once
    # Who computed which chunk depends on timing (one process may finish before the other
    # starts); that each chunk was computed once, by one of the two, does not.
    pids = {p.pid for p in procs}
    assert {pid for pid, _ in written} <= pids
    assert {r["pid"] for r in Store(out, {}).records().values()} <= pids
    assert not list((out / "claims").iterdir())  # every claim released
    _same(run(spec, tmp_path / "alone", progress=False), open_results(out))


def test_lost_chunk_data_is_found_and_recomputed(reference, tmp_path, capfd):
    """A data file of a finished chunk deleted, damaged, or swapped for another chunk's: the
    loader refuses to call the sweep complete, naming the chunk; resume recomputes just those
    chunks, and the results are the same again."""
    out = tmp_path / "res"
    run(_spec(), out, progress=False)
    zarr_dir = out / "trials.zarr"
    (zarr_dir / "rot_err_X" / "c" / "1" / "0" / "0").unlink()  # deleted
    (zarr_dir / "trans_err_X" / "c" / "2" / "0" / "0").write_bytes(b"not a zarr chunk")  # damaged
    # a valid file, another chunk's: only the checksum of the record tells
    swapped = zarr_dir / "trans_err_Z" / "c"
    shutil.copy(swapped / "0" / "0" / "0", swapped / "3" / "0" / "0")
    with pytest.raises(ValueError, match=r"chunk 1 is recorded as done but its data file "):
        open_results(out)
    with pytest.raises(ValueError, match=r"and 2 more chunk.*Run it again .*--out"):
        open_results(out)
    part = open_results(out, complete=False)
    assert part.n_chunks_done == 1 and int(part.trial_done.sum()) == 4
    assert bool(part.rot_err_X.where(~part.trial_done).isnull().all())
    capfd.readouterr()
    resumed = run(_spec(), out, progress=False)
    err = capfd.readouterr().err
    assert "chunk 1 (slots 4-8) is recorded as done but its data file trials.zarr/rot_err_X" in err
    assert (
        "chunk 2 (slots 8-12) is recorded as done but its data of trans_err_X is unreadable" in err
    )
    assert "chunk 3 (slots 12-16) is recorded as done but its data of trans_err_Z is not" in err
    assert Counter(k for _, k in _written(out)) == Counter({0: 1, 1: 2, 2: 2, 3: 2})
    _same(reference, resumed)
    _same(reference, open_results(out))


def test_claims_of_other_processes(reference, tmp_path, capfd):
    """A chunk claimed by a process that runs is left to it (``wait=False``: returned without
    it; ``wait=True``: waited for); the claim of a process that has ended is taken over."""
    out = tmp_path / "res"
    assert run(_spec(), out, progress=False, max_chunks=0) is None  # the folder, no chunk
    holder = subprocess.Popen(["sleep", "60"])
    try:
        _claim(out, 1, holder)
        assert run(_spec(), out, progress=False, wait=False) is None
        err = capfd.readouterr().err
        assert f"chunk(s) 1 claimed by pid {holder.pid}" in err and "wait=False" in err
        assert sorted(k for _, k in _written(out)) == [0, 2, 3]
    finally:
        holder.kill()
        holder.wait()
    # its process gone: the claim is stale, taken over on resume
    _same(reference, run(_spec(), out, progress=False))
    assert f"its claim by pid {holder.pid}" in capfd.readouterr().err
    assert sorted(k for _, k in _written(out)) == [0, 1, 2, 3]

    # waiting: the holder ends while this run waits (a zombie until reaped: ended all the same)
    out = tmp_path / "waited"
    run(_spec(), out, progress=False, max_chunks=0)
    holder = subprocess.Popen(["sleep", "1"])
    try:
        _claim(out, 2, holder)
        _same(reference, run(_spec(), out, progress=False))
    finally:
        holder.wait()
    err = capfd.readouterr().err
    assert f"waiting for chunk(s) 2 claimed by pid {holder.pid}" in err
    assert f"chunk 2: its claim by pid {holder.pid}" in err and "stale" in err
    assert sorted(k for _, k in _written(out)) == [0, 1, 2, 3]
    assert os.path.isdir(out / "claims") and not os.listdir(out / "claims")


@pytest.mark.parametrize(
    "name, match",
    [
        ("../x", "path separator"),
        ("a/b", "path separator"),
        ("a\\b", "path separator"),
        ("..", "contains '..'"),
        ("x..y", "contains '..'"),
        (".hidden", "starts with a dot"),
        ("my study", r"outside \[A-Za-z0-9_.-\] \(' '\)"),
    ],
)
def test_spec_name_is_a_plain_name(name, match):
    with pytest.raises(ValueError, match=match) as e:
        _spec(name=name)
    assert "results/<name>" in str(e.value) and "e.g. name = " in str(e.value)
    _spec(name="my_study-2.v1")  # plain names pass
