"""Benchmark: the compile budget, the time a user waits before each first answer.

Each job runs in a new process, so that nothing compiled before counts, with JAX's monitoring
events recorded (``jax.monitoring``: tracing to a jaxpr, lowering to StableHLO, XLA's compile,
per program):

* ``hecal calibrate, first on a machine``: the command line (eye-to-hand, stated noise, the
  default closed form + ML + Laplace covariance + convention guard) in an empty cache folder;
* ``hecal calibrate, new process after``: the same command again, another N, the same folder;
* ``hecal.calibrate, notebook's first cell``: ``import hecal`` and one calibration in a fresh
  Python without any cache (what a notebook pays);
* ``dynid.identify, Panda-sized log``: ``dynid.identify(robot, log)`` with every default
  (selection by blocked cross-validation) on a simulated TX90 controller log of 20,544 rows,
  the length of the Panda log of ``shared/data`` (the TX90 ships with dynid, the Panda does not);
* with ``--demo`` / ``--tests``: ``make demo`` and ``make test`` (minutes), wall time only.

Each row is printed beside its budget (2 quiet cores): first ``hecal calibrate`` <= 8 s, a new
process afterwards <= 2 s, the notebook's first ``hecal.calibrate`` <= 5 s, ``make demo`` <= 5
min, ``make test`` <= 15 min. ``--detail`` lists the slowest programs of each job. Absolute
times vary with the machine's load; run it on a quiet machine.

Run: ``.venv/bin/python -m benchmarks.compile_budget [--detail] [--demo] [--tests]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NOISE = ["--noise-rot-A", "5e-4", "--noise-trans-A", "5e-4",
         "--noise-rot-B", "1e-3", "--noise-trans-B", "3e-4"]  # fmt: skip

#: (job, budget in seconds)
BUDGETS = {
    "hecal calibrate, first on a machine": 8.0,
    "hecal calibrate, new process after": 2.0,
    "hecal.calibrate, notebook's first cell": 5.0,
    "dynid.identify, Panda-sized log": None,
    "make demo": 300.0,
    "make test": 900.0,
}

EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
}

# The child: records JAX's compile events around one job, writes them as JSON.
CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import jax.monitoring
events = []
def listen(event, duration, **kw):
    events.append((event, float(duration), str(kw.get("fun_name", ""))))
jax.monitoring.register_event_duration_secs_listener(listen)
job, out, args = sys.argv[1], sys.argv[2], sys.argv[3:]
if job == "cli":
    from hecal.cli.commands import main
    rc = main(args)
elif job == "notebook":
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import hecal
    d = np.load(args[0])
    noise = hecal.NoiseModel(rot_A=5e-4, trans_A=5e-4, rot_B=1e-3, trans_B=3e-4)
    est = hecal.calibrate(hecal.eye_to_hand(d["A"], d["B"], noise=noise))
    np.asarray(est.X)
    rc = 0
elif job == "identify":
    import jax
    jax.config.update("jax_enable_x64", True)
    import dynid
    robot = dynid.models.tx90()
    log = dynid.JointLog.from_csv(args[0])
    est = dynid.identify(robot, log)
    rc = 0
json.dump({"rc": rc, "wall": time.perf_counter() - t0, "events": events}, open(out, "w"))
"""


def _write_inputs(folder: Path) -> None:
    """Pose files for the command line (N = 20 and 45), arrays for the notebook, a log."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import dynid
    from hecal.data import synthetic
    from hecal.data.io import write_pose_csv

    for n in (20, 45):
        p = synthetic.sample_problem(
            jax.random.PRNGKey(n), n, rot_A=5e-4, trans_A=5e-4, rot_B=1e-3, trans_B=3e-4
        )
        t = np.arange(n) * 0.5
        write_pose_csv(folder / f"robot{n}.csv", t, np.asarray(p.A))
        write_pose_csv(folder / f"tracker{n}.csv", t, np.asarray(p.B))
        np.savez(folder / f"poses{n}.npz", A=np.asarray(p.A), B=np.asarray(p.B))
    robot = dynid.models.tx90()
    rng = np.random.default_rng(0)
    n = robot.n_joints
    traj = dynid.FourierTrajectory(
        0.4 * rng.normal(size=(n, 5)), 0.4 * rng.normal(size=(n, 5)), np.zeros(n), 0.15 * np.pi
    )
    log = dynid.simulate_controller_log(
        robot, traj, duration=20544 / 250.0, rate=250.0, noise_tau=0.1, jitter=1e-3
    )
    log.to_csv(folder / "log.csv")


def _job(kind: str, folder: Path, args: list[str], env: dict) -> dict:
    out = folder / f"stats-{time.monotonic_ns()}.json"
    t = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CHILD, kind, str(out), *args],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - t
    if done.returncode != 0 or not out.exists():
        raise RuntimeError(f"{kind} failed (rc {done.returncode}):\n{done.stderr[-3000:]}")
    stats = json.loads(out.read_text())
    stats["process"] = wall
    return stats


def _summary(stats: dict) -> dict:
    by_kind = {v: 0.0 for v in EVENTS.values()}
    programs: dict[str, dict[str, float]] = {}
    for event, duration, name in stats["events"]:
        if event in EVENTS:
            by_kind[EVENTS[event]] += duration
            programs.setdefault(name or "?", {v: 0.0 for v in EVENTS.values()})
            programs[name or "?"][EVENTS[event]] += duration
    n_compiled = sum(1 for e, _, _ in stats["events"] if e.endswith("backend_compile_duration"))
    return {"wall": stats["process"], "compiled": n_compiled, **by_kind, "programs": programs}


def _make(target: str) -> float:
    t = time.perf_counter()
    subprocess.run(["make", target], check=True)
    return time.perf_counter() - t


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detail", action="store_true", help="the slowest programs of each job")
    ap.add_argument("--demo", action="store_true", help="also time `make demo` (minutes)")
    ap.add_argument("--tests", action="store_true", help="also time `make test` (minutes)")
    a = ap.parse_args(argv)
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        _write_inputs(folder)
        env = dict(os.environ, JAX_PLATFORMS="cpu", ROBOCAL_JAX_CACHE=str(folder / "cache"))

        def cli(n):
            return ["calibrate", "--robot", str(folder / f"robot{n}.csv"),
                    "--tracker", str(folder / f"tracker{n}.csv"), "--setup", "eye_to_hand",
                    *NOISE, "--out", str(folder / f"r{n}.json"), "--quiet"]  # fmt: skip

        names = list(BUDGETS)
        rows[names[0]] = _summary(_job("cli", folder, cli(20), env))
        rows[names[1]] = _summary(_job("cli", folder, cli(45), env))
        off = dict(env, ROBOCAL_JAX_CACHE="off")
        rows[names[2]] = _summary(_job("notebook", folder, [str(folder / "poses20.npz")], off))
        rows[names[3]] = _summary(_job("identify", folder, [str(folder / "log.csv")], off))
    if a.demo:
        rows["make demo"] = {"wall": _make("demo")}
    if a.tests:
        rows["make test"] = {"wall": _make("test")}

    print(f"{'job':42s} {'wall s':>8s} {'budget':>7s} {'programs':>8s} "
          f"{'trace':>7s} {'lower':>7s} {'compile':>7s}")  # fmt: skip
    for name, r in rows.items():
        budget = BUDGETS.get(name)
        flag = "" if budget is None else ("  ok" if r["wall"] <= budget else "  OVER")
        btxt = "-" if budget is None else f"{budget:.0f}"
        extra = (
            f"{r['compiled']:8d} {r['trace']:7.2f} {r['lower']:7.2f} {r['compile']:7.2f}"
            if "compiled" in r
            else ""
        )
        print(f"{name:42s} {r['wall']:8.2f} {btxt:>7s} {extra}{flag}")
        if a.detail and "programs" in r:
            top = sorted(r["programs"].items(), key=lambda kv: -sum(kv[1].values()))[:8]
            for prog, t in top:
                print(f"    {prog[:40]:40s} trace {t['trace']:6.2f} lower {t['lower']:6.2f} "
                      f"compile {t['compile']:6.2f}")  # fmt: skip
    return rows


if __name__ == "__main__":
    main()
