"""Compiled programs kept on disk between processes: ``jax.jit`` without re-tracing.

A new process that calls a jitted function traces it to a jaxpr, lowers that to StableHLO and
compiles it. JAX's persistent compilation cache keeps only the last step, keyed by the lowered
module, so it cannot skip the first two: for ``hecal calibrate`` (an optimistix
Levenberg-Marquardt loop, its implicit adjoint, the Laplace step, the convention guard) tracing
and lowering take about 8 s on two cores, three times the rest of the call.

:func:`persistent_jit` is ``jax.jit`` plus a folder of programs. The first call with a given
signature (the static arguments, the pytree structure, shapes, dtypes and weak types of the
others) exports the traced function (``jax.export``, serialised StableHLO with its output
structure); a later process with the same signature deserialises it instead of tracing, and
compiles it, or loads the compiled executable from the persistent compilation cache when that
is on (``hecal.cache.use_compilation_cache``). The key also holds ``jax_enable_x64``, the
backend, the versions of the packages the programs are traced through (jax, jaxlib, equinox,
optimistix, lineax, jaxlie, jaxopt) and a hash of this package's source files, so a program is
never reused by other code: editing hecal, or upgrading jax, starts afresh. The outputs must be
tuples, lists, dicts or named tuples of arrays (their structure is pickled beside the program;
an equinox Module's node data does not survive that, and is refused at export).

Off (plain ``jax.jit``) until :func:`use_program_cache` names a folder: a library must not write
to the user's disk unasked. Under tracing (``jit``, ``vmap``, ``grad`` of a caller) the
decorated function is the ordinary jitted one, so it stays differentiable and batchable; the
exported program is used for concrete inputs only, where it computes the same thing (the same
StableHLO, compiled by the same XLA). A program file that cannot be read (truncated, written by
another version of the serialisation format) is exported again, never trusted; one whose
program calls a custom kernel other than LAPACK's (which :func:`_prime_custom_calls` registers)
is traced as by ``jax.jit``.

``hecal.calibrate`` runs through such programs: the convention guard's scores, the closed
forms, the solve and the Laplace step (``hecal.guard``, ``hecal.calibration``, ``hecal.ml``).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import pickle
import re
import tempfile
from pathlib import Path

import jax
import numpy as np

__all__ = ["persistent_jit", "use_program_cache", "program_folder"]

_FOLDER: list[Path | None] = [None]
_SOURCE_TAG: list[str | None] = [None]


def use_program_cache(path) -> Path | None:
    """Keep exported programs in ``path`` (created if missing); ``None`` turns it off. Returns
    the folder."""
    _FOLDER[0] = None if path is None else Path(path)
    if _FOLDER[0] is not None:
        _FOLDER[0].mkdir(parents=True, exist_ok=True)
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


class _Program:
    """One exported program: its compiled call and the structure of its outputs."""

    def __init__(self, exported, out_tree):
        self.call = jax.jit(exported.call)
        self.out_tree = out_tree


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
    programs: dict[str, _Program] = {}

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
        key = hashlib.sha256(
            repr(
                (
                    name,
                    sorted(statics.items()),
                    str(in_tree),
                    [(s.shape, str(s.dtype), s.weak_type) for s in specs],
                    bool(jax.config.jax_enable_x64),
                    jax.default_backend(),
                    _source_tag(),
                )
            ).encode()
        ).hexdigest()[:32]
        program = programs.get(key)
        if program is None:
            program = _load(folder / f"{key}.jaxprog")
            if program is None:
                program = _export(jitted, statics, in_tree, specs, folder / f"{key}.jaxprog")
            programs[key] = program
        return jax.tree.unflatten(program.out_tree, program.call(*leaves))

    wrapper.jitted = jitted
    # as jax.jit's: the programs compiled or loaded so far (tests check that it stops growing)
    wrapper._cache_size = lambda: jitted._cache_size() + len(programs)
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


def _load(path: Path) -> _Program | None:
    try:
        payload = pickle.loads(path.read_bytes())
        if not all(t.startswith(_PRIMEABLE) for t in payload["custom_calls"]):
            return None  # a kernel we cannot register without lowering: trace it instead
        _prime_custom_calls()
        return _Program(jax.export.deserialize(bytearray(payload["module"])), payload["out_tree"])
    except Exception:  # missing, truncated, or another format: export it again
        return None


def _export(jitted, statics, in_tree, specs, path: Path) -> _Program:
    box = []

    def flat(*leaves):
        out = jitted(**jax.tree.unflatten(in_tree, leaves), **statics)
        out_leaves, out_tree = jax.tree.flatten(out)
        box.append(out_tree)
        return out_leaves

    exported = jax.export.export(jax.jit(flat))(*specs)
    out_tree = box[0]
    if any(kind != "namedtuple" for kind in re.findall(r"CustomNode\((\w+)\[", str(out_tree))):
        # A registered class's node data (an equinox Module's field sentinels) does not survive
        # pickling intact; tuples, lists, dicts and named tuples do.
        raise TypeError(
            f"persistent_jit({jitted.__wrapped__.__qualname__}): the outputs {out_tree} hold a "
            "registered pytree class; return tuples, lists, dicts or named tuples of arrays, "
            "and build the class outside the function."
        )
    payload = pickle.dumps(
        {
            "module": bytes(exported.serialize()),
            "out_tree": out_tree,
            "custom_calls": sorted(set(re.findall(r"custom_call @(\w+)", exported.mlir_module()))),
        }
    )
    # written whole or not at all: a reader never sees a partial program
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(payload)
    os.replace(tmp, path)
    return _Program(exported, out_tree)
