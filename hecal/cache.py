"""JAX's persistent compilation cache, one folder per CPU feature set.

Compiling the refinement takes tens of seconds on a small CPU; with the cache a command line
call or a notebook that has seen the same shapes before loads the compiled program instead.
``hecal calibrate`` and ``python -m experiments`` turn it on when ``$ROBOCAL_JAX_CACHE`` is set
(opt-in: on jaxlib 0.9.2 a cache write occasionally aborts the process).
"""

from __future__ import annotations

import hashlib
import os
import platform
from pathlib import Path

__all__ = ["cache_folder", "machine_tag", "use_compilation_cache"]


def machine_tag() -> str:
    """A short hash of this CPU's instruction-set features (Linux ``/proc/cpuinfo`` flags)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        flags = ""
    flags = flags or platform.machine() + platform.processor()
    return hashlib.sha1(flags.encode()).hexdigest()[:12]


def cache_folder(path=None) -> str:
    """The cache folder :func:`use_compilation_cache` would use: ``path``, else
    ``$ROBOCAL_JAX_CACHE``, else ``~/.cache/robocal/jax/<machine_tag()>``. Touches nothing."""
    default = Path.home() / ".cache" / "robocal" / "jax" / machine_tag()
    return str(path or os.environ.get("ROBOCAL_JAX_CACHE") or default)


def use_compilation_cache(path=None, quiet: bool = False) -> str:
    """Turn on JAX's persistent compilation cache (``path``, ``$ROBOCAL_JAX_CACHE`` or
    ``~/.cache/robocal/jax/<machine>``) and return its folder. A program run again, resumed, or
    run in another process with the same shapes loads its compiled functions instead of
    compiling them (minutes on 2 cores). The default folder is one per CPU feature set (a home
    directory shared between machines): XLA:CPU loads executables compiled for another
    instruction set with only a warning, and they can crash (SIGILL).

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
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path
