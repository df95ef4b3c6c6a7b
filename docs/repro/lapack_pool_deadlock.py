"""Reproducer of the batched-LAPACK deadlock of jaxlib 0.10.0-0.11.0 (docs/known-issues.md).

Runs the chunks of the default study's hand-eye sweep (``experiments/studies/default.toml``, the
first step of ``make demo``) one after another in this process (a chunk takes 0.3-10 s once
compiled, the first about 45 s with its compile). A stall is a pending chunk while the process
uses no CPU time for ``--stall`` seconds; then it writes every thread's native stack (``gdb``,
when installed) to ``--dump`` and exits 3; after ``--iterations`` passes over all chunks
without one, it exits 0.

    python docs/repro/lapack_pool_deadlock.py --iterations 1

Run from the repository root, with robocal installed. Measured on 2 cores (Python 3.11 / 3.12):
jaxlib 0.10.2 stalled at chunk 1 or 2 in 4 of 4 runs (also with
``--xla_cpu_multi_thread_eigen=false``); 0.9.2 and 0.12.1 passed all 24 chunks.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1)
    ap.add_argument("--stall", type=float, default=30.0, help="seconds without CPU time")
    ap.add_argument("--dump", default="lapack_pool_deadlock_stacks.txt")
    args = ap.parse_args(argv)

    import jaxlib

    import hecal  # noqa: F401  (the XLA flags of robocal.runtime, as in make demo)
    from experiments.default import DEFAULT_SPEC
    from experiments.engine import compute_chunk, make_plan
    from experiments.spec import load_spec

    spec = load_spec(DEFAULT_SPEC)
    plan, task = make_plan(spec), spec.task(spec)
    print(f"jaxlib {jaxlib.__version__}, {len(plan.chunks)} chunks", flush=True)
    state = {"at": None}

    def watch():
        # a stall is a pending chunk while the process's CPU time stands still (a compile of a
        # new shape is slow, but busy)
        cpu, still = time.process_time(), 0.0
        while True:
            time.sleep(2)
            now = time.process_time()
            busy, cpu = now - cpu > 0.05, now
            still = 0.0 if busy else still + 2
            if still >= args.stall:
                print(f"STALL: chunk {state['at']}: no CPU time for {still:.0f} s", flush=True)
                try:
                    # gdb writes to a file: a pipe to this process, stopped under ptrace,
                    # would fill and block gdb
                    with open(args.dump, "w") as f:
                        cmd = [
                            "gdb",
                            "-p",
                            str(os.getpid()),
                            "-batch",
                            "-ex",
                            "thread apply all bt 30",
                        ]
                        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, timeout=300)
                    print(f"native stacks: {args.dump}", flush=True)
                except (OSError, subprocess.SubprocessError) as e:
                    print(f"no native stacks ({e})", flush=True)
                os._exit(3)

    threading.Thread(target=watch, daemon=True).start()
    for it in range(args.iterations):
        for k in range(len(plan.chunks)):
            state["at"], t0 = (it, k), time.time()
            compute_chunk(task, plan, k)
            print(f"pass {it} chunk {k}: {time.time() - t0:.1f} s", flush=True)
    print("no stall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
