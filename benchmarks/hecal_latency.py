"""Benchmark: how long ``hecal calibrate`` takes from the command line, and a second call in
one process.

Each row is the wall time of a new process (``python -m hecal calibrate``, eye-to-hand,
stated noise, the default closed form + ML + Laplace covariance + convention guard), on
synthetic pose files of ``N`` poses written first, in a fresh cache folder
(``ROBOCAL_JAX_CACHE``) so that the first row is a machine's first run:

* ``first run``: empty cache: every program is traced, exported and compiled;
* ``after the first run``: a new process for each ``N`` (20 to 200, none of them but the
  first seen before): one size bucket serves them all, its programs are loaded;
* ``no cache``: ``ROBOCAL_JAX_CACHE=off``, what every call cost before the caches;
* ``warm``: ``hecal.cli.commands.main`` called again in the same process (a notebook) with another
  ``N``.

Absolute times depend on the machine and its load; the aim it checks (under 5 s after the
first run, under 1 s warm) is for 2 cores.

Run: ``.venv/bin/python -m benchmarks.hecal_latency [--sizes 20 50 100 200]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NOISE = ["--noise-rot-A", "5e-4", "--noise-trans-A", "5e-4",
         "--noise-rot-B", "1e-3", "--noise-trans-B", "3e-4"]  # fmt: skip

WARM = """
import sys, time
from hecal.cli.commands import main
folder, sizes = sys.argv[1], [int(n) for n in sys.argv[2:]]
def run(n):
    main(["calibrate", "--robot", f"{folder}/robot{n}.csv", "--tracker", f"{folder}/tracker{n}.csv",
          "--setup", "eye_to_hand", *NOISE, "--out", f"{folder}/warm{n}.json", "--quiet"])
run(sizes[0])
for n in sizes[1:]:
    t = time.perf_counter()
    run(n)
    print(n, time.perf_counter() - t)
"""


def _files(folder: Path, sizes) -> None:
    import jax
    import numpy as np

    from hecal.data import synthetic
    from hecal.data.io import write_pose_csv

    jax.config.update("jax_enable_x64", True)
    for n in sizes:
        p = synthetic.sample_problem(
            jax.random.PRNGKey(n), n, rot_A=5e-4, trans_A=5e-4, rot_B=1e-3, trans_B=3e-4
        )
        t = np.arange(n) * 0.5
        write_pose_csv(folder / f"robot{n}.csv", t, np.asarray(p.A))
        write_pose_csv(folder / f"tracker{n}.csv", t, np.asarray(p.B))


def _cli(folder: Path, n: int, env: dict) -> float:
    robot, tracker = folder / f"robot{n}.csv", folder / f"tracker{n}.csv"
    cmd = [sys.executable, "-m", "hecal", "calibrate", "--robot", str(robot),
           "--tracker", str(tracker), "--setup", "eye_to_hand", *NOISE,
           "--out", str(folder / f"r{n}.json"), "--quiet"]  # fmt: skip
    t = time.perf_counter()
    subprocess.run(cmd, env=env, check=True)
    return time.perf_counter() - t


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 50, 100, 200])
    a = ap.parse_args(argv)
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        _files(folder, a.sizes)
        env = dict(os.environ, JAX_PLATFORMS="cpu", ROBOCAL_JAX_CACHE=str(folder / "cache"))
        out["first"] = _cli(folder, a.sizes[0], env)
        out["after"] = {n: _cli(folder, n, env) for n in a.sizes}
        out["off"] = _cli(folder, a.sizes[0], dict(env, ROBOCAL_JAX_CACHE="off"))
        warm = subprocess.run(
            [sys.executable, "-c", f"NOISE = {NOISE!r}\n{WARM}", str(folder), *map(str, a.sizes)],
            env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
        out["warm"] = {
            int(n): float(s) for n, s in (ln.split() for ln in warm.stdout.split("\n") if ln)
        }

    print("hecal calibrate, eye-to-hand, new process each (2 cores: aim < 5 s after the first run)")
    print(f"  first run (empty cache), N = {a.sizes[0]:3d}: {out['first']:6.2f} s")
    for n, s in out["after"].items():
        print(f"  after the first run,    N = {n:3d}: {s:6.2f} s")
    print(f"  no cache,               N = {a.sizes[0]:3d}: {out['off']:6.2f} s")
    print("a second call in the same process, another N (aim < 1 s)")
    for n, s in out["warm"].items():
        print(f"  warm,                   N = {n:3d}: {s:6.2f} s")
    return out


if __name__ == "__main__":
    main()
