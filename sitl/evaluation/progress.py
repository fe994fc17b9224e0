"""A tiny progress bar on stderr for long runs (no dependency).

It draws only when stderr is a terminal, so logs, pipes and tests stay clean; a run that is not watched
gets one log line at the end instead.
"""
from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

log = logging.getLogger(__name__)


def _clock(seconds: float) -> str:
    seconds = int(max(seconds, 0.0))
    return f"{seconds // 60:d}:{seconds % 60:02d}"


class Progress:
    """``with Progress(total, "broad") as bar: ... bar.advance()``."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None, width: int = 28):
        self.total = max(int(total), 0)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.done = 0
        self._start = time.monotonic()
        self._drawn = 0.0
        self._live = bool(getattr(self.stream, "isatty", lambda: False)())

    def __enter__(self) -> "Progress":
        self._draw(force=True)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def advance(self, n: int = 1) -> None:
        self.done = min(self.done + n, self.total) if self.total else self.done + n
        self._draw()

    def _draw(self, force: bool = False) -> None:
        if not self._live:
            return
        now = time.monotonic()
        if not force and now - self._drawn < 0.1 and self.done < self.total:
            return
        self._drawn = now
        elapsed = now - self._start
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        eta = elapsed / self.done * (self.total - self.done) if self.done else 0.0
        self.stream.write(
            f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total}"
            f" {_clock(elapsed)} eta {_clock(eta)} "
        )
        self.stream.flush()

    def close(self) -> None:
        elapsed = time.monotonic() - self._start
        if self._live:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
        log.info("%s: %d/%d tasks in %.1f s", self.label, self.done, self.total, elapsed)
