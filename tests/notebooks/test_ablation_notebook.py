"""notebooks/ablation_results.ipynb on the report of a tiny fake multirun: it reads report.csv and draws each run."""
import json
from pathlib import Path

import matplotlib
import numpy as np

from mvsmamba.tools import report
from mvsmamba.visualization.ablation import (
    figure_points,
    paper_report_rows,
    read_report_csv,
)

ROOT = Path(__file__).resolve().parents[2]
from helpers.notebooks import code_cells

NOTEBOOK = ROOT / "notebooks" / "ablation_results.ipynb"


def fake_multirun(folder, pointcloud=False):
    """Three runs of the aggregation table, as src/train.py writes their results.json."""
    runs = {"dm_sdm": (5.0, 1_310_652, 0.9, 2.5), "none": (6.0, 983_228, 0.5, 2.0), "dcn": (5.5, 1_647_480, 1.4, 3.0)}
    for index, (choice, (mae, params, seconds, memory)) in enumerate(runs.items()):
        record = {"task": "ablation_aggregation", "overrides": [f"aggregation={choice}"],
                  "choices": {"aggregation": choice}, "params": params,
                  "metrics": {"test": {"mae": mae, "rmse": 2 * mae, "prec_1mm": 50.0, "prec_2mm": 60.0,
                                       "prec_4mm": 70.0}},
                  "efficiency": {"time_per_sample_s": seconds, "peak_memory_gb": memory}}
        if pointcloud:
            record["pointcloud"] = {"overall": mae / 20, "acc": mae / 19, "comp": mae / 21}
        (folder / str(index)).mkdir(parents=True)
        (folder / str(index) / "results.json").write_text(json.dumps(record))
    report.main([str(folder)])
    return folder / "report.csv"


def run_notebook(namespace_overrides):
    matplotlib.use("Agg")
    namespace = {}
    for source, tags in code_cells(NOTEBOOK):
        exec(compile(source, NOTEBOOK.name, "exec"), namespace)
        if "parameters" in tags:
            namespace.update(namespace_overrides)
    return namespace


def scatter_offsets(figure):
    return [np.asarray(c.get_offsets()) for axis in figure.axes for c in axis.collections]


def test_notebook_plots_every_run_of_the_report(tmp_path):
    csv_path = fake_multirun(tmp_path / "sweep")
    namespace = run_notebook({"REPORT_CSV": str(csv_path)})
    rows, figure = namespace["rows"], namespace["figure"]
    assert [r["row"] for r in rows] == ["none", "dcn", "dm_sdm"]  # the paper's row order
    assert len(figure.axes) == 4  # (ours, paper) x (time, params)
    ours_time = scatter_offsets(figure)[0]
    assert sorted(ours_time[:, 0]) == [0.5, 0.9, 1.4] and sorted(ours_time[:, 1]) == [5.0, 5.5, 6.0]  # MAE: no clouds
    assert np.allclose(sorted(scatter_offsets(figure)[1][:, 0]), [0.983228, 1.310652, 1.64748])


def test_point_cloud_results_make_overall_the_accuracy_axis(tmp_path):
    rows = read_report_csv(fake_multirun(tmp_path / "sweep", pointcloud=True))
    assert [p[2] for p in figure_points(rows, "ours", "overall", "time")] == [0.3, 0.275, 0.25]
    assert run_notebook({"REPORT_CSV": str(tmp_path / "sweep" / "report.csv")})["figure"].axes[0].get_ylabel() \
        == "overall (mm)"


def test_without_a_report_the_paper_table_is_shown():
    namespace = run_notebook({})
    assert len(namespace["rows"]) == len(paper_report_rows("aggregation")) == 8
    assert len(namespace["figure"].axes) == 2  # the paper's row only
