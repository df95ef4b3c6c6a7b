"""The one builder of the notebooks: a generator ``_make_NN_name.py`` lists its ``CELLS`` with
:func:`md` and :func:`code` and calls :func:`main`, which writes ``NN_name.ipynb`` beside it
(outputs cleared). ``tests/test_notebooks_sources.py`` rebuilds every notebook in memory and
checks that the committed ``.ipynb`` holds the same cells.

Regenerate one: ``.venv/bin/python notebooks/_make_01_hand_eye_closed_form.py``.
"""

from __future__ import annotations

from pathlib import Path
from textwrap import dedent

import nbformat

KERNELSPEC = {"name": "python3", "display_name": "Python 3", "language": "python"}


def md(text: str) -> tuple[str, str]:
    """A markdown cell (the text dedented and stripped)."""
    return ("markdown", dedent(text).strip())


def code(text: str) -> tuple[str, str]:
    """A code cell (the text dedented and stripped)."""
    return ("code", dedent(text).strip())


def notebook(cells) -> nbformat.NotebookNode:
    """The notebook of ``cells`` (``(kind, source)`` pairs from :func:`md` / :func:`code`)."""
    new = {"markdown": nbformat.v4.new_markdown_cell, "code": nbformat.v4.new_code_cell}
    nb = nbformat.v4.new_notebook()
    nb.cells = [new[kind](source) for kind, source in cells]
    for i, cell in enumerate(nb.cells):
        cell.id = f"cell-{i:02d}"  # stable ids: a regenerated notebook differs only where it changed
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    return nb


def target(generator: str | Path) -> Path:
    """``notebooks/_make_NN_name.py`` -> ``notebooks/NN_name.ipynb``."""
    generator = Path(generator).resolve()
    return generator.with_name(generator.stem.removeprefix("_make_") + ".ipynb")


def main(generator: str | Path, cells) -> Path:
    """Write the notebook of ``cells`` next to ``generator`` and return its path."""
    out = target(generator)
    nbformat.write(notebook(cells), out)
    print(f"wrote {out}")
    return out
