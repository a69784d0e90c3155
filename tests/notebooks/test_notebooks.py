"""Every notebook in notebooks/ executes top to bottom at small sizes (its cells carry their own
assertions), prints its key output line, and is stored in git with its outputs stripped, opening with
what it shows and ending with what to try next."""
import re

import nbformat
import pytest
from nbclient import NotebookClient

from tests.helpers.paths import NOTEBOOKS as NOTEBOOK_DIR

NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))

# notebook -> a line its run must print (the result it exists to show)
KEY_LINES = {
    "01_quickstart.ipynb": "executed vs imagined final state: discrete parts equal",
    "02_exactness.ipynb": "TV(target, Power-SMC) =",
    "03_world_models.ipynb": "world model comparison:",
    "04_results.ipynb": "summary.json reproduced from the episode files",
}


def test_every_notebook_has_a_key_line():
    assert sorted(p.name for p in NOTEBOOKS) == sorted(KEY_LINES)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_stored_stripped_and_framed(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code), "strip the outputs"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    assert nb.cells[-1].cell_type == "markdown" and "What to try next" in nb.cells[-1].source
    # a cell that swallows an exception and carries on is a skip in disguise (the suite allows none)
    swallowing = [c.source for c in code if re.search(r"^\s*except\b(?!.*:\s*raise)", c.source, flags=re.M)]
    assert not swallowing, swallowing


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, toy_policy):  # toy_policy: trained once into the run's cache, which the notebooks read
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not any(o.get("output_type") == "error" for o in outputs)
    assert any(KEY_LINES[path.name] in o.get("text", "") for o in outputs), KEY_LINES[path.name]
