"""``python -m PACKAGE all | NAME [ARGS...]`` for the script folders (benchmarks, validation).

``all`` runs every script of the package with its defaults, each in its own process (one
script's memory or failure does not touch the next), and exits non-zero if any failed.
"""

from __future__ import annotations

import subprocess
import sys
import time


def run_scripts(package: str, scripts: dict[str, str], argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help") or (argv[0] != "all" and argv[0] not in scripts):
        print(f"usage: python -m {package} all | NAME [ARGS...]\n")
        for name, what in scripts.items():
            print(f"  {name:24s} {what}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    names = list(scripts) if argv[0] == "all" else [argv[0]]
    extra = [] if argv[0] == "all" else argv[1:]
    failed = []
    for name in names:
        print(f"\n=== python -m {package}.{name} {' '.join(extra)}".rstrip(), flush=True)
        t = time.perf_counter()
        rc = subprocess.call([sys.executable, "-m", f"{package}.{name}", *extra])
        print(f"=== {name}: exit {rc}, {time.perf_counter() - t:.0f} s", flush=True)
        if rc != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
