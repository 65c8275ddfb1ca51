"""docs/evaluation.md's "Reproducing the paper's numbers" table is what the configs give: each row's command is
composed as the entry point composes it, and its network size, views, depth range and fusion are checked."""
import inspect
from pathlib import Path

import hydra
import numpy as np
import pytest
from omegaconf import OmegaConf

from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.data.dtu import DTUTrainDataset
from mvsmamba.data.io import Camera
from mvsmamba.data.mvs_eval import MVSEvalDataset, depth_range, prepare_view

DOC = Path(__file__).resolve().parents[2] / "docs" / "evaluation.md"
CONF = Path(__file__).resolve().parents[2] / "conf"


def rows() -> list[list[str]]:
    text = DOC.read_text().split("## Reproducing the paper's numbers", 1)[1]
    lines = [line for line in text.splitlines() if line.startswith("| ") and "`python" in line]
    assert len(lines) >= 8
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines]


def network_size(cfg, file_size: tuple[int, int]) -> tuple[int, int]:
    """(H, W) of the network's input for files of ``file_size``, by the rules of the config's reader."""
    cls = hydra.utils.get_class(cfg.data.dataset._target_)
    options = OmegaConf.to_container(cfg.data.options, resolve=True)
    if issubclass(cls, MVSEvalDataset):
        image = np.zeros((*file_size, 3), np.uint8)
        prepared, _ = prepare_view(image, np.eye(3), options.get("crop_size"), options.get("max_size"), "doc",
                                   options.get("image_size"), options.get("interpolation", "linear"))
        return prepared.shape[:2]
    if issubclass(cls, DTUTrainDataset):
        return tuple(options["raw_crop"]) if options.get("raw") else file_size
    assert issubclass(cls, BlendedMVSDataset)
    assert tuple(options["image_size"]) == file_size  # the reader takes files of that size only
    return file_size


def stated_range(cfg) -> tuple[float, float]:
    """DTU's depth range for its "425 2.5" depth lines, by the config's reader."""
    cls = hydra.utils.get_class(cfg.data.dataset._target_)
    options = OmegaConf.to_container(cfg.data.options, resolve=True)
    defaults = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()}
    interval_scale = options.get("interval_scale", defaults["interval_scale"])
    num_depths = options.get("num_depths", defaults["num_depths"])
    camera = Camera(np.eye(4), np.eye(3), 425.0, 2.5)
    if issubclass(cls, MVSEvalDataset):
        return depth_range(camera, num_depths, interval_scale, options.get("depth_end", "span"))
    return 425.0, 425.0 + 2.5 * interval_scale * num_depths  # DTUTrainDataset's rule


@pytest.mark.parametrize("row", rows(), ids=lambda row: row[0])
def test_the_documented_command_gives_the_documented_settings(row, compose_config):
    paper, command, sizes, views, depths, fusion = row
    words = command.strip("`").split()
    script = Path(words[1]).stem
    cfg = compose_config(script, words[2:])
    file_size, expected = [tuple(int(v) for v in side.split("x")) for side in sizes.split(" -> ")]
    assert network_size(cfg, file_size) == expected, paper
    assert cfg.data.n_views == int(views), paper
    if depths.startswith("["):
        assert stated_range(cfg) == pytest.approx([float(v) for v in depths.strip("[]").split(",")], abs=0.005)
    if fusion != "-":
        name, confidence = (part.strip() for part in fusion.split(","))
        built = hydra.utils.instantiate(cfg.fusion, **({"scene": "Family"} if cfg.fusion.get("scene") else {}))
        reference = OmegaConf.load(CONF / "fusion" / f"{name}.yaml")
        if confidence == "per scene":
            assert cfg.fusion.scene == "auto" and cfg.fusion._target_ == reference._target_
        else:
            assert built.confidence_threshold == float(confidence), paper
            assert built.settings() == hydra.utils.instantiate(reference).settings(), paper
