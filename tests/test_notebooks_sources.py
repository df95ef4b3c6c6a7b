"""The committed notebooks are what their generators produce (cell types and sources; outputs
and metadata are not compared): rebuilt in memory with ``notebooks/_build.py``."""

import runpy
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
GENERATORS = sorted(NOTEBOOKS.glob("_make_*.py"))


def test_every_notebook_has_a_generator():
    built = {p.stem.removeprefix("_make_") for p in GENERATORS}
    committed = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    assert built == committed and len(built) == 7


@pytest.mark.parametrize("generator", GENERATORS, ids=lambda p: p.stem)
def test_committed_notebook_matches_its_generator(generator, monkeypatch):
    monkeypatch.syspath_prepend(str(NOTEBOOKS))
    from _build import notebook, target

    cells = runpy.run_path(str(generator))["CELLS"]  # not __main__: writes nothing
    built = notebook(cells)
    committed = nbformat.read(target(generator), as_version=4)
    assert [(c.cell_type, c.source) for c in committed.cells] == [
        (c.cell_type, c.source) for c in built.cells
    ], f"{target(generator).name} differs from {generator.name}: run the generator again"
