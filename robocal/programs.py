"""Compiled programs kept on disk between processes: ``jax.jit`` without re-tracing.

A new process that calls a jitted function traces it to a jaxpr, lowers that to StableHLO and
compiles it. JAX's persistent compilation cache keeps only the last step, keyed by the lowered
module, so it cannot skip the first two: for ``hecal calibrate`` (an optimistix
Levenberg-Marquardt loop, its implicit adjoint, the Laplace step, the convention guard) tracing
and lowering take most of a new process's time.

:func:`persistent_jit` is ``jax.jit`` plus a folder of programs. The first call with a given
signature (the static arguments, the pytree structure, shapes, dtypes and weak types of the
others) exports the traced function (``jax.export``: serialised StableHLO with its input and
output structure); a later process with the same signature deserialises it instead of tracing,
and compiles it, or loads the compiled executable from the persistent compilation cache when
that is on (:func:`robocal.cache.use_compilation_cache`). The key also holds
``jax_enable_x64``, the backend, the versions of the packages the programs are traced through
(jax, jaxlib, equinox, optimistix, lineax, jaxlie, jaxopt) and a hash of this package's source
files, so a program is never reused by other code: editing hecal, or upgrading jax, starts
afresh.

What is on disk deserialises no code. Each program is two files, ``<key>.hlo`` (the bytes of
``Exported.serialize()``, a flatbuffer of StableHLO and shapes) and ``<key>.json`` (a
plain-data index: the format, the function's name, the full signature, the SHA-256 of the
``.hlo`` bytes, the custom kernels the program calls). Nothing is unpickled. A program is used
only when its index parses, names this function and this signature, its hash matches, it calls
no kernel but LAPACK's, and its inputs deserialise to the shapes of the call; anything else
(truncated, corrupt, a valid program under another key, another format) is exported again and
replaced. The folder itself must be a folder owned by the user and writable by no one else
(:func:`check_folder`): a program is code the process runs, so a folder someone else can write
is refused with one warning, and the call compiles as ``jax.jit`` does.

A program that cannot be exported or loaded (``jax.export`` refuses some kernels on some jax
versions; outputs of a pytree class that ``jax.export`` cannot serialise) is a cache miss: the
call runs the jitted function and the reason is logged on ``robocal.programs``' logger. Named
tuples among the outputs are kept when registered with
``jax.export.register_namedtuple_serialization``.

Off (plain ``jax.jit``) until :func:`use_program_cache` names a folder: a library must not write
to the user's disk unasked. Under tracing (``jit``, ``vmap``, ``grad`` of a caller) the
decorated function is the ordinary jitted one, so it stays differentiable and batchable; the
exported program is used for concrete inputs only, where it computes the same thing (the same
StableHLO, compiled by the same XLA).

``hecal.calibrate`` runs through such programs: the convention guard's scores, the closed
forms, the solve and the Laplace step (``hecal.checks.guard``, ``hecal.calibration``,
``hecal.ml.refine``).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import logging
import os
import re
import stat
import tempfile
import warnings
from pathlib import Path

import jax
import numpy as np

__all__ = [
    "CacheFolderWarning",
    "check_folder",
    "persistent_jit",
    "program_folder",
    "use_program_cache",
]

#: the version of the on-disk layout; a program of another version is exported again
FORMAT = 2
_LOG = logging.getLogger(__name__)
_FOLDER: list[Path | None] = [None]
_SOURCE_TAG: list[str | None] = [None]


class CacheFolderWarning(UserWarning):
    """A cache folder that cannot be used safely; the call goes on without that cache."""


def check_folder(path) -> str | None:
    """Why ``path`` cannot hold compiled programs, or ``None`` when it can (creating it, mode
    0700, when missing).

    A compiled program is code that this process will run, so the folder must be a folder (not
    a file), writable, owned by the calling user, and writable by neither group nor others
    (POSIX; on a system without ``os.getuid`` only the first two are checked).
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True, mode=0o700)
    except FileExistsError:
        return f"{path} is a file, not a folder"
    except OSError as e:
        return f"{path} cannot be created ({e.strerror or e})"
    st = path.stat()
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"{path} is owned by user id {st.st_uid}, not by you (id {os.getuid()})"
    if hasattr(os, "getuid") and st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return (
            f"{path} is writable by others (mode {stat.S_IMODE(st.st_mode):o}); "
            f"make it yours alone with `chmod go-w {path}`"
        )
    if not os.access(path, os.W_OK | os.X_OK):
        return f"{path} is not writable"
    return None


def use_program_cache(path) -> Path | None:
    """Keep exported programs in ``path`` (created if missing); ``None`` turns it off. Returns
    the folder, or ``None`` when it is refused by :func:`check_folder` (with one
    :class:`CacheFolderWarning` that says why; the calls then trace as ``jax.jit`` does)."""
    if path is not None and (problem := check_folder(path)) is not None:
        warnings.warn(
            f"not using the program cache: {problem}; running without it.",
            CacheFolderWarning,
            stacklevel=2,
        )
        path = None
    _FOLDER[0] = None if path is None else Path(path)
    return _FOLDER[0]


def program_folder() -> Path | None:
    """The folder :func:`use_program_cache` set, or ``None`` when the cache is off."""
    return _FOLDER[0]


#: the packages whose code a program holds besides this one's
_TRACED_PACKAGES = ("jax", "jaxlib", "equinox", "optimistix", "lineax", "jaxlie", "jaxopt")


def _source_tag() -> str:
    """A hash of every source file of this package and of the versions of the packages it
    traces through: programs of other code never match."""
    if _SOURCE_TAG[0] is None:
        from importlib.metadata import PackageNotFoundError, version

        h = hashlib.sha256()
        for package in _TRACED_PACKAGES:
            try:
                h.update(f"{package}={version(package)};".encode())
            except PackageNotFoundError:
                h.update(f"{package}=none;".encode())
        for f in sorted(Path(__file__).parent.glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
        _SOURCE_TAG[0] = h.hexdigest()[:16]
    return _SOURCE_TAG[0]


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _spec(x) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(
        np.shape(x), x.dtype, weak_type=bool(getattr(x, "weak_type", False))
    )


def persistent_jit(fun=None, *, static_argnames=()):
    """``jax.jit(fun, static_argnames=...)`` whose programs survive the process (module
    docstring). Usable as ``@persistent_jit`` or ``@persistent_jit(static_argnames=...)``;
    ``.jitted`` is the plain jitted function."""
    if fun is None:
        return functools.partial(persistent_jit, static_argnames=static_argnames)
    static = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
    jitted = jax.jit(fun, static_argnames=static)
    signature = inspect.signature(fun)
    name = f"{fun.__module__}.{fun.__qualname__}"
    # key -> the loaded or exported program's call, or None: this signature runs as jitted
    programs: dict[str, object] = {}

    @functools.wraps(fun)
    def wrapper(*args, **kwargs):
        folder = _FOLDER[0]
        if folder is None:
            return jitted(*args, **kwargs)
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        statics = {k: v for k, v in bound.arguments.items() if k in static}
        dynamic = {k: v for k, v in bound.arguments.items() if k not in static}
        leaves, in_tree = jax.tree.flatten(dynamic)
        if any(_is_tracer(x) for x in leaves):
            return jitted(*args, **kwargs)
        leaves = [
            x if isinstance(x, (jax.Array, np.ndarray)) else jax.numpy.asarray(x) for x in leaves
        ]
        specs = [_spec(x) for x in leaves]
        described = repr(
            (
                name,
                sorted(statics.items()),
                str(in_tree),
                [(s.shape, str(s.dtype), s.weak_type) for s in specs],
                bool(jax.config.jax_enable_x64),
                jax.default_backend(),
                _source_tag(),
            )
        )
        key = hashlib.sha256(described.encode()).hexdigest()[:32]
        if key not in programs:
            entry = _Entry(folder, key, name, described)
            call = entry.load(specs)
            if call is None:
                call = entry.export(jitted, statics, in_tree, specs)
            programs[key] = call
        call = programs[key]
        if call is not None:
            try:
                return call(*leaves)
            except Exception as e:  # noqa: BLE001 - the jitted call below raises the real error
                _LOG.info("%s: the cached program failed (%s); tracing instead", name, e)
                programs[key] = None
        return jitted(*args, **kwargs)

    wrapper.jitted = jitted
    # as jax.jit's: the programs compiled or loaded so far (tests check that it stops growing)
    wrapper._cache_size = lambda: (
        jitted._cache_size() + sum(c is not None for c in programs.values())
    )
    return wrapper


def _prime_custom_calls() -> None:
    """Register the LAPACK kernels that exported programs call.

    jaxlib fills its LAPACK custom-call table the first time a linear-algebra primitive is
    *lowered* (every LAPACK lowering calls ``jaxlib.lapack.prepare_lapack_call``, which
    initialises the whole table); a program deserialised and compiled without such a lowering
    calls an empty entry and crashes (SIGSEGV, measured on jaxlib 0.9.2). Lowering, not
    compiling, one 2x2 Cholesky factorisation does it, in milliseconds.
    """
    if not _PRIMED[0]:
        jax.jit(jax.numpy.linalg.cholesky).lower(jax.ShapeDtypeStruct((2, 2), np.float32))
        _PRIMED[0] = True


_PRIMED = [False]
#: custom-call targets that :func:`_prime_custom_calls` registers (one table for all of LAPACK)
_PRIMEABLE = ("lapack_",)


class _Entry:
    """The two files of one program: ``<key>.hlo`` (serialised export) and ``<key>.json``."""

    def __init__(self, folder: Path, key: str, name: str, described: str):
        self.hlo, self.index = folder / f"{key}.hlo", folder / f"{key}.json"
        self.name, self.described = name, described

    def load(self, specs):
        """The program's call, or ``None`` (then it is exported again) when any check fails."""
        try:
            if not self.index.exists():
                return None
            index = json.loads(self.index.read_text(encoding="utf-8"))
            blob = self.hlo.read_bytes()
            if not (
                isinstance(index, dict)
                and index.get("format") == FORMAT
                and index.get("function") == self.name
                and index.get("signature") == self.described
                and index.get("sha256") == hashlib.sha256(blob).hexdigest()
            ):
                return self._miss("its index does not match this call or its bytes")
            calls = index.get("custom_calls")
            if not isinstance(calls, list) or not all(
                isinstance(t, str) and t.startswith(_PRIMEABLE) for t in calls
            ):
                return self._miss(f"it calls kernels other than LAPACK's ({calls})")
            _prime_custom_calls()
            exported = jax.export.deserialize(bytearray(blob))
            avals = [(tuple(a.shape), str(a.dtype)) for a in exported.in_avals]
            if avals != [(tuple(s.shape), str(s.dtype)) for s in specs]:
                return self._miss("its inputs are not this call's")
            return jax.jit(exported.call)
        except Exception as e:  # noqa: BLE001 - anything unreadable is a miss, never trusted
            return self._miss(f"{type(e).__name__}: {e}")

    def export(self, jitted, statics, in_tree, specs):
        """Export, write both files (each whole or not at all), return the call; ``None`` when
        jax cannot export or serialise this program (then the call runs as jitted)."""

        def structured(*leaves):
            return jitted(**jax.tree.unflatten(in_tree, leaves), **statics)

        try:
            exported = _export_with_lapack(jax.jit(structured), specs)
            blob = bytes(exported.serialize())
        except Exception as e:  # noqa: BLE001 - e.g. a kernel jax.export refuses: a miss
            _LOG.info("%s: not kept on disk (%s: %s)", self.name, type(e).__name__, e)
            return None
        calls = sorted(set(re.findall(r"custom_call @(\w+)", exported.mlir_module())))
        index = {
            "format": FORMAT,
            "function": self.name,
            "signature": self.described,
            "sha256": hashlib.sha256(blob).hexdigest(),
            "custom_calls": calls,
        }
        try:
            _write_atomic(self.hlo, blob)
            _write_atomic(self.index, json.dumps(index, indent=1).encode())
        except OSError as e:  # a full disk or a folder gone: run on, without keeping it
            _LOG.info("%s: could not be written (%s)", self.name, e)
        return jax.jit(exported.call)

    def _miss(self, why: str):
        _LOG.info("%s: the program in %s is not used: %s", self.name, self.hlo.parent, why)
        return None


def _export_with_lapack(jitted, specs):
    """``jax.export.export(jitted)(*specs)``, allowing the LAPACK kernels that jax has not
    declared stable across versions (``lapack_dormqr_ffi``, which lineax's QR emits on jaxlib
    0.10 and later). Their stability does not matter here: the key holds the exact jax and
    jaxlib versions, so a program is only ever loaded by the jaxlib that wrote it."""
    allowed: list[str] = []
    for _ in range(8):
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in allowed]
        try:
            return jax.export.export(jitted, disabled_checks=checks)(*specs)
        except ValueError as e:
            refused = set(re.findall(r"custom_call @(\w+)", str(e))) - set(allowed)
            if not refused or not all(t.startswith(_PRIMEABLE) for t in refused):
                raise
            allowed += sorted(refused)
    raise ValueError(f"jax.export refused the kernels {allowed}")


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all: a reader never sees a partial file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
