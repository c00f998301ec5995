"""A one-line progress bar on stderr for long runs (no dependency).

The step loop calls `update` often; it only looks at the clock and redraws at most every
`REFRESH_S` seconds, so its cost in the loop is one comparison and one clock read.
"""
from __future__ import annotations

import sys
import time
from typing import Optional, TextIO

REFRESH_S = 0.25
#: Runs shorter than this draw no bar at all.
FIRST_DRAW_S = 1.0
_WIDTH = 30


class ProgressBar:
    """Shows simulated time against stop time, elapsed wall time and an estimate of what is left."""

    def __init__(self, start_time: float, stop_time: float, label: str = "",
                 stream: Optional[TextIO] = None):
        self.stream = sys.stderr if stream is None else stream
        self.start_time = start_time
        self.span = max(stop_time - start_time, 1e-300)
        self.label = label
        self._wall0 = time.monotonic()
        self._next = self._wall0 + FIRST_DRAW_S
        self._drawn = False

    @staticmethod
    def wanted(quiet: bool, stream: Optional[TextIO] = None) -> bool:
        """A bar is drawn unless asked to be quiet or stderr is not a terminal."""
        stream = sys.stderr if stream is None else stream
        return not quiet and hasattr(stream, "isatty") and stream.isatty()

    def update(self, t: float) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + REFRESH_S
        fraction = min(max((t - self.start_time) / self.span, 0.0), 1.0)
        elapsed = now - self._wall0
        left = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
        filled = int(round(fraction * _WIDTH))
        bar = "#" * filled + "-" * (_WIDTH - filled)
        eta = f"{left:6.0f} s left" if left == left else "       ..."
        self.stream.write(f"\r{self.label} [{bar}] {100 * fraction:5.1f}%  t={t:9.4f} s  "
                          f"{elapsed:6.0f} s elapsed {eta}")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """End the bar's line so later messages start on a fresh line."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


class NoProgress:
    """Stands in for `ProgressBar` when no bar is wanted."""

    def update(self, t: float) -> None:
        pass

    def close(self) -> None:
        pass


def progress_for(start_time: float, stop_time: float, label: str, quiet: bool):
    """A `ProgressBar` if one is wanted on this stderr, else a `NoProgress`."""
    if ProgressBar.wanted(quiet):
        return ProgressBar(start_time, stop_time, label)
    return NoProgress()
