"""Command line of the sweeps and the default study.

    python -m experiments run SPEC.toml [--out DIR] [--scheduler ADDR] [--quick] [--no-progress]
    python -m experiments report RESULTS [--out FILE.html]
    python -m experiments default [--out DIR] [--quick] [--scheduler ADDR]
    python -m experiments candidates --workspace WS.json --out CAND.json [--prior X.json]

``run`` computes (or resumes) a sweep into ``DIR`` (default ``results/<name>``); ``report`` writes
the HTML uncertainty report of a results folder; ``default`` runs the default study
(:mod:`experiments.default`: sweep, posterior, dynamic identification) and its report into
``results/default`` (``--quick``: the same code path, small); ``candidates`` writes the candidate
robot poses for ``hecal plan`` (:mod:`experiments.candidates`). Accuracy studies run in float64.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.candidates import add_parser as add_candidates_parser
from robocal.runtime import package_version


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments", description=__doc__.split("\n")[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run or resume a sweep from a TOML specification")
    r.add_argument("spec", help="TOML specification (see experiments.spec)")
    r.add_argument("--out", help="results folder (default results/<name>)")
    r.add_argument("--scheduler", help="Dask distributed scheduler address, e.g. tcp://host:8786")
    r.add_argument("--quick", action="store_true", help="a small version of the same sweep")
    r.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    rep = sub.add_parser("report", help="write the HTML report of a results folder")
    rep.add_argument("results", help="results folder (of `run` or `default`)")
    rep.add_argument("--out", help="HTML file (default RESULTS/report.html)")
    d = sub.add_parser("default", help="the default study (experiments.default), with its report")
    d.add_argument("--out", default=None, help="folder (default results/default)")
    d.add_argument("--quick", action="store_true", help="same code path, small (for tests)")
    d.add_argument("--scheduler", help="Dask distributed scheduler address for the sweep")
    d.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    add_candidates_parser(sub)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    # no progress bars in a log file or a pipe
    args.no_progress = args.no_progress if "no_progress" in args else True
    args.no_progress = args.no_progress or not sys.stderr.isatty()
    import jax

    jax.config.update("jax_enable_x64", True)
    import os

    from robocal.cache import cache_disabled

    # opt-in ($ROBOCAL_JAX_CACHE names a folder): a cache write occasionally aborts the process
    # on current jaxlib (0.9.2); a sweep resumes after that, but the default study should not
    # risk it
    if os.environ.get("ROBOCAL_JAX_CACHE") and not cache_disabled():
        from experiments.engine import use_compilation_cache

        use_compilation_cache(quiet=True)
    try:
        if args.command == "run":
            from experiments.engine import run
            from experiments.spec import load_spec

            spec = load_spec(args.spec)
            if args.quick:
                spec = spec.quick()
            out = Path(args.out or Path("results") / spec.name)
            run(spec, out, scheduler=args.scheduler, progress=not args.no_progress)
            print(f"results in {out}")
        elif args.command == "report":
            from experiments.report import write_report

            path = write_report(args.results, args.out)
            print(f"report written to {path}")
        elif args.command == "candidates":
            from experiments.candidates import run as run_candidates

            return run_candidates(args)
        elif args.command == "default":
            from experiments.default import run_default

            run_default(
                out=args.out,
                quick=args.quick,
                scheduler=args.scheduler,
                progress=not args.no_progress,
            )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
