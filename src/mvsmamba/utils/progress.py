"""Progress of a long loop for a person at a terminal and for a log file alike (SLURM, nohup, CI)."""
from __future__ import annotations

import logging
import sys
import time
from typing import Callable

from rich.progress import Progress


class LoopProgress:
    """A transient bar on a terminal; elsewhere a log line at every tenth of ``total`` steps, worded by
    ``line(done, total, seconds)``. ``shown=False`` (a short loop) prints nothing."""

    def __init__(self, total: int, description: str, line: Callable[[int, int, float], str],
                 logger: logging.Logger, shown: bool = True):
        self.total, self.done, self._tenths = int(total), 0, 1  # the next tenth to log
        self._line, self._log, self._shown = line, logger, bool(shown) and total > 0
        self._start = time.monotonic()
        self._bar = None
        if self._shown and sys.stdout.isatty():
            self._bar = Progress(transient=True)
            self._bar.start()
            self._task = self._bar.add_task(description, total=self.total)

    def advance(self) -> None:
        self.done += 1
        if self._bar is not None:
            self._bar.advance(self._task)
        elif self._shown and self.done * 10 >= self._tenths * self.total:
            self._tenths += 1
            self._log.info(self._line(self.done, self.total, time.monotonic() - self._start))

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
