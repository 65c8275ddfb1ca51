"""LightningDataModule over any data-set layout (a data-set class chosen by ``_target_``); generates the synthetic
set on first use."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import lightning as L
from torch.utils.data import DataLoader, Dataset, default_collate

from mvsmamba.data.io import MVSDataError
from mvsmamba.data.sampling import DatasetWrapper, EpochKeyed, EpochSampler, ResumableDataLoader
from mvsmamba.utils.locks import acquire, folder_lock

SPLITS = ("train", "val", "test")


def read_scan_list(scans: Sequence[str] | str | None) -> list[str]:
    """A list of scan names, or the path of a text file with one name per line."""
    if scans is None:
        return []
    if isinstance(scans, (str, Path)):
        path = Path(scans)
        if not path.is_file():
            raise FileNotFoundError(f"scan list {path} does not exist")
        return [line.strip() for line in path.read_text().splitlines() if line.strip()]
    return [str(s) for s in scans]


#: what a broken sample raises (unreadable or missing files, malformed contents); anything else is a bug and stops
BAD_SAMPLE_ERRORS = (MVSDataError, FileNotFoundError)
BAD_SAMPLES_KEY = "bad_samples"


class SkipBadSamples(DatasetWrapper):
    """Wraps a data set so that a sample whose files are broken becomes ``{"bad_samples": [message]}`` instead of an
    exception; :func:`collate_skipping` drops such samples from the batch and keeps their messages under
    ``"bad_samples"``, so the count survives DataLoader worker processes."""

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        try:
            return self.dataset[key]
        except BAD_SAMPLE_ERRORS as error:
            index = key[1] if isinstance(key, tuple) else key
            return {BAD_SAMPLES_KEY: [f"sample {index}: {error}"]}


def collate_skipping(samples: list[dict]) -> dict:
    """default_collate over the good samples, plus ``bad_samples``: the messages of the broken ones (a batch of only
    broken samples is ``{"bad_samples": [...]}``, which the training step skips)."""
    bad = [message for s in samples for message in s.get(BAD_SAMPLES_KEY, [])]
    good = [s for s in samples if BAD_SAMPLES_KEY not in s]
    batch = default_collate(good) if good else {}
    batch[BAD_SAMPLES_KEY] = bad
    return batch


class MVSDataModule(L.LightningDataModule):
    """Train/val/test data sets of one layout under ``root``.

    dataset: the data-set class, called as ``dataset(root=, scans=, split=, n_views=, seed=, **options)`` (a Hydra
    ``_partial_`` of e.g. :class:`~mvsmamba.data.dtu.DTUTrainDataset`). options: keyword arguments for every
    split's data set; train_options/eval_options add to them per split (e.g. robust training for train only).
    generator: optional generated data set (:class:`~mvsmamba.data.synthetic.SyntheticDTU`): ``root`` is then
    the parent of its folders, one per set of generator parameters, generated in :meth:`prepare_data` and locked
    (shared) from :meth:`setup` to :meth:`teardown`, so jobs with other settings never touch it.
    train_samples_per_epoch: draw that many training samples per epoch (a fresh random subset each epoch) instead
    of all of them, for generated data sets whose epochs would otherwise be arbitrary. skip_bad_samples: training
    samples with broken files (missing, unreadable, malformed, NaN depth) are left out of their batch, counted and
    reported at the end of each epoch instead of stopping the run (off by default: a broken file is an error naming
    it). Each sample is a dict as documented in docs/architecture.md (imgs, proj_matrices, depth_values, depth,
    mask, metadata).
    """

    def __init__(self, root: str, dataset: Callable[..., Dataset], train_scans: Sequence[str] | str | None = None,
                 val_scans: Sequence[str] | str | None = None, test_scans: Sequence[str] | str | None = None,
                 n_views: int = 5, eval_n_views: int | None = None, batch_size: int = 1, eval_batch_size: int = 1,
                 num_workers: int = 0, options: dict[str, Any] | None = None,
                 train_options: dict[str, Any] | None = None, eval_options: dict[str, Any] | None = None,
                 generator: Any | None = None, train_samples_per_epoch: int | None = None,
                 skip_bad_samples: bool = False, seed: int = 0):
        super().__init__()
        if not callable(dataset):
            raise MVSDataError(f"data.dataset must be a data-set class (a _target_ with _partial_: true), "
                               f"got {dataset!r}")
        for name, value, low in (("batch_size", batch_size, 1), ("eval_batch_size", eval_batch_size, 1),
                                 ("n_views", n_views, 2), ("num_workers", num_workers, 0)):
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise MVSDataError(f"data.{name} must be an integer >= {low}, got {value!r}")
        if eval_n_views is not None and (not isinstance(eval_n_views, int) or eval_n_views < 2):
            raise MVSDataError(f"eval.n_views must be an integer >= 2 (a reference and a source), got {eval_n_views!r}")
        self.dataset = dataset
        self.scans = {"train": read_scan_list(train_scans), "val": read_scan_list(val_scans),
                      "test": read_scan_list(test_scans)}
        self.generator = generator
        all_scans = list(dict.fromkeys(s for split in SPLITS for s in self.scans[split]))
        self.root = Path(generator.folder(root, all_scans)) if generator is not None else Path(root)
        self._generator_parent = Path(root)
        self.n_views = int(n_views)
        self.eval_n_views = int(eval_n_views) if eval_n_views is not None else self.n_views
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.num_workers = int(num_workers)
        self.options = dict(options or {})
        self.split_options = {"train": dict(train_options or {}), "val": dict(eval_options or {}),
                              "test": dict(eval_options or {})}
        self.train_samples_per_epoch = train_samples_per_epoch
        self.skip_bad_samples = bool(skip_bad_samples)
        self.seed = int(seed)
        self.datasets: dict[str, Dataset] = {}
        self._train_loader: ResumableDataLoader | None = None
        self._resume_state: dict[str, int] | None = None
        self._in_use = None  # the shared lock on a generated folder while it is read

    @property
    def layout(self) -> str:
        """What the data-set class expects ``root`` to be (its ``LAYOUT``), for messages."""
        cls = getattr(self.dataset, "func", self.dataset)
        return getattr(cls, "LAYOUT", getattr(cls, "__name__", str(cls)))

    def prepare_data(self) -> None:
        if self.generator is not None and not self.generator.is_complete(self.root):
            with folder_lock(self.root, shared=False):  # jobs with the same settings: one writes, the others wait
                self.generator(self._generator_parent, scans=list(dict.fromkeys(
                    s for split in SPLITS for s in self.scans[split])))

    def build(self, split: str) -> Dataset:
        """The data set of one split (validated at construction)."""
        if not self.root.exists():
            raise FileNotFoundError(f"data root {self.root} does not exist: data.root must be {self.layout}")
        if not self.scans[split]:
            raise ValueError(f"no {split} scans configured (data.{split}_scans)")
        options = {**self.options, **self.split_options[split]}
        n_views = self.n_views if split == "train" else self.eval_n_views
        dataset = self.dataset(root=self.root, scans=self.scans[split], split=split, n_views=n_views,
                               seed=self.seed, **options)
        batch = self.batch_size if split == "train" else self.eval_batch_size
        if getattr(dataset, "sizes_vary", False) and batch > 1:
            raise MVSDataError(f"the {split} scenes under {self.root} differ in image size, so a batch holds one "
                               f"sample: set data.{'batch_size' if split == 'train' else 'eval_batch_size'}=1 "
                               "(trainer.accumulate_grad_batches for a larger effective batch)")
        if split != "train":
            return dataset
        dataset = EpochKeyed(dataset)
        return SkipBadSamples(dataset) if self.skip_bad_samples else dataset

    def setup(self, stage: str | None = None) -> None:
        if self.generator is not None and self._in_use is None:
            self._in_use = acquire(self.root, shared=True)
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in wanted.get(stage, SPLITS) if stage else SPLITS:
            if split not in self.datasets and self.scans[split]:
                self.datasets[split] = self.build(split)

    def teardown(self, stage: str | None = None) -> None:
        if self._in_use is not None:
            self._in_use.close()
            self._in_use = None

    def _batches_done(self) -> int:
        """Training batches of the current epoch already consumed (what a checkpoint saved now has trained on)."""
        trainer = self.trainer
        return 0 if trainer is None else trainer.fit_loop.epoch_loop.batch_progress.current.processed

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        if split not in self.datasets:
            self.datasets[split] = self.build(split)
        dataset = self.datasets[split]
        collate = collate_skipping if isinstance(dataset, SkipBadSamples) else None
        common = dict(num_workers=self.num_workers, persistent_workers=self.num_workers > 0, collate_fn=collate)
        if split != "train":
            return DataLoader(dataset, batch_size=self.eval_batch_size, shuffle=False, **common)
        # the order and every random draw are functions of (seed, epoch): a resumed run continues exactly
        per_epoch = min(int(self.train_samples_per_epoch), len(dataset)) if self.train_samples_per_epoch else None
        sampler = EpochSampler(len(dataset), per_epoch, shuffle=shuffle, seed=self.seed,
                               view_counts=getattr(dataset, "source_views", None), batch_size=self.batch_size)
        distributed = self.trainer is not None and self.trainer.world_size > 1
        if distributed:  # Lightning shards the sampler across processes (epoch-end resume only)
            return DataLoader(dataset, batch_size=self.batch_size, sampler=sampler, drop_last=True, **common)
        loader = ResumableDataLoader(dataset, batch_size=self.batch_size, sampler=sampler, drop_last=True,
                                     batches_done=self._batches_done, **common)
        if self._resume_state is not None:
            loader.load_state_dict(self._resume_state)
            self._resume_state = None
        self._train_loader = loader
        return loader

    # The training position also travels as the data module's state: Lightning restores it before anything builds
    # the loader (the loader's own state is restored only if the loader is built after the loops are restored).
    def state_dict(self) -> dict[str, int]:
        return self._train_loader.state_dict() if self._train_loader is not None else {}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if state:
            self._resume_state = dict(state)

    def train_dataloader(self) -> DataLoader:
        if self.trainer is not None and getattr(self.trainer, "overfit_batches", 0):
            # debug=overfit: the same first samples, drawn alike, every epoch (plain integer keys: no epoch draws)
            if "train" not in self.datasets:
                self.datasets["train"] = self.build("train")
            dataset = self.datasets["train"]
            return DataLoader(dataset, batch_size=self.batch_size, shuffle=False, drop_last=True,
                              num_workers=self.num_workers,
                              collate_fn=collate_skipping if isinstance(dataset, SkipBadSamples) else None)
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
