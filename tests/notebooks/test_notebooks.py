"""Notebooks run top to bottom (their code cells, in order) on tiny data, and are committed without outputs."""
import json
from pathlib import Path

import matplotlib
import pytest
from helpers.notebooks import code_cells

ROOT = Path(__file__).resolve().parents[2]

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
SMALL = {"TRAIN_STEPS": 3, "IMAGE_SIZE": [64, 64], "N_VIEWS": 3}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_committed_without_outputs(path):
    for cell in json.loads(path.read_text())["cells"]:
        assert not cell.get("outputs") and cell.get("execution_count") is None


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_top_to_bottom(path, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.setenv("MVSMAMBA_ROOT", str(ROOT))
    monkeypatch.setenv("MVSMAMBA_WORK_DIR", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    namespace = {}
    for source, tags in code_cells(path):
        exec(compile(source, f"{path.name}", "exec"), namespace)
        if "parameters" in tags:
            namespace.update(SMALL)
    if "metrics" in namespace:
        assert set(namespace["metrics"]) >= {"mae", "rmse", "prec_1mm", "prec_2mm", "prec_4mm"}
        assert namespace["metrics"]["mae"] >= 0
