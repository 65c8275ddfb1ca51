"""The network pretrained on the synthetic transfer scenes (``experiment=pretrain_synthetic``), shipped with the
package: ``from mvsmamba.pretrained import load; net = load()``, or ``python src/eval.py ckpt_path=pretrained``.

Nothing is downloaded: the weights are ``synthetic_transfer.ckpt`` beside this module, a native checkpoint (the
network's record and its weights, no optimizer state), and ``synthetic_transfer.json`` records what made it: the
command, commit, resolved config, training time, the transfer figures on held-out synthetic scenes, and the figure
:func:`sample_figures` gives on a fixed synthetic sample, which :func:`load` checks. ``python -m
mvsmamba.tools.export_pretrained`` writes both files from a finished run.
"""
from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn
from torch.utils.data import default_collate

from mvsmamba.checkpoints import CheckpointError, load_network
from mvsmamba.checkpoints.digest import vouch_for
from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.synthetic.transfer import generate_transfer
from mvsmamba.utils.digest import file_sha256

__all__ = ["FIXED_SAMPLE", "checkpoint_path", "load", "recorded_checkpoint", "renew_sidecar", "sample_figures",
           "sidecar", "sidecar_path"]

FOLDER = Path(__file__).resolve().parent
NAME = "synthetic_transfer"
#: the sample whose figures the sidecar records: a held-out transfer scene no training run uses, at 5 views
FIXED_SAMPLE = {"scene": "heldout_0999", "image_sizes": [[128, 192]], "n_views": 5, "seed": 0, "reference": 0}
#: how close a reloaded network's figures must be to the recorded ones (other CPUs take other kernel paths)
TOLERANCE = 1e-3


def checkpoint_path(folder: str | Path = FOLDER) -> Path:
    """The shipped checkpoint file (FileNotFoundError, saying how to make one, where none is shipped)."""
    path = Path(folder) / f"{NAME}.ckpt"
    if not path.is_file():
        raise FileNotFoundError(f"no pretrained checkpoint at {path}: this installation ships none; train one with "
                                "`python src/train.py experiment=pretrain_synthetic` and export it with "
                                "`python -m mvsmamba.tools.export_pretrained <run folder>`")
    return path


def sidecar_path(folder: str | Path = FOLDER) -> Path:
    return Path(folder) / f"{NAME}.json"


def sidecar(folder: str | Path = FOLDER) -> dict[str, Any]:
    """What made the shipped checkpoint (see the module docstring)."""
    path = sidecar_path(folder)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the pretrained checkpoint's record is missing")
    return json.loads(path.read_text())


def renew_sidecar(updates: Mapping[str, Any], folder: str | Path = FOLDER) -> Path:
    """Rewrite the sidecar after a tool changed the shipped checkpoint's record in place: the file's new size and
    SHA-256, and ``updates`` (top-level keys); returns the sidecar's path."""
    path, record = checkpoint_path(folder), sidecar(folder)
    record.update({"bytes": path.stat().st_size, "sha256": file_sha256(path), **updates})
    sidecar_path(folder).write_text(json.dumps(record, indent=1) + "\n")
    return sidecar_path(folder)


def recorded_checkpoint(folder: str | Path = FOLDER) -> Path:
    """The shipped checkpoint file, after checking that it is the one its sidecar records (size and SHA-256):
    :class:`CheckpointError` where it is not, FileNotFoundError where either file is missing. (The file has no
    content digest of its own: its sidecar's SHA-256 covers every byte.)"""
    path, record = checkpoint_path(folder), sidecar(folder)
    if path.stat().st_size != record.get("bytes") or file_sha256(path) != record.get("sha256"):
        raise CheckpointError(f"{path} is not the file its sidecar {sidecar_path(folder).name} records (size or "
                              "SHA-256 differ): export the run again with `python -m mvsmamba.tools.export_pretrained`")
    vouch_for(path, f"the SHA-256 its sidecar {sidecar_path(folder).name} records")  # not "not verified" when read
    return path


def sample_figures(net: nn.Module) -> dict[str, float]:
    """The network's depth on :data:`FIXED_SAMPLE` (generated into a temporary folder): ``rel_mae`` (% of depth)
    and ``mean_depth`` (the sample's normalised units) over the valid pixels."""
    spec = FIXED_SAMPLE
    with tempfile.TemporaryDirectory() as tmp:
        generate_transfer(tmp, [spec["scene"]], spec["image_sizes"], n_views=8, seed=spec["seed"], workers=1)
        dataset = BlendedMVSDataset(tmp, [spec["scene"]], split="val", n_views=spec["n_views"],
                                    image_size="per_scene")
        index = next(i for i, (_, ref, _) in enumerate(dataset.samples) if ref == spec["reference"])
        batch = default_collate([dataset[index]])
    with torch.no_grad():
        depth = net.eval()(batch["imgs"], batch["proj_matrices"], batch["depth_values"])["depth"]
    gt, mask = batch["depth"]["stage4"], batch["mask"]["stage4"] > 0.5
    return {"rel_mae": float(100 * ((depth - gt).abs() / gt)[mask].mean()), "mean_depth": float(depth[mask].mean())}


def load(scan_backend: str | None = None, check: bool = True, folder: str | Path = FOLDER) -> nn.Module:
    """The pretrained network in eval mode, from the file its sidecar records (:func:`recorded_checkpoint`).
    ``check``: its figures on the fixed sample must also equal the sidecar's (within :data:`TOLERANCE`, relative),
    else :class:`CheckpointError`."""
    net = load_network(recorded_checkpoint(folder), scan_backend)
    if check:
        recorded = sidecar(folder)["fixed_sample"]["figures"]
        measured = sample_figures(net)
        wrong = {k: (measured[k], v) for k, v in recorded.items()
                 if not math.isclose(measured[k], v, rel_tol=TOLERANCE, abs_tol=1e-6)}
        if wrong:
            raise CheckpointError(f"{checkpoint_path(folder)}: figures on the fixed sample (measured, recorded) "
                                  f"{wrong} differ from its sidecar")
    return net.eval()
