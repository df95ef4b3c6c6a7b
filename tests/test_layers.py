"""Layers that point one way: the imports of every module of hecal/, dynid/ and experiments/.

Read with :mod:`ast` (nothing is imported), every ``import``/``from ... import`` counts, at module
level or inside a function (a lazy import is still a dependency, and a cycle through one is still
a cycle). The test fails on

(a) an import cycle between modules of the three packages;
(b) an upward or sideways import: the packages are layered ``robocal < {hecal, dynid} <
    experiments``: the floor imports none of the others, hecal and dynid are siblings that
    import neither each other nor experiments;
(c) a private name imported across modules: ``from x import _name`` where ``x`` is one of the
    packages' modules, or a private module ``pkg._mod`` imported from outside ``pkg``. Anything
    used by another module is public, with a docstring. Tests may import private names only from
    the tests' own helpers (``tests/_*.py``, ``conftest.py``), never from the packages;
(d) a function with the name of a module of its package (``dynid.identify`` the function would
    hide ``dynid.identify`` the module), or a package ``__init__`` binding a submodule's name to
    something else.

A dependency on ``from pkg import name`` is the submodule ``pkg.name`` when it is one, otherwise
``pkg`` (its ``__init__``); importing ``pkg.sub`` is a dependency on ``pkg.sub`` only (the
package ``__init__`` it runs first is not counted, or every package would be a cycle).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robocal", "hecal", "dynid", "experiments")  # bottom layer first
LAYER = {"robocal": 0, "hecal": 1, "dynid": 1, "experiments": 2}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


class Import:
    """One imported module (and the names taken from it) at a line of a file."""

    def __init__(self, module: str, names: tuple[str, ...], line: int, where: str):
        self.module, self.names, self.line, self.where = module, names, line, where

    def __repr__(self) -> str:
        names = f" import {', '.join(self.names)}" if self.names else ""
        return f"{self.where}:{self.line}: {self.module}{names}"


def _enclosing_package(path: Path, module: str) -> str:
    """The package that relative imports of ``module`` (the file ``path``) start from."""
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _from_target(node: ast.ImportFrom, package: str) -> str:
    """The absolute module of ``from ... import`` written in ``package``."""
    if not node.level:
        return node.module or ""
    base = package.split(".") if package else []
    base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path, module: str) -> list[Import]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _enclosing_package(path, module)
    where = str(path.relative_to(ROOT))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append(Import(alias.name, (), node.lineno, where))
        elif isinstance(node, ast.ImportFrom):
            names = tuple(alias.name for alias in node.names)
            out.append(Import(_from_target(node, package), names, node.lineno, where))
    return out


def _dependencies(imp: Import) -> list[str]:
    """The modules of the three packages that an import depends on."""
    deps = []
    taken_from_init = False
    for name in imp.names:
        sub = f"{imp.module}.{name}"
        if sub in MODULES:
            deps.append(sub)
        else:
            taken_from_init = True
    if (taken_from_init or not imp.names) and imp.module in MODULES:
        deps.append(imp.module)
    return deps


def _package(module: str) -> str:
    return module.split(".")[0]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


GRAPH: dict[str, set[str]] = {}
IMPORTS: dict[str, list[Import]] = {}
for _mod, _path in MODULES.items():
    IMPORTS[_mod] = _imports(_path, _mod)
    GRAPH[_mod] = {d for imp in IMPORTS[_mod] for d in _dependencies(imp) if d != _mod}


def _cycles() -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def _cycle_edges(comp: list[str]) -> list[Import]:
    members = set(comp)
    return [
        imp
        for m in comp
        for imp in IMPORTS[m]
        if any(d in members and d != m for d in _dependencies(imp))
    ]


def test_the_walk_sees_the_packages():
    # guards the test itself: a walk that found no modules or no imports would pass vacuously
    assert {"hecal", "dynid", "experiments", "dynid.model.robot", "dynid.dynamics.batched"} <= set(
        MODULES
    )
    assert "dynid.dynamics.batched" in GRAPH["dynid.model.robot"]
    assert "dynid.dynamics.kernels" in GRAPH["dynid.dynamics.chain"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycles(package):
    cycles = [c for c in _cycles() if any(_package(m) == package for m in c)]
    report = "\n".join(
        f"cycle {' <-> '.join(c)}:\n  " + "\n  ".join(map(repr, _cycle_edges(c))) for c in cycles
    )
    assert not cycles, f"import cycles involving {package}:\n{report}"


@pytest.mark.parametrize("package", PACKAGES)
def test_no_upward_imports(package):
    bad = [
        imp
        for mod, imps in IMPORTS.items()
        if _package(mod) == package
        for imp in imps
        if _package(imp.module) in LAYER
        and _package(imp.module) != package
        and LAYER[_package(imp.module)] >= LAYER[package]
    ]
    assert not bad, (
        f"{package} imports a package of its own or a higher layer "
        "(robocal < hecal, dynid < experiments):\n" + "\n".join(map(repr, bad))
    )


#: the kernel folders of hecal: arrays in, arrays out; a ``hecal.Problem`` is unpacked by the
#: stages above them (``hecal.calibration``, ``hecal.uncertainty``, ``hecal.checks``, ...)
KERNELS = ("hecal.closed_form", "hecal.ml", "hecal.data")


def test_kernels_import_no_problem():
    kernels = [m for m in MODULES if m.startswith(tuple(k + "." for k in KERNELS))]
    assert len(kernels) >= 15, kernels
    bad = [
        imp
        for mod in kernels
        for imp in IMPORTS[mod]
        if "hecal.problem" in _dependencies(imp) or "Problem" in imp.names
    ]
    assert not bad, (
        "a kernel imports hecal.problem (take arrays; let the stage unpack the Problem):\n"
        + "\n".join(map(repr, bad))
    )


#: what experiments may import of the packages below it: their faces, their array layers and
#: the shipped robots (``dynid.models``, a module on dynid's face)
FACES = ("hecal", "hecal.batch", "dynid", "dynid.batch", "dynid.models", "robocal")


def _module_attribute_reads(path: Path) -> list[str]:
    """``hecal.x.y`` / ``dynid.x.y`` read as attributes in the code of ``path`` where ``hecal.x``
    is a module (a reach past the face that an import check does not see)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in ("hecal", "dynid")
            and f"{node.value.id}.{node.attr}" in MODULES
            and f"{node.value.id}.{node.attr}" not in FACES
        ):
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value.id}.{node.attr}")
    return out


def test_experiments_use_only_the_faces_and_the_array_layers():
    mods = [m for m in MODULES if _package(m) == "experiments"]
    bad = [
        repr(imp)
        for mod in mods
        for imp in IMPORTS[mod]
        if _package(imp.module) in ("hecal", "dynid", "robocal")
        and (imp.module not in FACES and not imp.module.startswith("robocal."))
    ]
    bad += [line for mod in mods for line in _module_attribute_reads(MODULES[mod])]
    assert not bad, (
        f"experiments reaches past {FACES} (add the name to a face or an array layer):\n"
        + "\n".join(bad)
    )


def test_one_docstring_style():
    """Prose docstrings (``name``: meaning), as in dynid and robocal: no Google-style section
    headers (``Args:``, ``Returns:``, ...) on a line of their own."""
    header = re.compile(r"^\s+(Args|Arguments|Returns|Raises|Yields|Examples?|Notes?):\s*$")
    bad = [
        f"{path.relative_to(ROOT)}:{k + 1}: {line.strip()}"
        for path in MODULES.values()
        for k, line in enumerate(path.read_text().splitlines())
        if header.match(line)
    ]
    assert not bad, "Google-style docstring sections:\n" + "\n".join(bad)


def _private_imports(imps: list[Import], importer: str) -> list[Import]:
    """The imports of module ``importer`` that take a private name of another module, or reach
    into a private module (``pkg._mod``) from outside ``pkg`` (inside its package a private
    module is an internal one, whose public names its siblings share)."""
    bad = []
    for imp in imps:
        if _package(imp.module) not in LAYER or imp.module == importer:
            continue
        parts = imp.module.split(".")
        for k, part in enumerate(parts):
            inside = importer.startswith(".".join(parts[:k]) + ".") if k else False
            if _is_private(part) and not inside:
                bad.append(imp)
                break
        else:
            if any(_is_private(n) for n in imp.names):
                bad.append(imp)
    return bad


@pytest.mark.parametrize("package", PACKAGES)
def test_no_private_names_across_modules(package):
    bad = [
        imp
        for mod, imps in IMPORTS.items()
        if _package(mod) == package
        for imp in _private_imports(imps, mod)
    ]
    assert not bad, f"{package} imports private names of other modules:\n" + (
        "\n".join(map(repr, bad))
    )


def test_tests_import_private_names_only_from_their_helpers():
    bad = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        bad += _private_imports(_imports(path, f"tests.{path.stem}"), f"tests.{path.stem}")
    assert not bad, "tests import private names of the packages:\n" + "\n".join(map(repr, bad))


def _submodule_names(package: str) -> set[str]:
    return {m.rpartition(".")[2] for m in MODULES if m.startswith(package + ".")}


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_named_like_a_module(package):
    names = _submodule_names(package)
    bad = []
    for mod, path in MODULES.items():
        if _package(mod) != package:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name in names:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: def {node.name}")
        if path.name != "__init__.py":
            continue
        subs = {m.rpartition(".")[2] for m in MODULES if m.rpartition(".")[0] == mod}
        for imp in IMPORTS[mod]:
            for name in imp.names:
                if name in subs and f"{imp.module}.{name}" != f"{mod}.{name}":
                    bad.append(f"{imp!r}: binds {mod}.{name} to {imp.module}.{name}")
    assert not bad, f"{package}: names that hide a module:\n" + "\n".join(bad)


def _lazy_table(path: Path) -> dict[str, str] | None:
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets
        ):
            return ast.literal_eval(node.value)
    return None


@pytest.mark.parametrize("package", PACKAGES)
def test_the_lazy_face_agrees_with_its_type_checking_imports(package):
    """Each ``__init__``'s table of public names (``robocal.lazy``) names, for every name, the
    module that its ``TYPE_CHECKING`` import takes it from, and nothing else is re-exported."""
    path = ROOT / package / "__init__.py"
    table = _lazy_table(path)
    assert table is not None, f"{package}/__init__.py has no _EXPORTS table"
    imported = {}
    for imp in IMPORTS[package]:
        if _package(imp.module) not in LAYER or imp.module in ("robocal.runtime", "robocal.lazy"):
            continue  # the face's machinery, not a re-export
        for name in imp.names:
            sub = f"{imp.module}.{name}"
            imported[name] = sub if sub in MODULES else imp.module
    absolute = {n: (f"{package}{m}" if m.startswith(".") else m) for n, m in table.items()}
    resolved = {n: (f"{m}.{n}" if f"{m}.{n}" in MODULES else m) for n, m in absolute.items()}
    assert {n: imported.get(n) for n in table} == resolved
    assert set(imported) - {n for n in imported if n.startswith("_")} == set(table)


SCRIPTS = sorted(p for d in ("benchmarks", "validation") for p in (ROOT / d).glob("*.py"))


def test_the_scripts_are_walked():
    # guards the two tests below: no scripts found would pass them vacuously
    assert {p.parent.name for p in SCRIPTS} == {"benchmarks", "validation"}


def test_benchmarks_and_validation_import_no_private_names():
    bad = []
    for path in SCRIPTS:
        name = f"{path.parent.name}.{path.stem}"
        bad += [
            imp
            for imp in _private_imports(_imports(path, name), name)
            if _package(imp.module) in LAYER
        ]
    assert not bad, "scripts import private names of the packages:\n" + "\n".join(map(repr, bad))


def _module_aliases(tree: ast.AST, path: Path, module: str) -> dict[str, str]:
    """The local names of a file bound to modules of the packages (``import hecal.ml.noise as
    noise``, ``from hecal.ml import noise``, ``import robocal``)."""
    package = _enclosing_package(path, module)
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _package(a.name) in LAYER:
                    # ``import a.b`` binds ``a``; ``import a.b as c`` binds ``c`` to ``a.b``
                    top = a.name.split(".")[0]
                    out[a.asname or top] = a.name if a.asname else top
        elif isinstance(node, ast.ImportFrom):
            base = _from_target(node, package)
            for a in node.names:
                if f"{base}.{a.name}" in MODULES:
                    out[a.asname or a.name] = f"{base}.{a.name}"
    return out


def _dotted(node: ast.AST) -> list[str] | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return [node.id, *reversed(parts)]


def _private_attribute_reads(path: Path, module: str) -> list[str]:
    """``module._name`` reads of another module's private name: through a name bound to a module
    of the packages (``noise._helper``, ``hecal.ml.noise._helper``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases = _module_aliases(tree, path, module)
    bad = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not _is_private(node.attr):
            continue
        chain = _dotted(node.value)
        if not chain or chain[0] not in aliases:
            continue
        target = ".".join([aliases[chain[0]], *chain[1:]])
        if target in MODULES and target != module:
            bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {target}.{node.attr}")
    return bad


def test_no_private_attribute_reads_across_modules():
    files = [(p, m) for m, p in MODULES.items()]
    files += [(p, f"tests.{p.stem}") for p in sorted((ROOT / "tests").rglob("test_*.py"))]
    files += [(p, f"{p.parent.name}.{p.stem}") for p in SCRIPTS]
    bad = [b for path, mod in files for b in _private_attribute_reads(path, mod)]
    assert not bad, "private names read through another module:\n" + "\n".join(bad)
