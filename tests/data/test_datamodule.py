"""The data module: synthetic generation on first use, split building, batches in the network's contract."""
import pytest

from mvsmamba.data import DTUTrainDataset, MVSDataError
from mvsmamba.data.datamodule import MVSDataModule, read_scan_list
from mvsmamba.synthetic import SyntheticDTU
from mvsmamba.models import MVSMambaNet


@pytest.fixture
def datamodule(tmp_path):
    def make(**kwargs):
        params = dict(root=tmp_path / "synthetic", dataset=DTUTrainDataset, train_scans=["scan1"],
                      val_scans=["scan2"], n_views=3, batch_size=2, options={"lights": [3]},
                      generator=SyntheticDTU(image_size=(64, 64), n_views=12))
        params.update(kwargs)
        return MVSDataModule(**params)

    return make


def test_generates_on_first_use_and_batches_fit_the_network(datamodule):
    dm = datamodule(train_samples_per_epoch=4)
    dm.prepare_data()
    dm.setup("fit")
    batches = list(dm.train_dataloader())
    assert len(batches) == 2  # 4 samples per epoch at batch 2
    batch = batches[0]
    assert batch["imgs"].shape == (2, 3, 3, 64, 64)
    assert batch["proj_matrices"]["stage1"].shape == (2, 3, 2, 4, 4)
    assert batch["depth"]["stage1"].shape == (2, 8, 8) and batch["mask"]["stage4"].shape == (2, 64, 64)
    out = MVSMambaNet().eval()(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
    assert out["depth"].shape == (2, 64, 64)


def test_epochs_draw_fresh_subsets_reproducibly(datamodule):
    def draws(dm, epochs=(0, 1)):
        dm.prepare_data()
        dm.setup("fit")
        loader = dm.train_dataloader()
        out = []
        for epoch in epochs:
            loader.sampler.set_epoch(epoch)  # what Lightning does at the start of every epoch
            out.append(tuple((int(v), float(s)) for b in loader for v, s in zip(b["ref_view"], b["depth_values"][:, 0])))
        return out

    first = draws(datamodule(train_samples_per_epoch=6, batch_size=1, train_options={"robust_training": True}))
    second = draws(datamodule(train_samples_per_epoch=6, batch_size=1, train_options={"robust_training": True}))
    assert first == second and first[0] != first[1]
    # an epoch's samples (order and random depth scale) depend on the epoch alone, not on the epochs before it
    assert draws(datamodule(train_samples_per_epoch=6, batch_size=1, train_options={"robust_training": True}), epochs=(1,))[0] == first[1]


def test_a_restored_loader_continues_the_epoch_where_the_checkpoint_left_it(datamodule):
    dm = datamodule(train_samples_per_epoch=6, batch_size=2)
    dm.prepare_data()
    dm.setup("fit")
    loader = dm.train_dataloader()
    loader.sampler.set_epoch(4)
    full = [b["ref_view"].tolist() for b in loader]
    assert len(full) == 3
    resumed = dm.train_dataloader()
    resumed.load_state_dict({"epoch": 4, "batches_done": 1})
    assert [b["ref_view"].tolist() for b in resumed] == full[1:]
    resumed.load_state_dict({"epoch": 4, "batches_done": 3})  # saved at the epoch's end: epoch 5 from its start
    assert resumed.sampler.epoch == 5 and len([b for b in resumed]) == 3


def test_bad_input_fails_at_setup_naming_the_value(datamodule, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        datamodule(root=tmp_path / "nowhere", generator=None).setup("fit")
    dm = datamodule(n_views=12)  # the generated pair file lists 10 sources
    dm.prepare_data()
    with pytest.raises(MVSDataError, match="n_views"):
        dm.setup("fit")
    with pytest.raises(MVSDataError, match="data.dataset must be a data-set class"):
        datamodule(dataset="no_such_layout")
    with pytest.raises(FileNotFoundError, match="scan list"):
        read_scan_list(str(tmp_path / "missing.txt"))


def test_standard_dtu_lists_ship_with_the_package():
    from mvsmamba.utils.resolvers import package_path

    assert len(read_scan_list(package_path("data/lists/dtu/train.txt"))) == 79
    assert len(read_scan_list(package_path("data/lists/dtu/val.txt"))) == 18
    test = read_scan_list(package_path("data/lists/dtu/test.txt"))
    assert [int(s[4:]) for s in test] == [1, 4, 9, 10, 11, 12, 13, 15, 23, 24, 29, 32, 33, 34, 48, 49, 62, 75, 77,
                                           110, 114, 118]


def test_generator_settings_each_have_their_own_folder_and_one_in_use_is_locked(datamodule, tmp_path):
    import subprocess
    import sys

    small = datamodule(generator=SyntheticDTU(image_size=(64, 64), n_views=12))
    wide = datamodule(generator=SyntheticDTU(image_size=(64, 128), n_views=12))
    assert small.root.parent == wide.root.parent == tmp_path / "synthetic" and small.root != wide.root
    assert small.root.name.startswith("64x64-12v-7l-10src-seed0-")
    small.prepare_data()
    small.setup("fit")  # in use from here to teardown
    files = sorted(p.relative_to(small.root) for p in small.root.rglob("*"))
    stamps = [p.stat().st_mtime_ns for p in sorted(small.root.rglob("*"))]
    wide.prepare_data()  # a job with other settings, while the first one reads its data
    wide.setup("fit")
    assert sorted(p.relative_to(small.root) for p in small.root.rglob("*")) == files
    assert [p.stat().st_mtime_ns for p in sorted(small.root.rglob("*"))] == stamps
    assert next(iter(small.train_dataloader()))["imgs"].shape[-1] == 64
    assert next(iter(wide.train_dataloader()))["imgs"].shape[-1] == 128
    probe = ("import sys; from mvsmamba.utils.locks import FolderBusyError, acquire\n"
             "try:\n    acquire(sys.argv[1], shared=False, wait=False)\nexcept FolderBusyError:\n    print('busy')\n"
             "else:\n    print('free')")

    def writer_would(folder):
        return subprocess.run([sys.executable, "-c", probe, str(folder)], capture_output=True, text=True,
                              check=True).stdout.strip()

    assert writer_would(small.root) == "busy"  # no generator may rewrite a folder that is being read
    small.teardown("fit")
    assert writer_would(small.root) == "free"
    # the same settings again: the folder is reused as it is
    again = datamodule(generator=SyntheticDTU(image_size=(64, 64), n_views=12))
    again.prepare_data()
    assert again.root == small.root and [p.stat().st_mtime_ns for p in sorted(small.root.rglob("*"))] == stamps
    wide.teardown("fit")


def test_a_second_job_with_the_same_settings_waits_for_the_writing_not_for_the_first_jobs_training(datamodule):
    import threading

    from mvsmamba.utils.locks import acquire

    first, second = datamodule(), datamodule()
    writing = acquire(first.root, shared=False)  # the first job is generating the folder
    waited = threading.Thread(target=second.prepare_data, daemon=True)
    waited.start()
    waited.join(1.0)
    assert waited.is_alive()  # nothing to read yet
    first.generator(first._generator_parent, scans=["scan1", "scan2"])
    stamps = [p.stat().st_mtime_ns for p in sorted(first.root.rglob("*"))]
    writing.close()
    reading = acquire(first.root, shared=True)  # ... and now trains on it, for hours
    waited.join(10.0)
    assert not waited.is_alive()
    assert [p.stat().st_mtime_ns for p in sorted(first.root.rglob("*"))] == stamps  # read as it is, not rewritten
    reading.close()


@pytest.mark.parametrize("key, value", [("batch_size", 0), ("batch_size", -1), ("eval_batch_size", 0),
                                        ("n_views", 1), ("num_workers", -2)])
def test_a_nonsensical_size_is_an_error_naming_the_key(datamodule, key, value):
    with pytest.raises(MVSDataError, match=rf"data.{key} must be an integer >= \d, got {value}"):
        datamodule(**{key: value})
