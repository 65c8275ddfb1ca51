"""What a reader of a data layout is: :class:`LayoutReader`, the members the data module, the file check and the
evaluation ask of every data set a config names (``data.dataset._target_``).

A reader is a ``torch.utils.data.Dataset`` of :class:`~mvsmamba.data.sample.Sample` s, each built by
:func:`~mvsmamba.data.sample.make_sample`. Readers of training data may also have ``set_epoch(epoch)`` (seed the
draws by epoch), ``set_source_count(sources)`` with ``source_views`` (the sampler's draw of the source count) and
``sizes_vary`` (samples differ in size, so batches hold one); the data module asks for those only where present.
"""
from __future__ import annotations

from typing import ClassVar, Protocol, runtime_checkable

from mvsmamba.data.file_checks import NeededFile
from mvsmamba.data.sample import Sample

__all__ = ["LayoutReader", "READER_MEMBERS", "missing_members", "PairList"]

#: a scan's pair list, MVSNet's pair.txt: (reference view id, [(source view id, score), ...] best first) per view
PairList = list[tuple[int, list[tuple[int, float]]]]


@runtime_checkable
class LayoutReader(Protocol):
    """A data set of one layout on disk; sample ``i`` is the ``i``-th (scan, reference view)."""

    #: one line: what ``data.root`` must hold (shown when it does not)
    LAYOUT: ClassVar[str]

    def __len__(self) -> int:
        """The number of samples."""

    def __getitem__(self, idx: int) -> Sample:
        """Sample ``idx``, read from disk (a random draw of sources where the reader draws them)."""

    def sample_key(self, idx: int) -> tuple[str, int]:
        """(scan, reference view id) of sample ``idx``, without reading it: the names of its output files."""

    def scan_pairs(self, scan: str) -> PairList:
        """The scan's whole pair list, every scored source (fusion checks more sources than a sample holds)."""

    def sample_files(self, idx: int) -> list[NeededFile]:
        """Every file sample ``idx`` may read, in any epoch, checked before the first step (docs/data.md)."""


#: the members of :class:`LayoutReader`, for checks of a reader class (``issubclass`` refuses a protocol with an
#: attribute, and an instance needs its data on disk)
READER_MEMBERS: tuple[str, ...] = ("LAYOUT", "__len__", "__getitem__", "sample_key", "scan_pairs", "sample_files")


def missing_members(reader: type) -> list[str]:
    """The members of :class:`LayoutReader` the class ``reader`` lacks ([] for a reader)."""
    return [name for name in READER_MEMBERS if getattr(reader, name, None) is None]
