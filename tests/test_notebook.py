"""The tutorial notebook (``examples/tutorial.ipynb``): stored without outputs, written against the
public API only, and it runs from top to bottom in a fresh Jupyter kernel."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from api_check import api_problems, icenav_names_used
from IPython.core.inputtransformer2 import TransformerManager
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "tutorial.ipynb"


def read_notebook() -> nbformat.NotebookNode:
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    return notebook


def notebook_code(notebook: nbformat.NotebookNode) -> str:
    """The code cells as one plain Python source, in order, as the kernel runs them (IPython
    magics turned into calls)."""
    transform = TransformerManager().transform_cell
    return "\n".join(transform(cell.source) for cell in notebook.cells
                     if cell.cell_type == "code")


def test_notebook_is_stored_without_outputs():
    notebook = read_notebook()
    assert notebook.metadata["kernelspec"]["name"] == "python3"
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"cell {index} holds outputs: clear them before committing")


def test_notebook_uses_only_the_public_api():
    code = notebook_code(read_notebook())
    problems = api_problems(code)
    assert problems == [], "\n".join(problems)
    used = icenav_names_used(code)
    # the steps of the tutorial: open a source, resolve, plan, fly, the whole protocol
    assert {"open_source", "resolve", "plan", "simulate", "run_experiment"} <= used, used


@pytest.mark.slow
def test_notebook_runs(tmp_path, monkeypatch):
    """Executes every cell in a fresh python3 kernel (working directory: ``tmp_path``), with
    Jupyter's inline figures as a reader gets them. A kernel that cannot start fails the test, it
    is not skipped."""
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel inherits it: keep figures inline
    notebook = read_notebook()
    client = NotebookClient(notebook, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on an error
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type == "code":
            assert cell.execution_count is not None, f"cell {index} did not run"
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert errors == [], (index, errors)
    text = "".join(o.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
                   for o in cell.outputs if o.output_type == "stream" and o.name == "stdout")
    for fragment in ("automatic start", "grounding_zone", "converged: True", "Policy", "QMDP"):
        assert fragment in text, fragment
    figures = sum("image/png" in o.get("data", {}) for cell in notebook.cells
                  if cell.cell_type == "code" for o in cell.outputs)
    assert figures >= 2, "the notebook draws the cavity and the tracks"
