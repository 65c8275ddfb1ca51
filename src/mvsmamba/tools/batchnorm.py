"""Does a trained network's evaluation depend on stale BatchNorm running statistics?

``mvsmamba-batchnorm <checkpoint> [--override data=...] [--split val] [--batches 8]`` runs the
checkpoint's network on a split's first batches three ways: as evaluation runs it (every BatchNorm normalising by
its running statistics), with every BatchNorm normalising by the batch's own statistics (as in training), and with
only one group of BatchNorms doing so (the feature network, the aggregation, each stage's regularizer). Per way it
prints each stage's cross-entropy, the depth MAE (mm) and the share of stage-1 estimates on the two nearest and the
two farthest hypotheses. A group whose batch statistics alone bring the figures back to the batch-statistics row is
where the running statistics no longer describe the activations: a mean that drifted faster than the running
average follows. The running statistics are left as they were.
"""
from __future__ import annotations

import argparse
import json
from contextlib import contextmanager
from typing import TYPE_CHECKING, Callable, Iterable, Iterator, Sequence

if TYPE_CHECKING:  # start-up time: torch is imported where a network is run, so that --help runs without it
    import torch
    from torch import nn

__all__ = ["batch_statistics", "batchnorm_group", "compare_statistics", "main"]

def batchnorm_group(name: str) -> str:
    """The group of a BatchNorm named ``name`` inside MVSMambaNet: ``feature``, ``feature.aggregation`` or ``reg.<s>``
    (stage s's regularizer); another network's BatchNorms group by their top-level module."""
    parts = name.split(".")
    if parts[:2] == ["feature", "aggregation"]:
        return "feature.aggregation"
    if parts[0] == "reg" and len(parts) > 1:
        return ".".join(parts[:2])
    return parts[0]


def _batchnorms(net: nn.Module) -> dict[str, nn.modules.batchnorm._BatchNorm]:
    from torch import nn  # start-up time (see the imports above)

    return {name: m for name, m in net.named_modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)}


def _statistics(bn: nn.modules.batchnorm._BatchNorm) -> list[torch.Tensor]:
    return [t for t in (bn.running_mean, bn.running_var, bn.num_batches_tracked) if t is not None]


@contextmanager
def batch_statistics(net: nn.Module, groups: Iterable[str] | None) -> Iterator[None]:
    """Within the block the network is in eval mode but the BatchNorms of ``groups`` (all when None) normalise by
    each batch's own statistics; every running statistic is restored afterwards, bit for bit."""
    chosen = None if groups is None else set(groups)
    was_training = net.training
    net.eval()
    saved = {}
    for name, bn in _batchnorms(net).items():
        if chosen is None or batchnorm_group(name) in chosen:
            saved[name] = [t.clone() for t in _statistics(bn)]
            bn.train()
    try:
        yield
    finally:
        for name, bn in _batchnorms(net).items():
            if name in saved:
                for tensor, kept in zip(_statistics(bn), saved[name]):
                    tensor.copy_(kept)
        net.train(was_training)


def _evaluate(net: nn.Module, batches: Sequence[dict], loss: Callable) -> dict[str, float]:
    """Mean over batches of each stage's cross-entropy, the last stage's depth MAE (mm) and the shares of stage-1
    estimates on the two nearest / farthest hypotheses (hypotheses run far to near)."""
    import torch  # start-up time (see the imports above)

    sums: dict[str, float] = {}
    with torch.no_grad():
        for batch in batches:
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
            _, per_stage = loss(outputs, batch["depth"], batch["mask"])
            last = sorted(batch["depth"])[-1]
            valid = batch["mask"][last] > 0.5
            figures = {f"ce_{stage}": float(value) for stage, value in per_stage.items()}
            figures["mae_mm"] = float((outputs["depth"] - batch["depth"][last]).abs()[valid].mean())
            probability = outputs["stage1"]["attn_weight"]
            best = probability.argmax(1)
            figures["stage1_near_share"] = float((best >= probability.shape[1] - 2).float().mean())
            figures["stage1_far_share"] = float((best <= 1).float().mean())
            for key, value in figures.items():
                sums[key] = sums.get(key, 0.0) + value
    return {key: value / len(batches) for key, value in sums.items()}


def compare_statistics(net: nn.Module, batches: Sequence[dict], loss: Callable) -> list[dict]:
    """One row per way: ``{"batch_statistics": "none" | "all" | <group>, **figures}`` (see :func:`_evaluate`)."""
    groups = sorted({batchnorm_group(name) for name in _batchnorms(net)})
    ways: list[tuple[str, list[str] | None]] = [("none", []), ("all", None)] + [(g, [g]) for g in groups]
    rows = []
    for label, chosen in ways:
        with batch_statistics(net, chosen):
            rows.append({"batch_statistics": label, **_evaluate(net, batches, loss)})
    return rows


def _table(rows: list[dict]) -> str:
    keys = [k for k in rows[0] if k != "batch_statistics"]
    header = ["batch statistics in"] + keys
    lines = [[row["batch_statistics"]] + [f"{row[k]:.3f}" for k in keys] for row in rows]
    widths = [max(len(str(c)) for c in column) for column in zip(header, *lines)]
    return "\n".join("  ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(line, widths)))
                     for line in [header, *lines])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="mvsmamba-batchnorm", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Evaluate a checkpoint with BatchNorm running statistics, with batch statistics, and with batch "
                    "statistics in one group of BatchNorms at a time.")
    parser.add_argument("checkpoint", help="a checkpoint written by train.py (its record rebuilds the network)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a Hydra override of the training config that chooses the data, repeatable (data=dtu)")
    parser.add_argument("--split", choices=["train", "val", "test"], default="val", help="the data split to run")
    parser.add_argument("--batches", type=int, default=8, help="how many of the split's first batches to run")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = parser.parse_args(argv)
    if args.batches < 1:
        parser.error("--batches must be at least 1")

    # start-up time: --help runs without Hydra and torch
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import mvsmamba.utils.resolvers  # noqa: F401  (config resolvers)
    from mvsmamba.checkpoints import load_network
    from mvsmamba.tools.profile import AGGREGATION_CONFIGS

    with initialize_config_dir(config_dir=str(AGGREGATION_CONFIGS.parent), version_base="1.3"):
        config = compose(config_name="train", overrides=args.override, return_hydra_config=True)
    # start-up time: the command's --help loads none of this
    from hydra.core.hydra_config import HydraConfig

    HydraConfig().set_config(config)
    net = load_network(args.checkpoint)
    loss = instantiate(config.loss)
    data = instantiate(config.data)
    data.setup("test" if args.split == "test" else "fit")
    loader = {"train": data.train_dataloader, "val": data.val_dataloader, "test": data.test_dataloader}[args.split]()
    batches = [batch for _, batch in zip(range(args.batches), loader)]
    rows = compare_statistics(net, batches, loss)
    print(json.dumps(rows, indent=1) if args.json else _table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
