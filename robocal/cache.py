"""The on-disk caches of compiled programs, one folder per CPU feature set.

Tracing and compiling the refinement takes tens of seconds on a small CPU; with the caches a
command line call or a notebook that has seen the same shapes before loads its programs
instead. Two caches share the folder: JAX's persistent compilation cache (the compiled XLA
executables) and ``robocal.programs`` (the exported programs, in ``<folder>/programs``, which
spare the tracing and lowering that JAX's cache cannot). ``hecal calibrate`` turns both on by
default (``--no-cache`` or ``ROBOCAL_JAX_CACHE=off`` turns them off); ``python -m experiments``
when ``$ROBOCAL_JAX_CACHE`` names a folder. Both refuse a folder that someone else could write
(a compiled program is code the process runs).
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
    "repair_unreadable_entries",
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


def use_compilation_cache(path=None, quiet: bool = False, programs: bool = True) -> str | None:
    """Turn on JAX's persistent compilation cache (``path``, ``$ROBOCAL_JAX_CACHE`` or
    ``~/.cache/robocal/jax/<machine>``) and, with ``programs``, ``robocal.programs``' cache of
    exported programs in its ``programs`` subfolder; return the folder, or ``None`` when it
    cannot be used. A program run again, resumed, or run in another process with the same
    shapes loads its compiled functions instead of tracing and compiling them (minutes on 2
    cores). The default folder is one per CPU feature set (a home directory shared between
    machines): XLA:CPU loads executables compiled for another instruction set with only a
    warning, and they can crash (SIGILL).

    A compiled executable is machine code that this process runs, so the folder must pass
    :func:`robocal.programs.check_folder` (a folder, owned by the user, writable by no one else);
    otherwise, and for a path that is a file or cannot be created, one
    :class:`robocal.programs.CacheFolderWarning` says why and nothing is cached. JAX's own
    ``$JAX_COMPILATION_CACHE_DIR``, if set, wins for its cache and is checked the same way.

    JAX never overwrites an entry it cannot read (a write cut short by a kill or a full disk),
    so such an entry would be recompiled on every run; :func:`repair_unreadable_entries` removes
    it the first time, and the fresh compilation is written in its place.

    ``quiet=True`` (what the command lines pass) also sets ``jax_logging_level`` to
    ``CRITICAL`` and silences JAX's warning about an unreadable entry (it is repaired): on
    current jaxlib the XLA:CPU loader logs two error lines for every program it loads from the
    cache, because it records LLVM tuning flags (``+prefer-no-gather``) among the machine's
    features and then does not find them on the same machine (jax-ml/jax#38445; the program
    loads and runs). A library caller keeps JAX's logging as it set it.
    """
    import warnings

    import jax

    from robocal.programs import CacheFolderWarning, check_folder, use_program_cache

    if quiet:
        jax.config.update("jax_logging_level", "CRITICAL")
        warnings.filterwarnings("ignore", message="Error reading persistent compilation cache")

    path = cache_folder(path)
    xla_folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or path  # JAX's own variable wins
    for folder in dict.fromkeys((path, xla_folder)):
        if (problem := check_folder(folder)) is not None:
            warnings.warn(
                f"not using the compilation cache: {problem}; running without it.",
                CacheFolderWarning,
                stacklevel=2,
            )
            return None
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    repair_unreadable_entries(xla_folder)
    if programs:
        use_program_cache(Path(path) / "programs")
    return path


#: the logger and message with which JAX reports a lookup that found no usable entry
_JAX_COMPILER_LOGGER = "jax._src.compiler"
_MISS = "PERSISTENT COMPILATION CACHE MISS"


class _RepairUnreadable:
    """A filter on JAX's compiler logger: a miss whose entry file exists means the file could
    not be read (JAX writes an entry only when it is absent), so the file is removed and the
    fresh compilation that follows the miss is written in its place. Records below the level
    the logger would have passed anyway are consumed here, so nothing new is printed."""

    def __init__(self, folder: Path, logger, own_level: int):
        self.folder, self.logger, self.own_level = folder, logger, own_level

    def _threshold(self) -> int:
        if self.own_level:  # a level someone set on this logger itself
            return self.own_level
        return self.logger.parent.getEffectiveLevel() if self.logger.parent else 0

    def filter(self, record) -> bool:
        if isinstance(record.msg, str) and record.msg.startswith(_MISS) and record.args:
            key = record.args[-1]
            if isinstance(key, str) and key and "/" not in key and ".." not in key:
                for suffix in ("-cache", "-atime"):
                    (self.folder / f"{key}{suffix}").unlink(missing_ok=True)
        return record.levelno >= self._threshold()


def repair_unreadable_entries(folder) -> None:
    """Remove an unreadable entry of JAX's compilation cache in ``folder`` when JAX next misses
    it (:class:`_RepairUnreadable`); one filter per process, on the latest folder."""
    import logging

    logger = logging.getLogger(_JAX_COMPILER_LOGGER)
    old = [f for f in logger.filters if isinstance(f, _RepairUnreadable)]
    for f in old:
        logger.removeFilter(f)
    own = next((f.own_level for f in old), logger.level)
    # DEBUG so that the misses reach the filter; every other record passes at the level the
    # logger had before (its own, or its parent's as JAX configures it)
    logger.addFilter(_RepairUnreadable(Path(folder), logger, own))
    logger.setLevel(logging.DEBUG)


def add_cache_argument(parser) -> None:
    """The ``--no-cache`` option of the command lines (an ``argparse`` parser)."""
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="neither read nor write the caches of compiled programs (default: on, in "
        "$ROBOCAL_JAX_CACHE or ~/.cache/robocal/jax/<machine>; ROBOCAL_JAX_CACHE=off also "
        "turns them off)",
    )
