"""LightningDataModule over any data-set layout (a data-set class chosen by ``_target_``); generates the synthetic
set on first use and checks every file a run will read before the first step (:mod:`mvsmamba.data.file_checks`)."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import lightning as L
from torch.utils.data import DataLoader, Dataset, default_collate

from mvsmamba.data.file_checks import check_files, problem_of
from mvsmamba.data.io import MVSDataError
from mvsmamba.data.sampling import DatasetWrapper, EpochKeyed, EpochSampler, ResumableDataLoader
from mvsmamba.utils.locks import FolderBusyError, acquire, folder_lock

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
#: the splits whose samples with broken files ``skip_bad_samples`` leaves out (test samples make the results)
SKIPPABLE_SPLITS = ("train", "val")
#: broken files named in the data module's record (``file_check``), the rest counted
RECORDED_PROBLEMS = 20
#: seconds between tries for a folder that another job holds and has not finished (s)
WAIT_RETRY_S = 1.0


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


class KeptSamples(DatasetWrapper):
    """The samples ``kept`` (indices into ``dataset``, in order) of a data set whose other samples read broken
    files; each kept sample is read, and draws its randomness, as the data set's own sample ``kept[i]``."""

    def __init__(self, dataset: Dataset, kept: Sequence[int]):
        super().__init__(dataset)
        self.kept = list(kept)

    def __len__(self) -> int:
        return len(self.kept)

    def __getitem__(self, index: int) -> dict:
        return self.dataset[self.kept[index]]

    def sample_key(self, index: int) -> Any:
        return self.dataset.sample_key(self.kept[index])

    def sample_files(self, index: int) -> list:
        return self.dataset.sample_files(self.kept[index])


class MVSDataModule(L.LightningDataModule):
    """Train/val/test data sets of one layout under ``root``.

    dataset: the data-set class, called as ``dataset(root=, scans=, split=, n_views=, seed=, **options)`` (a Hydra
    ``_partial_`` of e.g. :class:`~mvsmamba.data.dtu.DTUTrainDataset`). options: keyword arguments for every
    split's data set; train_options/eval_options add to them per split (e.g. robust training for train only).
    generator: optional generated data set (:class:`~mvsmamba.synthetic.SyntheticDTU`): ``root`` is then
    the parent of its folders, one per set of generator parameters, generated in :meth:`prepare_data` and locked
    (shared) from :meth:`setup` to :meth:`teardown`, so jobs with other settings never touch it.
    train_samples_per_epoch: draw that many training samples per epoch (a fresh random subset each epoch) instead
    of all of them, for generated data sets whose epochs would otherwise be arbitrary.

    check_files: before the first step, every file the run's splits will read (training: train, val and test;
    evaluation: test) is checked (:func:`~mvsmamba.data.file_checks.check_files`, cached per file); a broken one is
    an error naming it. skip_bad_samples: the train and val samples that read a broken file are left out instead,
    counted and logged once (:attr:`file_check`), and a training sample whose files break later is left out of its
    batch and reported at the end of each epoch (test samples are never left out). Each sample is a dict as
    documented in docs/architecture.md (imgs, proj_matrices, depth_values, depth, mask, metadata).
    """

    def __init__(self, root: str, dataset: Callable[..., Dataset], train_scans: Sequence[str] | str | None = None,
                 val_scans: Sequence[str] | str | None = None, test_scans: Sequence[str] | str | None = None,
                 n_views: int = 5, eval_n_views: int | None = None, batch_size: int = 1, eval_batch_size: int = 1,
                 num_workers: int = 0, options: dict[str, Any] | None = None,
                 train_options: dict[str, Any] | None = None, eval_options: dict[str, Any] | None = None,
                 generator: Any | None = None, train_samples_per_epoch: int | None = None,
                 skip_bad_samples: bool = False, check_files: bool = True, seed: int = 0):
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
        self.check_files = bool(check_files)
        #: what the file check found: files checked, broken files (the first RECORDED_PROBLEMS), and per split the
        #: samples left out (``left_out``); empty until a check ran
        self.file_check: dict[str, Any] = {}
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
        """Generate the synthetic folder unless it is complete. Jobs with the same settings: one writes, the others
        wait for its writing to end (a shared lock), not for its training: the writer reads under a shared lock,
        which a waiting writer's exclusive lock would wait behind until that job ended."""
        if self.generator is None:
            return
        while not self.generator.is_complete(self.root):
            try:
                with folder_lock(self.root, shared=False, wait=False):
                    if not self.generator.is_complete(self.root):
                        self.generator(self._generator_parent, scans=list(dict.fromkeys(
                            s for split in SPLITS for s in self.scans[split])))
                return
            except FolderBusyError:
                log.info("%s is being written by another job; waiting for it", self.root)
                with folder_lock(self.root, shared=True):  # granted once no job writes it
                    pass
                if not self.generator.is_complete(self.root):  # a crashed writer's folder, held shared by readers
                    time.sleep(WAIT_RETRY_S)

    def build(self, split: str) -> Dataset:
        """The data set of one split (validated at construction, its files checked)."""
        return self._build([split])[split]

    def dataset_at(self, split: str, n_views: int) -> Dataset:
        """The ``split`` (val or test) data set at ``n_views`` views (a reference and ``n_views - 1`` sources),
        without its file check: the split's own data set, its view count and :attr:`file_check` stay as they
        are (what fits the confidence head at several view counts reads)."""
        if split == "train":
            raise ValueError("dataset_at serves the evaluation splits (val, test), not train")
        configured = self.eval_n_views
        self.eval_n_views = int(n_views)
        try:
            return self._construct(split)
        finally:
            self.eval_n_views = configured

    def _construct(self, split: str) -> Dataset:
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
        return dataset

    def _build(self, splits: Sequence[str]) -> dict[str, Dataset]:
        """The data sets of ``splits``, the files of all of them checked together before any is returned."""
        datasets = {split: self._construct(split) for split in splits}
        kept = self._check(datasets) if self.check_files else {}
        for split, dataset in datasets.items():
            if split in kept:
                dataset = KeptSamples(dataset, kept[split])
            if split == "train":
                dataset = EpochKeyed(dataset)
                dataset = SkipBadSamples(dataset) if self.skip_bad_samples else dataset
            datasets[split] = dataset
        return datasets

    def _check(self, datasets: dict[str, Dataset]) -> dict[str, list[int]]:
        """Check every file the samples of ``datasets`` read; returns, per split that has samples with broken
        files, the indices of those to keep (``skip_bad_samples``), or raises naming the first broken file."""
        listed = {split: d for split, d in datasets.items() if hasattr(d, "sample_files")}
        for split in datasets.keys() - listed.keys():
            log.info("the %s data set (%s) does not list its files (sample_files): they are checked as they are "
                     "read", split, type(datasets[split]).__name__)
        needs = {split: [d.sample_files(i) for i in range(len(d))] for split, d in listed.items()}
        unique = set(need for per in needs.values() for files in per for need in files)
        verdicts = check_files(self.root, unique)
        bad = {need: found for need in unique if (found := problem_of(need, verdicts[need.path]))}
        broken = sorted(set(bad.values()))
        self.file_check = {"files": len(verdicts), "broken_files": len(broken),
                           "problems": broken[:RECORDED_PROBLEMS], "left_out": {}}
        if not broken:
            return {}
        problems = {split: {i: next(bad[n] for n in files if n in bad) for i, files in enumerate(per)
                            if not bad.keys().isdisjoint(files)} for split, per in needs.items()}
        stopping = [split for split, per in problems.items()
                    if per and not (self.skip_bad_samples and split in SKIPPABLE_SPLITS)]
        if stopping:
            more = f" (and {len(broken) - 1} more broken data file(s))" if len(broken) > 1 else ""
            hint = (f"; {stopping[0]} samples are never left out: repair the file or drop its scan"
                    if stopping[0] not in SKIPPABLE_SPLITS else
                    "; data.skip_bad_samples=true leaves out the train and val samples that read broken files")
            first = next(iter(problems[stopping[0]].values()))
            raise MVSDataError(f"{first}{more}{hint}")
        kept = {}
        for split, per in problems.items():
            if not per:
                continue
            total = len(needs[split])
            if len(per) == total:
                raise MVSDataError(f"every {split} sample reads a broken file, e.g. {next(iter(per.values()))}")
            kept[split] = [i for i in range(total) if i not in per]
            self.file_check["left_out"][split] = len(per)
            shown = "; ".join(sorted(set(per.values()))[:3]) + ("; ..." if len(set(per.values())) > 3 else "")
            log.warning("left out %d of %d %s samples, which read broken files (data.skip_bad_samples): %s",
                        len(per), total, split, shown)
        return kept

    def setup(self, stage: str | None = None) -> None:
        if self.generator is not None and self._in_use is None:
            self._in_use = acquire(self.root, shared=True)
        wanted = {"fit": ("train", "val", "test"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        # fitting checks the test split's files too: train.py tests the final weights, and must not find a broken
        # file only then
        splits = [split for split in (wanted.get(stage, SPLITS) if stage else SPLITS)
                  if split not in self.datasets and self.scans[split]]
        if splits:
            self.datasets.update(self._build(splits))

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
                               view_counts=getattr(dataset, "source_views", None), batch_size=self.batch_size,
                               view_weights=getattr(dataset, "source_view_weights", None))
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
