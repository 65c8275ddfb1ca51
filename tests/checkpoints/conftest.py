"""The tiny training run the checkpoint tests share (one run for the digest and the recorded-data tests)."""
import pytest

from mvsmamba.training.fit import train

#: debug=tiny, testing on the training scan instead of scan2: a data option of the run's own, which an evaluation of
#: its checkpoint must take over
TINY_RUN = ["debug=tiny", "data.test_scans=[scan1]", "cpu_threads=1"]


@pytest.fixture(scope="session")
def tiny_run(composer, tmp_path_factory):
    """A debug=tiny training run: (its config, its test metrics, its last.ckpt)."""
    root = tmp_path_factory.mktemp("tiny_run")
    cfg = composer("train", TINY_RUN, root)
    results = train(cfg)
    return cfg, results, root / "out" / "checkpoints" / "last.ckpt"
