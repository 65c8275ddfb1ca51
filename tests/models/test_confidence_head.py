"""The learned confidence head: its features against plain references, that an unfitted head refuses to run, that
fitting learns the error, and that a fitted checkpoint rebuilds a network emitting the head's confidence."""
import pytest
import torch

from helpers.network import make_inputs
from mvsmamba.checkpoints import RECORD_KEY, load_network, read_checkpoint
from mvsmamba.models import MVSMambaNet
from mvsmamba.models.confidence import ranking_confidence
from mvsmamba.models.confidence_head import (FEATURE_NAMES, LEARNED_HEAD, LearnedConfidence, confidence_features,
                                             local_gradient, seen_share)
from mvsmamba.training.confidence_fit import fit_head, with_head


def side_by_side(baselines, depth: float = 4.0, size: int = 64):
    """A constant depth map (1, H, W) and full-size proj_matrices (1, V, 2, 4, 4): cameras translated along x by
    ``baselines`` (the reference at 0), focal 40 px, looking down +z."""
    proj = torch.eye(4).repeat(1, len(baselines), 2, 1, 1)
    proj[0, :, 0, 0, 3] = torch.tensor([float(b) for b in baselines])
    proj[0, :, 1, :3, :3] = torch.tensor([[40.0, 0, size / 2], [0, 40.0, size / 2], [0, 0, 1]])
    return torch.full((1, size, size), depth), proj


def test_seen_share_counts_the_sources_whose_image_each_pixel_falls_in():
    # at depth 4 a source 1 to the side shifts the image by 40 x 1 / 4 = 10 px: columns 0-53 stay inside the
    # source at +1, columns 10-63 inside the one at -1
    depth, proj = side_by_side([0.0, 1.0, -1.0])
    share = seen_share(depth, proj)[0]
    expected = torch.full((64,), 0.5)
    expected[10:54] = 1.0
    assert torch.equal(share, expected.expand(64, 64).to(share.dtype))
    turned = proj.clone()
    turned[0, 1:, 0, :3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))  # the sources face away
    assert float(seen_share(depth, turned).max()) == 0.0


def test_local_gradient_of_a_ramp_is_its_slope_and_of_a_flat_image_zero():
    ramp = torch.linspace(0, 0.63, 64).expand(1, 3, 64, 64)
    gradient = local_gradient(ramp, 7)
    assert torch.allclose(gradient[0, :, 4:-4], torch.full((64, 56), 0.01), atol=1e-6)
    assert float(local_gradient(torch.full((1, 3, 32, 32), 0.5), 3).abs().max()) == 0.0


def tiny_inputs():
    return make_inputs(views=3, height=64, width=64)


def test_features_are_one_column_per_name_and_finite():
    torch.manual_seed(0)
    net = MVSMambaNet(clamp_to_range=True).eval()  # depth inside the range: its position in [0, 1]
    imgs, proj, depth_values = tiny_inputs()
    with torch.no_grad():
        out = net(imgs, proj, depth_values)
    table = confidence_features(out, imgs, proj, depth_values)
    assert table.shape == (1, 64, 64, len(FEATURE_NAMES)) and len(set(FEATURE_NAMES)) == len(FEATURE_NAMES)
    assert bool(torch.isfinite(table).all())
    assert torch.all(table[..., FEATURE_NAMES.index("inverse_sources")] == 0.5)
    position = table[..., FEATURE_NAMES.index("depth_position")]
    assert float(position.min()) >= -1e-4 and float(position.max()) <= 1 + 1e-4


def test_an_unfitted_head_refuses_to_run():
    torch.manual_seed(0)
    net = MVSMambaNet(ranking_confidence=LEARNED_HEAD).eval()
    assert isinstance(net.confidence_head, LearnedConfidence) and not bool(net.confidence_head.fitted)
    with pytest.raises(RuntimeError, match="not fitted: fit it with `mvsmamba-fit-confidence"):
        with torch.no_grad():
            net(*tiny_inputs())
    assert MVSMambaNet().confidence_head is None  # the default network has no head and no extra weights
    assert not any(p.requires_grad for p in net.confidence_head.parameters())  # no optimiser of the network fits it


def test_fitting_learns_which_pixels_are_wrong():
    g = torch.Generator().manual_seed(0)
    features = torch.randn(20000, len(FEATURE_NAMES), generator=g)
    errors = torch.exp(2.0 * features[:, 0] - features[:, 5] + 0.1 * torch.randn(20000, generator=g))
    head = LearnedConfidence()
    fit = fit_head(head, features, errors, steps=300, batch_size=1024, seed=0)
    assert not any(p.requires_grad for p in head.parameters())
    assert fit["last_loss"] < 0.5 * fit["first_loss"] and fit["loss"] < 0.3
    with torch.no_grad():
        predicted = head.log_error(features)
    ranks = torch.stack([predicted.argsort().argsort(), errors.argsort().argsort()]).double()
    assert float(torch.corrcoef(ranks)[0, 1]) > 0.95
    again = LearnedConfidence()
    fit_head(again, features, errors, steps=300, batch_size=1024, seed=0)
    assert all(torch.equal(a, b) for a, b in zip(head.state_dict().values(), again.state_dict().values()))
    with pytest.raises(ValueError, match="no pixels"):
        fit_head(LearnedConfidence(), features[:0], errors[:0])


def test_a_fitted_checkpoint_rebuilds_a_network_emitting_the_heads_confidence(tmp_path):
    from mvsmamba.pretrained import recorded_checkpoint

    checkpoint = read_checkpoint(recorded_checkpoint(), allow_pickle=True)
    if checkpoint[RECORD_KEY]["network"]["net"].get("ranking_confidence") == LEARNED_HEAD:
        checkpoint = {**checkpoint, "state_dict": {k: v for k, v in checkpoint["state_dict"].items()
                                                   if not k.startswith("net.confidence_head.")}}
    g = torch.Generator().manual_seed(1)
    features = torch.randn(4000, len(FEATURE_NAMES), generator=g)
    head = LearnedConfidence()
    fit = fit_head(head, features, features[:, 0].exp(), steps=20, batch_size=256)
    fusion = {"confidence": "ranking", "thresholds": {"5": 0.5}, "kept": 0.3}
    path = tmp_path / "fitted.ckpt"
    torch.save(with_head(checkpoint, head, {**fit, "scenes": "train_0400..train_0401"}, fusion), path)

    net = load_network(path)
    assert net.ranking_confidence == LEARNED_HEAD and bool(net.confidence_head.fitted)
    assert all(torch.equal(a, b) for a, b in zip(net.confidence_head.state_dict().values(),
                                                  head.state_dict().values()))
    record = read_checkpoint(path, allow_pickle=True)[RECORD_KEY]
    assert record["confidence_head"]["scenes"] == "train_0400..train_0401" and record["fusion"] == fusion
    imgs, proj, depth_values = tiny_inputs()
    with torch.no_grad():
        out = net(imgs, proj, depth_values)
        learned = 1 / (1 + head.log_error(confidence_features(out, imgs, proj, depth_values)).expm1().clamp_min(0))
        expected = ranking_confidence(out) ** 0.5 * learned ** 0.5
    assert torch.allclose(out["ranking_confidence"], expected, rtol=1e-6, atol=1e-7)
    assert float(out["ranking_confidence"].min()) > 0 and float(out["ranking_confidence"].max()) <= 1


def test_the_command_fits_calibrates_and_writes_a_checkpoint_that_says_what_made_it(tmp_path):
    """One unseen training scene and one validation scene at 2 and 5 views: the whole command, end to end."""
    from mvsmamba.pretrained import recorded_checkpoint
    from mvsmamba.tools.fit_confidence import main

    shipped = recorded_checkpoint().read_bytes()
    output = tmp_path / "fitted.ckpt"
    result = main(["pretrained", "--output", str(output), "--scenes", "1", "--views", "2",
                   "--pixels-per-view", "500", "--steps", "20", "--calibration-views", "2", "5",
                   "--validation-scenes", "1", "--data-dir", str(tmp_path / "data"), "--threads", "2",
                   "--plane-photos", "skimage:gravel.png", "--plane-tilts", "25", "--plane-size", "64", "128",
                   "--plane-pixels-per-view", "300"])
    record = read_checkpoint(output, allow_pickle=True)[RECORD_KEY]
    assert record["network"]["net"]["ranking_confidence"] == LEARNED_HEAD
    fit = record["confidence_head"]
    assert fit["scenes"] == "train_0400..train_0400" and fit["views"] == [2]
    assert fit["planes"] == {"photos": ["skimage:gravel.png"], "tilts": [25.0], "size": [64, 128], "pixels": 9 * 300,
                             "pixels_per_view": 300}
    assert fit["pixels"] == 8 * 500 + 9 * 300  # 8 views of the scene, 9 of the plane's ring
    assert fit["features"] == list(FEATURE_NAMES) and fit["blend"] == 0.5
    assert fit["made_by"]["command"].startswith("mvsmamba-fit-confidence pretrained --output ")
    assert {"git_commit", "git_dirty", "torch", "cpu_threads"} <= set(fit["made_by"])
    fusion = record["fusion"]
    assert fusion == result["fusion"] and set(fusion["thresholds"]) == {"2", "5"}
    assert fusion["calibration"]["reference"]["kept_as"] == "deviation_flatness > 0.5"
    assert all(0 <= t <= 1 for t in fusion["thresholds"].values()) and 0 <= fusion["kept"] <= 1
    assert load_network(output).ranking_confidence == LEARNED_HEAD
    assert recorded_checkpoint().read_bytes() == shipped  # --output: the shipped file stays as it was


@pytest.mark.parametrize("argv", [["pretrained"], ["x.ckpt"], ["x.ckpt", "--write"],
                                  ["pretrained", "--write", "--output", "y.ckpt"]])
def test_the_command_takes_an_output_or_replaces_the_shipped_checkpoint_nothing_else(argv, capsys):
    from mvsmamba.tools.fit_confidence import main

    with pytest.raises(SystemExit):
        main(argv)
    assert "give --output FITTED.ckpt, or 'pretrained --write'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["pretrained", "--output", "y.ckpt", "--plane-size", "64", "96"])
    assert "--plane-size 64 96: each side a multiple of 64" in capsys.readouterr().err


def test_the_head_is_small():
    """29 features, two hidden layers of 32, one output: (29 + 1) x 32 + (32 + 1) x 32 + 33 = 2,049 weights."""
    assert len(FEATURE_NAMES) == 29
    assert sum(p.numel() for p in LearnedConfidence().parameters()) == 2049
