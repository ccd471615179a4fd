"""Every notebook has its jupytext percent source (``notebooks/NN_name.py``), paired and in sync:
the same cells, the same sources. Edit either side, then ``jupytext --sync notebooks/*.ipynb``."""

from pathlib import Path

import jupytext
import nbformat
import pytest

from tdcr_lib.experiments.runner import study_notebooks

NOTEBOOKS = study_notebooks()


def _cells(nb):
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def test_every_notebook_is_paired():
    assert len(NOTEBOOKS) >= 5
    for path in NOTEBOOKS:
        assert path.with_suffix(".py").is_file(), f"{path.name} has no jupytext source {path.stem}.py"
        formats = nbformat.read(path, as_version=4).metadata.get("jupytext", {}).get("formats", "")
        assert formats == "ipynb,py:percent", f"{path.name}: jupytext formats {formats!r}"
    assert not list(Path(NOTEBOOKS[0].parent, "_build").glob("build_*.py")), "the hand-written builders are gone"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_pair_in_sync(path):
    ipynb = nbformat.read(path, as_version=4)
    text = jupytext.read(path.with_suffix(".py"))
    assert _cells(text) == _cells(ipynb), f"{path.name} and {path.stem}.py differ: run jupytext --sync {path}"
