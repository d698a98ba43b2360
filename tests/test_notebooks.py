"""The notebooks (``notebooks/NN_name.ipynb``): each executes top to bottom at its small size
(``JAXFTC_NB_SIZE=small``) in a fresh ``python3`` kernel (nbclient) without error, and each
committed ``.ipynb`` equals what ``notebooks/_build.py`` generates from its percent-format
``.py`` source, with no outputs stored.

Execution times are printed (``capsys.disabled``), e.g. ``python -m pytest -q
tests/test_notebooks.py``.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
#: seconds per cell before nbclient gives up (a small-size notebook takes well under a minute)
CELL_TIMEOUT = 300


def _load_builder():
    spec = importlib.util.spec_from_file_location("_jaxftc_nb_build", NB_DIR / "_build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BUILD = _load_builder()
SOURCES = {src.stem: src for src in BUILD.SOURCES}


def test_notebooks_found():
    assert {"01_thesis_chapter3", "02_thesis_chapter4", "03_monte_carlo", "04_gradient_tuning",
            "05_your_own_plant"} <= set(SOURCES), sorted(SOURCES)


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_notebook_up_to_date_and_stripped(name):
    path = BUILD.target(SOURCES[name])
    assert path.is_file(), f"{path.name} missing: run python notebooks/_build.py"
    stored = nbformat.read(path, as_version=4)
    fresh = BUILD.build_notebook(SOURCES[name])
    got = [(c.cell_type, c.source) for c in stored.cells]
    want = [(c.cell_type, c.source) for c in fresh.cells]
    assert got == want, f"{path.name} is out of date with {name}.py: run python notebooks/_build.py"
    for i, c in enumerate(stored.cells):
        if c.cell_type == "code":
            assert c.outputs == [] and c.execution_count is None, (
                f"{path.name} cell {i} has stored outputs: regenerate it with _build.py")
    assert path.read_text() == BUILD.render(fresh), f"{path.name}: regenerate with _build.py"


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_notebook_executes_small(name, monkeypatch, capsys):
    monkeypatch.setenv("JAXFTC_NB_SIZE", "small")  # inherited by the kernel
    nb = nbformat.read(BUILD.target(SOURCES[name]), as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT,
                                     resources={"metadata": {"path": str(NB_DIR)}})
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError (with the traceback) on any error
    wall = time.perf_counter() - t0
    images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
                 for o in c.outputs)
    with capsys.disabled():
        print(f"\n{name}.ipynb: executed (small) in {wall:.1f} s, {images} figure(s)")
    assert images >= 1, f"{name}: no figure was displayed (inline backend lost?)"
