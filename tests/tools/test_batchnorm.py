"""python -m mvsmamba.tools.batchnorm: evaluation with running against batch statistics, one group at a time, names
the group whose running statistics went stale and leaves every running statistic as it was."""
import json

import pytest
import torch

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.losses import DepthCrossEntropyLoss
from mvsmamba.tools.batchnorm import batch_statistics, batchnorm_group, compare_statistics, main
from mvsmamba.tools.profiling import synthetic_batch
from mvsmamba.training.fit import train


def _calibrated_net_and_batch():
    """A small network whose running statistics are exactly its batch's (mean and biased variance, taken in a
    training-mode pass), so that evaluation with running and with batch statistics agree."""
    torch.manual_seed(0)
    net = MVSMambaNet(aggregation=None)
    for regularizer in net.reg:  # sharper probabilities, so that the cross-entropy feels a shift of the costs
        regularizer.prob.weight.data *= 8
    batch = synthetic_batch(batch=2, views=3, height=64, width=64)

    def take_statistics(bn, inputs):
        x = inputs[0].transpose(0, 1).flatten(1)
        bn.running_mean.copy_(x.mean(1))
        bn.running_var.copy_(x.var(1, unbiased=False))

    hooks = [m.register_forward_pre_hook(take_statistics) for m in net.modules()
             if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    net.train()
    with torch.no_grad():
        net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
    for hook in hooks:
        hook.remove()
    return net.eval(), batch


def _running_statistics(net):
    return {k: v.clone() for k, v in net.state_dict().items() if "running" in k or "num_batches" in k}


def test_groups_are_the_feature_network_the_aggregation_and_each_stage_regularizer():
    assert batchnorm_group("feature.conv0.1") == "feature"
    assert batchnorm_group("feature.aggregation.heads.3.1") == "feature.aggregation"
    assert batchnorm_group("reg.2.conv0.bn") == "reg.2"
    net = MVSMambaNet(aggregation=None)
    groups = {batchnorm_group(n) for n, m in net.named_modules() if isinstance(m, torch.nn.BatchNorm3d)}
    assert groups == {"reg.0", "reg.1", "reg.2", "reg.3"}


def test_the_stale_group_is_the_one_whose_batch_statistics_alone_restore_the_figures():
    net, batch = _calibrated_net_and_batch()
    loss = DepthCrossEntropyLoss()
    calibrated = compare_statistics(net, [batch], loss)
    by_way = {row["batch_statistics"]: row for row in calibrated}
    # calibrated: the running statistics are the batch's, so every way gives the same stage-1 cross-entropy
    assert max(abs(row["ce_stage1"] - by_way["all"]["ce_stage1"]) for row in calibrated) < 0.01

    # stale stage-1 regularizer: its first BatchNorm's mean lags by 3 standard deviations
    bn = net.reg[0].conv0.bn
    bn.running_mean += 3 * bn.running_var.sqrt()
    before = _running_statistics(net)
    rows = {row["batch_statistics"]: row for row in compare_statistics(net, [batch], loss)}
    assert abs(rows["none"]["ce_stage1"] - rows["all"]["ce_stage1"]) > 0.05
    assert abs(rows["reg.0"]["ce_stage1"] - rows["all"]["ce_stage1"]) < 0.01
    for other in ("feature", "reg.1", "reg.2", "reg.3"):  # stage 1 reads none of them but the feature network
        assert abs(rows[other]["ce_stage1"] - rows["none"]["ce_stage1"]) < 0.01, other
    for key, value in _running_statistics(net).items():
        assert torch.equal(value, before[key]), key
    assert not net.training
    assert 0.0 <= rows["none"]["stage1_near_share"] <= 1.0 and rows["none"]["mae_mm"] > 0


def test_batch_statistics_restores_the_mode_and_the_statistics_after_an_error():
    net, batch = _calibrated_net_and_batch()
    net.train()
    before = _running_statistics(net)
    with pytest.raises(RuntimeError):
        with batch_statistics(net, ["reg.0"]):
            net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])  # updates reg.0's statistics
            raise RuntimeError("stop")
    assert net.training
    for key, value in _running_statistics(net).items():
        assert torch.equal(value, before[key]), key


def test_the_cli_runs_on_a_checkpoint_of_train_py(composer, tmp_path, capsys):
    root = tmp_path / "run"
    cfg = composer("train", ["debug=tiny"], root)
    train(cfg)
    capsys.readouterr()  # what the training printed
    checkpoint = root / "out" / "checkpoints" / "last.ckpt"
    overrides = ["--override", "debug=tiny", "--override", f"paths.data_dir={root / 'data'}"]
    assert main([str(checkpoint), *overrides, "--batches", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [row["batch_statistics"] for row in rows][:2] == ["none", "all"]
    assert {"reg.0", "reg.3"} <= {row["batch_statistics"] for row in rows}
    assert all(set(row) >= {"ce_stage1", "ce_stage4", "mae_mm", "stage1_near_share"} for row in rows)
    assert main([str(checkpoint), *overrides, "--batches", "1"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("batch statistics in") and table[1].startswith("none")
    with pytest.raises(SystemExit):
        main([str(checkpoint), "--batches", "0"])
