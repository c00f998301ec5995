"""Progress of a sweep on the terminal or in a log: runs done, failed and remaining, and an estimate."""
from __future__ import annotations

import sys
import time
from typing import Optional, TextIO


class SweepProgress:
    """Runs done (of which failed) and remaining, elapsed time, estimate: one line redrawn on a
    terminal, or one line per finished run into a log (`terminal` false)."""

    def __init__(self, total: int, stream: Optional[TextIO] = None, terminal: bool = True):
        self.stream = sys.stderr if stream is None else stream
        self.total = total
        self.terminal = terminal
        self.done = self.failed = 0
        self._wall0 = time.monotonic()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        self.draw()

    def draw(self) -> None:
        elapsed = time.monotonic() - self._wall0
        left = self.total - self.done
        eta = f", ~{elapsed * left / self.done:.0f} s left" if self.done and left else ""
        counts = f"{self.done}/{self.total} done, {self.failed} failed, {left} remaining, {elapsed:.0f} s{eta}"
        if self.terminal:
            width = 30
            filled = int(round(width * self.done / max(self.total, 1)))
            self.stream.write(f"\rsweep [{'#' * filled}{'-' * (width - filled)}] {counts} ")
        elif self.done:
            self.stream.write(f"sweep: {counts}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.terminal:
            self.stream.write("\n")
            self.stream.flush()


class NoSweepProgress:
    def update(self, failed: bool) -> None:
        pass

    def draw(self) -> None:
        pass

    def close(self) -> None:
        pass
