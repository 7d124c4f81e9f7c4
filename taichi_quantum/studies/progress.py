"""A small text progress bar on stderr (redrawn in place on a terminal, a line per 10% otherwise)."""
from __future__ import annotations

import sys
import time


class Progress:
    """Counts ``total`` units of work; ``advance(label)`` after each one."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total = max(1, int(total))
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.start = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_decile = -1

    def add(self, units: int) -> None:
        """Grow the total (a study that learns its size while running)."""
        self.total += max(0, int(units))

    def advance(self, label: str = "", units: int = 1) -> None:
        self.done = min(self.total, self.done + units)
        frac = self.done / self.total
        elapsed = time.perf_counter() - self.start
        if self._tty:
            filled = int(self.width * frac)
            bar = "#" * filled + "-" * (self.width - filled)
            self.stream.write(f"\r[{bar}] {100 * frac:5.1f}% {elapsed:6.1f}s {label[:40]:40s}")
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = int(10 * frac)
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(f"[{100 * frac:5.1f}%] {elapsed:6.1f}s {label}\n")
        self.stream.flush()
