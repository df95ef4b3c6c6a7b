"""The on-disk caches of compiled programs, one folder per CPU feature set.

Tracing and compiling the refinement takes tens of seconds on a small CPU; with the caches a
command line call or a notebook that has seen the same shapes before loads its programs
instead. Two caches share the folder: JAX's persistent compilation cache (the compiled XLA
executables) and ``hecal.programs`` (the exported programs, in ``<folder>/programs``, which
spare the tracing and lowering that JAX's cache cannot). ``hecal calibrate`` turns both on by
default (``--no-cache`` or ``ROBOCAL_JAX_CACHE=off`` turns them off); ``python -m experiments``
when ``$ROBOCAL_JAX_CACHE`` names a folder (a long study risks more of the rare aborted cache
write of jaxlib 0.9.2, below).
"""

from __future__ import annotations

import hashlib
import os
import platform
from pathlib import Path

__all__ = [
    "add_cache_argument",
    "cache_folder",
    "cache_disabled",
    "machine_tag",
    "use_compilation_cache",
]

#: values of ``$ROBOCAL_JAX_CACHE`` that turn the command line's default caches off
OFF = ("0", "off", "false", "no", "none")


def machine_tag() -> str:
    """A short hash of this CPU's instruction-set features (Linux ``/proc/cpuinfo`` flags)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        flags = ""
    flags = flags or platform.machine() + platform.processor()
    return hashlib.sha1(flags.encode()).hexdigest()[:12]


def cache_disabled() -> bool:
    """Whether ``$ROBOCAL_JAX_CACHE`` says no cache (``0``, ``off``, ``false``, ``no``,
    ``none``)."""
    return os.environ.get("ROBOCAL_JAX_CACHE", "").strip().lower() in OFF


def cache_folder(path=None) -> str:
    """The cache folder :func:`use_compilation_cache` would use: ``path``, else
    ``$ROBOCAL_JAX_CACHE``, else ``~/.cache/robocal/jax/<machine_tag()>``. Touches nothing."""
    default = Path.home() / ".cache" / "robocal" / "jax" / machine_tag()
    return str(path or os.environ.get("ROBOCAL_JAX_CACHE") or default)


def use_compilation_cache(path=None, quiet: bool = False, programs: bool = True) -> str:
    """Turn on JAX's persistent compilation cache (``path``, ``$ROBOCAL_JAX_CACHE`` or
    ``~/.cache/robocal/jax/<machine>``) and, with ``programs``, ``hecal.programs``' cache of
    exported programs in its ``programs`` subfolder; return the folder. A program run again,
    resumed, or run in another process with the same shapes loads its compiled functions
    instead of tracing and compiling them (minutes on 2 cores). The default folder is one per
    CPU feature set (a home directory shared between machines): XLA:CPU loads executables
    compiled for another instruction set with only a warning, and they can crash (SIGILL).

    ``quiet=True`` (what the command lines pass) also sets ``jax_logging_level`` to
    ``CRITICAL``: on current jaxlib the XLA:CPU loader logs two error lines for every program it
    loads from the cache, because it records LLVM tuning flags (``+prefer-no-gather``) among the
    machine's features and then does not find them on the same machine (jax-ml/jax#38445; the
    program loads and runs). A library caller keeps JAX's logging as it set it.
    """
    import jax

    if quiet:
        jax.config.update("jax_logging_level", "CRITICAL")

    path = cache_folder(path)
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # JAX's own variable, if set, wins
        jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if programs:
        from .programs import use_program_cache

        use_program_cache(Path(path) / "programs")
    return path


def add_cache_argument(parser) -> None:
    """The ``--no-cache`` option of the command lines (an ``argparse`` parser)."""
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="neither read nor write the caches of compiled programs (default: on, in "
        "$ROBOCAL_JAX_CACHE or ~/.cache/robocal/jax/<machine>; ROBOCAL_JAX_CACHE=off also "
        "turns them off)",
    )
