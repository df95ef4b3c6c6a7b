"""XLA settings that the library's results depend on, applied before the first computation.

jaxlib 0.10.2 and later fuse broadcast-multiply-reduce patterns on the CPU into YNNPACK
kernels (``__ynn_fusion``) that crash (jax-ml/jax#39257, #40412: SIGSEGV inside
``slinky::optimize_dims``) and, worse, return wrong sums without any error (jax-ml/jax#39103:
a vmapped 3x3 matrix-vector product followed by a reduction, exactly the form of
``robocal.se3.mv`` and of the regressor's link recursions, off by 0.2 % on 16,385 rows). The
reproducers are in ``docs/known-issues.md`` and ``tests/test_known_issues.py``. XLA's flag
``--xla_cpu_experimental_ynn_fusion_type=`` (empty: no YNN fusion) removes both; on those
versions the warm refinement is also as fast as on 0.9.2 with it (and 1.7-4.7x slower without).

:func:`configure_xla` appends that flag to ``$XLA_FLAGS`` when the installed jaxlib has the
fusion, unless the variable already sets ``xla_cpu_experimental_ynn_fusion_type`` (a user's own
choice wins) or ``ROBOCAL_XLA_FLAGS=keep``. ``import hecal`` and ``import dynid`` call it, so
this is a change to the process's environment made by importing the library: it is said here,
in the README, and on the ``robocal.runtime`` logger. XLA reads the variable when JAX creates its
first backend, so a process that has already computed something with jax before importing
hecal keeps its old flags: then :func:`configure_xla` warns once (:class:`XlaFlagWarning`) that
results of this jaxlib may be wrong and how to set the flag.

jaxlib 0.10.0-0.11.0 can deadlock in batched linear algebra (:func:`warn_deadlocking_jaxlib`);
the declared range leaves them out, and importing the library with one of them warns.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import warnings

__all__ = [
    "DEADLOCKING",
    "YNN_FLAG",
    "JaxlibDeadlockWarning",
    "XlaFlagWarning",
    "configure_xla",
    "jaxlib_version",
    "package_version",
    "warn_deadlocking_jaxlib",
]

#: empty value: XLA:CPU fuses nothing into YNNPACK kernels
YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type="
#: the first jaxlib whose CPU backend fuses into YNNPACK by default (0.10.1 parses the flag)
FIRST_AFFECTED = (0, 10, 2)
#: jaxlib releases whose batched LAPACK kernels fan out onto XLA's own pool and wait there
#: (``jax::ParallelBatchMap``): from ``DEADLOCKING[0]`` up to, not including, ``DEADLOCKING[1]``
DEADLOCKING = ((0, 10, 0), (0, 11, 1))
_LOG = logging.getLogger(__name__)
_DONE = [False]
_WARNED = [False]


class XlaFlagWarning(RuntimeWarning):
    """jax computed before hecal could set an XLA flag its results need."""


class JaxlibDeadlockWarning(RuntimeWarning):
    """The installed jaxlib can deadlock in batched linear algebra on the CPU."""


@functools.cache
def jaxlib_version() -> tuple[int, ...]:
    """The installed jaxlib's version as integers (from its metadata: jax is not imported; read
    once per process, as both import-time checks need it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        text = version("jaxlib")
    except PackageNotFoundError:
        return ()
    parts = []
    for p in text.split(".")[:3]:
        digits = "".join(ch for ch in p if ch.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts)


def package_version() -> str:
    """robocal's installed version, for the command lines' ``--version`` (no jax import)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robocal")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _backend_started() -> bool:
    """Whether jax has created a backend (then XLA has read ``$XLA_FLAGS`` already). jax offers
    no public query, so this asks its bridge module and assumes 'not started' if that is gone."""
    if "jax" not in sys.modules:
        return False
    bridge = sys.modules.get("jax._src.xla_bridge")
    started = getattr(bridge, "backends_are_initialized", None)
    return bool(started()) if callable(started) else False


def configure_xla() -> bool:
    """Add :data:`YNN_FLAG` to ``$XLA_FLAGS`` where the installed jaxlib needs it (module
    docstring). Returns whether the flag is in force for this process's backend."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_experimental_ynn_fusion_type" in flags:
        return YNN_FLAG in flags.split()
    if jaxlib_version() < FIRST_AFFECTED or os.environ.get("ROBOCAL_XLA_FLAGS") == "keep":
        return False
    if _backend_started():
        if not _DONE[0]:
            warnings.warn(
                "jax computed before hecal/dynid was imported, so XLA runs without "
                f"{YNN_FLAG}: on jaxlib >= 0.10.2 its CPU fusion can return wrong sums "
                "(jax-ml/jax#39103). Import hecal or dynid before computing with jax, or set "
                f"XLA_FLAGS={YNN_FLAG} before starting Python.",
                XlaFlagWarning,
                stacklevel=3,
            )
            _DONE[0] = True
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {YNN_FLAG}".strip()
    _LOG.info(
        "set XLA_FLAGS=%s (jaxlib's YNN fusion: docs/known-issues.md)", os.environ["XLA_FLAGS"]
    )
    return True


def warn_deadlocking_jaxlib(version: tuple[int, ...] | None = None, once: bool = True) -> bool:
    """Warn once (:class:`JaxlibDeadlockWarning`) when the installed jaxlib is in
    :data:`DEADLOCKING`; returns whether it is.

    On those releases each batched LAPACK call (Cholesky, SVD, QR, eigh ... of a stack of
    matrices, which every ``vmap`` of a solve produces) splits its batch into tasks on XLA:CPU's
    intra-op pool and blocks until they finish. When as many such calls run at once as the pool
    has threads (two on a 2-core machine), every thread waits for tasks queued behind the others
    and the program never returns, at 0 % CPU. The declared range (``pyproject.toml``) leaves
    these releases out; this warning is for an environment that has one anyway.

    ``version`` defaults to the installed jaxlib's; ``once=False`` warns again on every call.
    """
    v = jaxlib_version() if version is None else tuple(version)
    affected = bool(v) and DEADLOCKING[0] <= v < DEADLOCKING[1]
    if not affected or (once and _WARNED[0]):
        return affected
    _WARNED[0] = True
    warnings.warn(
        f"jaxlib {'.'.join(map(str, v))} can deadlock in batched linear algebra on the CPU "
        "(a vmapped solve may never return, at 0 % CPU; docs/known-issues.md). robocal "
        "supports jax/jaxlib 0.9.2 and >= 0.11.1: `pip install 'jax==0.9.2' 'jaxlib==0.9.2'` on "
        "Python 3.11, or jax 0.12 on Python >= 3.12.",
        JaxlibDeadlockWarning,
        stacklevel=3,
    )
    return True
