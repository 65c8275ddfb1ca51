"""One network for two to many views: the sampler draws each training batch's number of source views
(``data.train_options.source_views``), deterministic in (seed, epoch, batch), resume-safe, one V per batch."""
import numpy as np
import pytest
from hydra.utils import instantiate

from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.data.io import MVSDataError
from mvsmamba.data.sampling import EpochKeyed, EpochSampler, source_view_weights
from mvsmamba.synthetic.blendedmvs_layout import write_blendedmvs_layout

SCANS = ["scene_a"]
SIZE = (64, 128)


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    return write_blendedmvs_layout(tmp_path_factory.mktemp("bmvs"), SCANS, SIZE, n_views=6, seed=2)


def _keys(sampler, epoch):
    sampler.set_epoch(epoch)
    return list(sampler)


def test_counts_are_drawn_per_batch_deterministically_and_cover_the_range():
    sampler = EpochSampler(50, 400, seed=3, view_counts=(1, 4), batch_size=4)
    keys = _keys(sampler, 2)
    assert keys == _keys(EpochSampler(50, 400, seed=3, view_counts=(1, 4), batch_size=4), 2)
    assert [(e, i) for e, i, _ in keys] == [(2, int(i)) for i in sampler.order(2)]  # the order is unchanged
    counts = np.array([s for _, _, s in keys]).reshape(100, 4)
    assert (counts == counts[:, :1]).all()  # one count per batch
    assert set(counts[:, 0]) == {1, 2, 3, 4}
    share = np.bincount(counts[:, 0], minlength=5)[1:] / 100
    assert np.all(np.abs(share - 0.25) < 0.12)
    assert [s for *_, s in _keys(sampler, 3)] != [s for *_, s in keys]  # another epoch, other counts
    assert [s for *_, s in _keys(EpochSampler(50, 400, seed=4, view_counts=(1, 4), batch_size=4), 2)] != \
        [s for *_, s in keys]
    assert all(len(key) == 2 for key in _keys(EpochSampler(50, 400, seed=3), 2))  # off: the keys of before


def test_a_resumed_epoch_draws_the_counts_of_the_uninterrupted_one():
    whole = _keys(EpochSampler(30, 60, seed=1, view_counts=(2, 3), batch_size=3), 5)
    resumed = EpochSampler(30, 60, seed=1, view_counts=(2, 3), batch_size=3)
    resumed.resume(5, 7 * 3)  # 7 batches done
    assert list(resumed) == whole[21:]


def test_the_reader_reads_the_drawn_number_of_sources(layout):
    dataset = BlendedMVSDataset(layout, SCANS, "train", n_views=5, robust_training=True, n_candidates=5,
                                image_size=SIZE, source_views={"min": 1, "max": 4})
    assert dataset.source_views == (1, 4)
    keyed = EpochKeyed(dataset)
    for sources in (1, 2, 4):
        sample = keyed[(0, 3, sources)]
        assert sample["imgs"].shape[0] == sources + 1
        assert sample["proj_matrices"]["stage4"].shape[0] == sources + 1
    again = keyed[(0, 3, 2)]
    assert np.array_equal(again["imgs"].numpy(), keyed[(0, 3, 2)]["imgs"].numpy())  # (seed, epoch, index)
    assert keyed[3]["imgs"].shape[0] == 3  # a plain key keeps the last count (the sampler sets one per sample)
    evaluation = BlendedMVSDataset(layout, SCANS, "val", n_views=5, image_size=SIZE, source_views={"min": 1, "max": 4})
    assert evaluation.source_views is None and evaluation[0]["imgs"].shape[0] == 5  # training only
    with pytest.raises(MVSDataError, match="n_views-1 = 4"):
        BlendedMVSDataset(layout, SCANS, "train", n_views=5, image_size=SIZE, source_views={"min": 1, "max": 5})
    with pytest.raises(MVSDataError, match="source_views must be"):
        BlendedMVSDataset(layout, SCANS, "train", n_views=5, image_size=SIZE, source_views={"low": 1})
    with pytest.raises(MVSDataError, match="outside"):
        dataset.set_source_count(5)


def test_the_uniform_draw_is_the_plain_integer_draw_of_before():
    """Runs recorded before ``weights`` existed resume with the counts they drew: one rng.integers per epoch."""
    sampler = EpochSampler(50, 400, seed=3, view_counts=(1, 4), batch_size=4)
    plain = np.random.default_rng(np.random.SeedSequence([3, 2, 0x71E5])).integers(1, 5, size=100)
    assert np.array_equal(sampler.source_counts(2), np.repeat(plain, 4))


def test_weights_skew_the_draw_toward_the_counts_they_favour():
    sampler = EpochSampler(50, 4000, seed=3, view_counts=(1, 4), batch_size=2, view_weights=(0.25, 0.0, 0.0, 0.75))
    counts = sampler.source_counts(1)[::2]
    assert set(counts) == {1, 4}  # a zero weight is never drawn
    assert abs(np.mean(counts == 4) - 0.75) < 0.03
    assert np.array_equal(counts, EpochSampler(50, 4000, seed=3, view_counts=(1, 4), batch_size=2,
                                               view_weights=(0.25, 0.0, 0.0, 0.75)).source_counts(1)[::2])
    resumed = EpochSampler(50, 4000, seed=3, view_counts=(1, 4), batch_size=2, view_weights=(0.25, 0.0, 0.0, 0.75))
    resumed.set_epoch(1)
    whole = list(resumed)
    resumed.resume(1, 2 * 9)
    assert list(resumed) == whole[18:]
    with pytest.raises(ValueError, match="one probability per count"):
        EpochSampler(50, 400, view_counts=(1, 4), view_weights=(0.5, 0.5))


def test_the_reader_turns_weights_into_probabilities_and_refuses_bad_ones(layout):
    def reader(option):
        return BlendedMVSDataset(layout, SCANS, "train", n_views=5, image_size=SIZE, source_views=option)

    assert reader({"min": 1, "max": 4}).source_view_weights is None
    assert reader({"min": 1, "max": 4, "weights": [1, 1, 1, 3]}).source_view_weights == (1 / 6, 1 / 6, 1 / 6, 0.5)
    for bad in ([1, 1, 3], [1, -1, 1, 1], [0, 0, 0, 0], ["a", 1, 1, 1], [1, 1, 1, float("nan")]):
        with pytest.raises(MVSDataError, match="source_views.weights"):
            reader({"min": 1, "max": 4, "weights": bad})
    with pytest.raises(MVSDataError, match="optionally with weights"):
        reader({"min": 1, "max": 4, "weight": [1, 1, 1, 3]})


def drawing_data_module(compose_config, layout, batch_size: int, source_views: str):
    """The BlendedMVS data module over ``layout``'s scene, 5 views, set up for fitting with ``source_views``."""
    cfg = compose_config("train", ["data=blendedmvs", f"data.root={layout}", f"data.train_scans=[{SCANS[0]}]",
                                   f"data.val_scans=[{SCANS[0]}]", f"data.test_scans=[{SCANS[0]}]",
                                   "data.options.image_size=[64,128]", "data.n_views=5", "data.num_workers=0",
                                   "data.train_options.n_candidates=5", f"data.batch_size={batch_size}",
                                   f"+data.train_options.source_views={source_views}"])
    datamodule = instantiate(cfg.data)
    datamodule.setup("fit")
    return datamodule


def test_every_training_batch_has_one_number_of_views(compose_config, layout):
    datamodule = drawing_data_module(compose_config, layout, 2, "{min:1,max:4}")
    views = [batch["imgs"].shape[1] for batch in datamodule.train_dataloader()]
    assert len(views) == 3 and all(2 <= v <= 5 for v in views)  # 6 samples, batches of 2 of one V each
    sampler = datamodule._train_loader.sampler
    assert views == [int(s) + 1 for s in sampler.source_counts(sampler.epoch)[::2]]
    assert sampler.view_weights is None


def test_the_data_module_draws_with_the_configured_weights(compose_config, layout):
    datamodule = drawing_data_module(compose_config, layout, 1, "{min:1,max:4,weights:[0,1,0,0]}")
    assert [batch["imgs"].shape[1] for batch in datamodule.train_dataloader()] == [3] * 6  # 2 sources, every batch


def _flat_experiment(compose_config, name):
    """experiment=name's train config as {dotted key: value}, unresolved, without Hydra's own keys."""
    from omegaconf import OmegaConf

    from mvsmamba.runs.identity import leaves

    return leaves(OmegaConf.to_container(compose_config("train", [f"experiment={name}"]), resolve=False),
                  without=("hydra",))


def _changed(old, new):
    return {key for key in old.keys() | new.keys() if old.get(key) != new.get(key)}


def test_the_second_recipe_continues_the_shipped_network_with_the_view_draw_and_clear_cameras(compose_config):
    old, new = (_flat_experiment(compose_config, name) for name in ("pretrain_synthetic", "pretrain_transfer_v2"))
    changed = _changed(old, new)
    assert changed == {"task_name", "tags", "init_from", "data.train_options.source_views.min",
                       "data.train_options.source_views.max", "data.generator.camera_clearance", "trainer.max_epochs",
                       "model.optimizer.lr", "model.scheduler.milestone_epochs", "model.scheduler.warmup_iters"}
    assert new["init_from"] == "pretrained" and new["model.optimizer.lr"] == 0.0005
    assert (new["data.train_options.source_views.min"], new["data.train_options.source_views.max"]) == (1, 4)
    assert new["data.generator.camera_clearance"] == 0.5 and new["data.n_views"] == 5
    assert new["trainer.max_epochs"] * new["data.train_samples_per_epoch"] == 4_800


def test_the_seventh_recipe_is_the_fifth_with_half_the_batches_at_five_views(compose_config):
    old, new = (_flat_experiment(compose_config, name) for name in ("pretrain_transfer_v5", "pretrain_transfer_v7"))
    assert _changed(old, new) == {"task_name", "tags", "data.train_options.source_views.weights"}
    counts = (new["data.train_options.source_views.min"], new["data.train_options.source_views.max"])
    assert counts == (1, 4) and new["data.n_views"] == 5
    assert source_view_weights({"weights": new["data.train_options.source_views.weights"]}, counts) == \
        (1 / 6, 1 / 6, 1 / 6, 0.5)
