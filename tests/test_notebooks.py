"""The walkthrough notebooks (``notebooks/*.ipynb``) execute without errors under ``VWARP_QUICK=1``.

Each notebook runs in a fresh ``python3`` Jupyter kernel (nbclient) whose working directory is a
temporary folder shared by all notebooks of the session, with ``VWARP_NB_DIR`` pointing into it: the
notebooks run in file order, so 04 evaluates the policies trained by 03 and 05 views the rollouts
recorded by 04 (each notebook also runs alone: it trains or records what it misses). A failing cell
fails the test with the cell's traceback. The notebooks are committed without outputs, which is
checked too.

Run just these: ``pytest tests/test_notebooks.py -s -n 0`` (``-s`` shows the per-notebook durations; ``-n 0``
in one process, as pytest-xdist's workers do not pass printed output on).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT_S = 1200  # per cell; the slowest cells (two short PPO runs) take ~1-3 min on 2 CPU cores

DURATIONS: dict[str, float] = {}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """One working directory for all notebooks (03's runs feed 04, 04's rollouts feed 05)."""
    return tmp_path_factory.mktemp("notebooks")


def test_notebooks_found():
    names = [p.name for p in NOTEBOOKS]
    assert names == sorted(names) and len(names) >= 5, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count"))]
    assert not dirty, f"{path.name}: cells {dirty} carry outputs; clear them before committing"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, workdir, monkeypatch):
    monkeypatch.setenv("VWARP_QUICK", "1")
    monkeypatch.setenv("VWARP_NB_DIR", str(workdir / "out"))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(workdir)}},
        allow_errors=False,
    )
    t0 = time.time()
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as e:
        pytest.fail(f"{path.name} failed after {time.time() - t0:.0f} s:\n{e}", pytrace=False)
    DURATIONS[path.name] = time.time() - t0
    print(f"\n{path.name}: {DURATIONS[path.name]:.1f} s (total so far {sum(DURATIONS.values()):.1f} s)")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
