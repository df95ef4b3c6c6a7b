"""A package's public face, imported on first use.

``import hecal`` (and ``dynid``, ``experiments``) must not import jax: a command line that only
answers ``--help`` or ``--version`` would otherwise wait for jax and every kernel to load (tens
of seconds on a busy 2-core machine). Each package's ``__init__`` therefore holds an explicit
table of its public names, each with the module that defines it, and a module ``__getattr__``
(PEP 562) that imports that module the first time the name is read. The same names are
imported under ``typing.TYPE_CHECKING`` in the ``__init__``, so static tools and
``tests/test_layers.py`` see every re-export as an ordinary import, and the test checks that
the table and those imports agree.
"""

from __future__ import annotations

import importlib
import importlib.util

__all__ = ["attribute", "getattr_of"]


def attribute(package: str, exports: dict[str, str], namespace: dict, name: str):
    """The public ``name`` of ``package``: ``exports[name]`` is the submodule (relative,
    ``".lie"``) that defines it, or the submodule itself when the name is that submodule's.
    Any other submodule of the package is imported by its name too, as an eagerly imported
    package would have bound it. Stores the value in the package's ``namespace`` so that later
    reads are plain lookups."""
    if name not in exports:
        # any submodule, as an eagerly imported package would have bound it (``dynid.model.urdf``)
        if name.startswith("_") or importlib.util.find_spec(f"{package}.{name}") is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = importlib.import_module(f"{package}.{name}")
        namespace[name] = value
        return value
    module = importlib.import_module(exports[name], package)
    value = module if module.__name__ == f"{package}.{name}" else getattr(module, name)
    namespace[name] = value
    return value


def getattr_of(package: str, exports: dict[str, str], namespace: dict):
    """The module ``__getattr__`` (PEP 562) of a face: :func:`attribute` of ``package`` with its
    table ``exports`` and its ``namespace`` (the ``__init__``'s ``globals()``)."""

    def __getattr__(name: str):
        return attribute(package, exports, namespace, name)

    return __getattr__
