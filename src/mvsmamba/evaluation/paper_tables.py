"""The paper's ablation tables, keyed by this project's config names, for side-by-side reports.

Each :class:`PaperTable` holds the paper's caption, its row labels, and two blocks of numbers: ``main`` (the main
tables: DTU point clouds, the main table's MAE, GPU memory and time at 832x1152 with 5 views, parameters; the views
table: Tanks-and-Temples F-scores) and ``depth`` (the appendix depth tables: MAE, RMSE, precision at 1/2/4 mm, at
832x1152 on DTU). :data:`COLUMNS` names every column with its unit and direction.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

MAIN_COLUMNS = ("overall", "acc", "comp", "main_mae", "gpu_gb", "time_s", "params_m")
DEPTH_COLUMNS = ("mae", "rmse", "prec_1mm", "prec_2mm", "prec_4mm")


@dataclass(frozen=True)
class Column:
    """A column's heading, unit and whether lower is better."""

    heading: str
    unit: str
    lower_is_better: bool = True

    def title(self) -> str:
        arrow = "↓" if self.lower_is_better else "↑"
        return f"{self.heading} ({self.unit}) {arrow}" if self.unit else f"{self.heading} {arrow}"


#: every column a report can show: the paper's names, units and directions
COLUMNS: dict[str, Column] = {
    "overall": Column("Overall", "mm"), "acc": Column("Acc.", "mm"), "comp": Column("Comp.", "mm"),
    "main_mae": Column("MAE, main table", "mm"), "gpu_gb": Column("GPU", "GB"), "time_s": Column("Time", "s"),
    "params_m": Column("Params", "M"),
    "mae": Column("MAE", "mm"), "rmse": Column("RMSE", "mm"), "prec_1mm": Column("Prec. 1mm", "%", False),
    "prec_2mm": Column("Prec. 2mm", "%", False), "prec_4mm": Column("Prec. 4mm", "%", False),
    "tanks_intermediate": Column("Intermediate F-score", "%", False),
    "tanks_advanced": Column("Advanced F-score", "%", False),
}


@dataclass(frozen=True)
class PaperTable:
    """One ablation table of the paper.

    axis: the swept config key (a group such as ``aggregation``, or ``data.n_views,test_views`` for the views
    table); labels: config row -> the paper's row label, in the paper's order; main / depth: config row ->
    {column: value}; setting: what the paper measured the table on."""

    caption: str
    axis: str
    row_header: str
    labels: Mapping[str, str]
    main: Mapping[str, Mapping[str, float]]
    depth: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    setting: str = "DTU evaluation set, 5 views at 832x1152, trained on DTU at 512x640"

    def rows(self) -> list[str]:
        return list(self.labels)


def _rows(rows: dict[str, tuple], columns=MAIN_COLUMNS) -> dict[str, dict[str, float]]:
    return {name: dict(zip(columns, values)) for name, values in rows.items()}


_FULL_DEPTH = (9.59, 27.78, 66.01, 78.06, 84.09)

TABLES: dict[str, PaperTable] = {
    "components": PaperTable(
        "Tab. 3 / Tab. 11: Ablation study of each component in MVSMamba.", "aggregation", "Modules",
        {"dm_sdm": "full", "sdm": "w/o DM", "dm": "w/o SDM", "dm_sdm_nomlp": "w/o MLP"},
        _rows({"dm_sdm": (0.287, 0.314, 0.260, 5.21, 2.82, 0.111, 1.31),
               "sdm": (0.295, 0.317, 0.272, 5.58, 2.82, 0.104, 1.15),
               "dm": (0.289, 0.317, 0.261, 5.45, 2.82, 0.097, 1.15),
               "dm_sdm_nomlp": (0.293, 0.315, 0.271, 5.23, 2.82, 0.108, 1.24)}),
        _rows({"dm_sdm": _FULL_DEPTH, "sdm": (11.29, 30.72, 64.16, 76.46, 82.58),
               "dm": (10.63, 30.41, 66.75, 78.54, 84.34), "dm_sdm_nomlp": (8.72, 26.04, 65.58, 77.89, 83.96)},
              DEPTH_COLUMNS)),
    "aggregation": PaperTable(
        "Tab. 4 / Tab. 12: Comparison of different feature aggregation modules and scan strategies.", "aggregation",
        "Methods",
        {"none": "w/o Aggregation", "dcn": "w/ DCN", "fmt": "w/ FMT", "et": "w/ ET", "vmamba": "w/ VMamba",
         "evmamba": "w/ EVMamba", "jamma": "w/ JamMa", "dm_sdm": "MVSMamba"},
        _rows({"none": (0.305, 0.315, 0.295, 6.12, 2.78, 0.09, 0.98),
               "dcn": (0.295, 0.310, 0.280, 5.84, 4.35, 0.55, 1.65),
               "fmt": (0.296, 0.311, 0.281, 5.93, 2.85, 0.19, 1.27),
               "et": (0.291, 0.310, 0.272, 5.62, 2.91, 0.17, 1.09),
               "vmamba": (0.291, 0.310, 0.272, 5.30, 2.82, 0.13, 1.31),
               "evmamba": (0.298, 0.320, 0.276, 5.81, 2.82, 0.11, 1.31),
               "jamma": (0.301, 0.318, 0.284, 6.01, 2.82, 0.11, 1.31),
               "dm_sdm": (0.287, 0.314, 0.260, 5.21, 2.82, 0.11, 1.31)}),
        _rows({"none": (10.31, 30.06, 63.28, 76.29, 82.79), "dcn": (11.73, 32.83, 65.01, 77.11, 82.88),
               "fmt": (17.83, 45.98, 64.01, 75.50, 80.89), "et": (13.24, 35.34, 65.52, 77.33, 83.08),
               "vmamba": (11.58, 30.83, 65.63, 77.57, 83.39), "evmamba": (12.59, 33.78, 64.91, 77.16, 83.06),
               "jamma": (15.89, 40.08, 57.53, 71.95, 79.49), "dm_sdm": _FULL_DEPTH}, DEPTH_COLUMNS)),
    "scales": PaperTable(
        "Tab. 5: Ablation study on multi-scale aggregation in DM and SDM modules across FPN scales.", "aggregation",
        "Modules",
        {"dm": "DM (s=0)", "dm_s01": "DM (s=0,1)", "dm_s012": "DM (s=0,1,2)", "dm_s0123": "DM (s=0,1,2,3)",
         "dm_sdm": "DM (s=0) + SDM (s=1)", "dm_sdm_s12": "DM (s=0) + SDM (s=1,2)",
         "dm_sdm_s123": "DM (s=0) + SDM (s=1,2,3)"},
        _rows({"dm": (0.289, 0.317, 0.261, 5.34, 2.82, 0.10, 1.15),
               "dm_s01": (0.295, 0.320, 0.270, 5.41, 2.82, 0.11, 1.20),
               "dm_s012": (0.292, 0.320, 0.294, 5.38, 2.82, 0.17, 1.21),
               "dm_s0123": (0.294, 0.318, 0.270, 5.49, 2.82, 0.31, 1.22),
               "dm_sdm": (0.287, 0.314, 0.260, 5.21, 2.82, 0.11, 1.31),
               "dm_sdm_s12": (0.293, 0.316, 0.270, 5.27, 2.82, 0.16, 1.31),
               "dm_sdm_s123": (0.296, 0.318, 0.274, 5.35, 3.38, 0.35, 1.31)})),
    "concatenation": PaperTable(
        "Tab. 6 / Tab. 13: Ablation study of different feature concatenation.", "aggregation", "Methods",
        {"concat_source_static": "Source-centered static", "concat_reference_static": "Reference-centered static",
         "concat_source_dynamic": "Source-centered dynamic", "dm_sdm": "Reference-centered dynamic"},
        _rows({"concat_source_static": (0.300, 0.318, 0.282, 5.42),
               "concat_reference_static": (0.294, 0.310, 0.278, 5.28),
               "concat_source_dynamic": (0.296, 0.312, 0.280, 5.39),
               "dm_sdm": (0.287, 0.314, 0.260, 5.23)}),
        _rows({"concat_source_static": (12.11, 33.09, 64.07, 76.90, 82.97),
               "concat_reference_static": (9.97, 27.97, 63.93, 76.90, 83.15),
               "concat_source_dynamic": (10.21, 28.67, 64.54, 76.99, 83.22), "dm_sdm": _FULL_DEPTH}, DEPTH_COLUMNS)),
    "sharing": PaperTable(
        "Tab. 7 / Tab. 14: Ablation study on weight sharing.", "aggregation", "Sharing",
        {"dm_sdm_shared": "shared", "dm_sdm": "not shared"},
        {"dm_sdm_shared": dict(overall=0.289, acc=0.314, comp=0.264, main_mae=5.36, params_m=1.21),
         "dm_sdm": dict(overall=0.287, acc=0.314, comp=0.260, main_mae=5.21, params_m=1.31)},
        _rows({"dm_sdm_shared": (10.67, 29.74, 66.00, 77.88, 83.76), "dm_sdm": _FULL_DEPTH}, DEPTH_COLUMNS)),
    "loss": PaperTable(
        "Tab. 10 / Tab. 15: Ablation study on loss function.", "loss", "Loss", {"l1": "L1", "ce": "CE"},
        _rows({"l1": (0.302, 0.319, 0.285, 5.21), "ce": (0.287, 0.314, 0.260, 5.21)}),
        _rows({"l1": (9.27, 25.64, 67.60, 78.01, 83.60), "ce": _FULL_DEPTH}, DEPTH_COLUMNS)),
    # rows "train views,test views"; each trained model is tested at every count of test_views
    "views": PaperTable(
        "Tab. 16: Ablation study of the total number of training and testing views (reference and source views).",
        "data.n_views,test_views", "Train, Test",
        {"7,21": "7, 21", "9,21": "9, 21", "11,21": "11, 21", "11,11": "11, 11"},
        {"7,21": dict(tanks_intermediate=65.00, tanks_advanced=39.28),
         "9,21": dict(tanks_intermediate=66.46, tanks_advanced=42.27),
         "11,21": dict(tanks_intermediate=67.67, tanks_advanced=43.32),
         "11,11": dict(tanks_intermediate=65.90, tanks_advanced=41.82)},
        setting="Tanks-and-Temples F-score means, 2K, after fine-tuning on BlendedMVS"),
}
