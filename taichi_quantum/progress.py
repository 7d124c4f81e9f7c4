"""Progress of long work (the studies, the benchmarks) on stderr: a ``rich`` progress bar on a
terminal, a plain line per 10% otherwise (a log file or CI stays readable)."""
from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import BarColumn, Progress as RichProgress, TaskProgressColumn, TextColumn, TimeElapsedColumn


class Progress:
    """Counts ``total`` units of work; ``advance(label)`` after each one, ``close()`` at the end
    (also a context manager)."""

    def __init__(self, total: int, stream=None):
        self.total = max(1, int(total))
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.start = time.perf_counter()
        self._last_decile = -1
        self._bar = None
        if hasattr(self.stream, "isatty") and self.stream.isatty():
            self._bar = RichProgress(TextColumn("{task.description:<36}"), BarColumn(), TaskProgressColumn(),
                                     TimeElapsedColumn(), console=Console(file=self.stream), transient=False)
            self._task = self._bar.add_task("", total=self.total)
            self._bar.start()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add(self, units: int) -> None:
        """Grow the total (a study that learns its size while running)."""
        self.total += max(0, int(units))
        if self._bar is not None:
            self._bar.update(self._task, total=self.total)

    def advance(self, label: str = "", units: int = 1) -> None:
        self.done = min(self.total, self.done + units)
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, description=label[:36])
            return
        decile = int(10 * self.done / self.total)
        if decile == self._last_decile:
            return
        self._last_decile = decile
        self.stream.write(f"[{100 * self.done / self.total:5.1f}%] {time.perf_counter() - self.start:6.1f}s {label}\n")
        self.stream.flush()

    def close(self) -> None:
        """Stop the bar (a no-op for plain lines, and when already closed)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
