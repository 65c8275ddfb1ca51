"""The network's ranking confidence: what it emits beside the paper's confidence, and that on held-out scenes it
orders the shipped network's errors (the paper's does not)."""
import pytest
import torch

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.confidence import RANKING_CONFIDENCES, ranking_confidence


def tiny_inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    proj = torch.eye(4).repeat(1, 3, 2, 1, 1)
    proj[:, :, 0, 0, 3] = torch.tensor([0.0, 0.1, -0.1])  # small baselines
    proj[:, :, 1, :3, :3] = torch.tensor([[40.0, 0, 32], [0, 40.0, 32], [0, 0, 1]])
    stages = {f"stage{s}": proj.clone() for s in range(1, 5)}
    for s, scale in zip(range(1, 5), (0.125, 0.25, 0.5, 1.0)):
        stages[f"stage{s}"][:, :, 1, :2] *= scale
    return torch.rand(1, 3, 3, 64, 64, generator=g), stages, torch.tensor([[2.0, 10.0]])


def test_the_network_emits_its_ranking_confidence_beside_the_papers():
    torch.manual_seed(0)
    net = MVSMambaNet().eval()
    assert net.ranking_confidence == "deviation_flatness"
    with torch.no_grad():
        out = net(*tiny_inputs())
    ranking = out["ranking_confidence"]
    assert ranking.shape == out["photometric_confidence"].shape == (1, 64, 64)
    assert float(ranking.min()) >= 0.0 and float(ranking.max()) <= 1.0 and float(ranking.std()) > 0
    assert torch.equal(ranking, ranking_confidence(out))
    assert torch.equal(out["photometric_confidence"], out["stage4"]["photometric_confidence"])
    with pytest.raises(ValueError, match="ranking_confidence must be one of"):
        MVSMambaNet(ranking_confidence="entropy")
    assert set(RANKING_CONFIDENCES) == {"deviation_flatness"}


def test_a_checkpoint_record_without_the_key_builds_the_default():
    from mvsmamba.checkpoints.records import build_network

    network = {"net": {"_target_": "mvsmamba.models.MVSMambaNet", "base_channels": 8},
               "aggregation": {"_target_": "mvsmamba.models.aggregation.MambaAggregation", "_partial_": True},
               "loss": {"_target_": "mvsmamba.models.losses.DepthCrossEntropyLoss"}}
    assert build_network(network).ranking_confidence == "deviation_flatness"


@pytest.mark.slow
def test_on_held_out_scenes_the_most_confident_half_has_a_third_of_the_error(tmp_path):
    """The shipped network on the first 12 held-out transfer test scenes (96 samples; docs/confidence.md: its
    learned head 0.228 and AUSE 3.05, the training-free 0.247 and 3.66, the paper's 0.972 and 19.4): its ranking confidence's curve falls with the kept fraction and the most
    confident half has at most a third of the error of all; the paper's confidence (the last stage's) does not rank.
    A sample of 3 scenes is not enough: heldout_0012-0014 give 0.355."""
    from mvsmamba.metrics import SparsificationMetric
    from mvsmamba.pretrained import load
    from mvsmamba.tools.confidence import heldout_batches

    torch.set_num_threads(2)
    net = load(check=False)
    ours, paper = SparsificationMetric(), SparsificationMetric()
    for _, batch in heldout_batches(tmp_path, [f"heldout_{i:04d}" for i in range(12, 24)]):
        with torch.no_grad():
            out = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        for metric, key in ((ours, "ranking_confidence"), (paper, "photometric_confidence")):
            metric.update(out["depth"], batch["depth"]["stage4"], batch["mask"]["stage4"], out[key])
    ours, paper = ours.compute(), paper.compute()
    assert all(later <= earlier for earlier, later in zip(ours["curve"], ours["curve"][1:]))
    assert ours["top50_over_all"] <= 1 / 3
    assert paper["top50_over_all"] > 0.8 and paper["ause"] > 2 * ours["ause"]
