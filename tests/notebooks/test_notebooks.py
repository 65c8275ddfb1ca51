"""Notebooks run top to bottom in a real Jupyter kernel (nbclient) on tiny data, every figure cell shows a PNG, and
they are committed without outputs."""
import json
import os
from pathlib import Path

import pytest

nbclient = pytest.importorskip("nbclient", reason="the notebook tests need .[dev] (nbclient, ipykernel)")
nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: the quickstart's parameters for the tests (the ablation notebook needs none: without a report it shows the paper)
SMALL = {"quickstart.ipynb": "TRAIN_STEPS = 3\nIMAGE_SIZE = [64, 64]\nN_VIEWS = 3\n"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_committed_without_outputs(path):
    for cell in json.loads(path.read_text())["cells"]:
        assert not cell.get("outputs") and cell.get("execution_count") is None


def execute(path: Path, work: Path, parameters: str = "") -> "nbformat.NotebookNode":
    """The notebook run in a fresh python3 kernel in ``work``, ``parameters`` run right after its parameters cell
    (as papermill does)."""
    notebook = nbformat.read(path, as_version=4)
    if parameters:
        index = next(i for i, c in enumerate(notebook.cells) if "parameters" in c.metadata.get("tags", []))
        notebook.cells.insert(index + 1, nbformat.v4.new_code_cell(parameters, metadata={"tags": ["injected"]}))
    environment = {"MVSMAMBA_ROOT": str(ROOT), "MVSMAMBA_WORK_DIR": str(work), "PYTHONPATH": str(ROOT / "src")}
    old = {k: os.environ.get(k) for k in environment}
    os.environ.update(environment)  # the kernel inherits this process's environment
    try:
        client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                         resources={"metadata": {"path": str(work)}})
        client.execute()
    finally:
        for key, value in old.items():
            os.environ.pop(key) if value is None else os.environ.__setitem__(key, value)
    return notebook


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_in_a_kernel_and_every_figure_cell_shows_a_png(path, tmp_path):
    notebook = execute(path, tmp_path, SMALL.get(path.name, ""))
    figure_cells = [c for c in notebook.cells if "figure" in c.metadata.get("tags", [])]
    assert figure_cells, "a notebook without a figure cell"
    for cell in figure_cells:
        kinds = [set(o.get("data", {})) for o in cell.outputs if o.output_type in ("display_data", "execute_result")]
        assert any("image/png" in k for k in kinds), f"no image in the cell starting {cell.source[:60]!r}: {kinds}"
        texts = [o.get("data", {}).get("text/plain", "") for o in cell.outputs if o.output_type == "execute_result"]
        assert not any(t.startswith("<Figure") and "image/png" not in k for t, k in zip(texts, kinds))
    if path.name == "quickstart.ipynb":
        printed = "".join(o.get("text", "") for c in notebook.cells if c.cell_type == "code" for o in c.outputs
                          if o.output_type == "stream")
        assert "|error| colour scale: 0 to " in printed and "mm (95th percentile)" in printed
