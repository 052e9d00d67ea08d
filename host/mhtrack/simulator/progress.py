"""A one-line progress bar on stderr for long renders (redrawn on a terminal, summarised otherwise)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str, unit: str = "frames", stream=None, enabled: bool = True):
        self.total, self.label, self.unit = max(1, total), label, unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def _line(self) -> str:
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        width = 30
        filled = int(width * self.done / self.total)
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        return (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} {self.unit}, "
                f"{rate:.1f} {self.unit}/s, ETA {eta:.0f} s")

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if self.tty and (now - self._last > 0.2 or self.done >= self.total):
            self._last = now
            self.stream.write("\r" + self._line())
            self.stream.flush()

    def close(self) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        summary = f"{self.label}: {self.done} {self.unit} in {elapsed:.1f} s"
        self.stream.write(("\r" + self._line() + "\n") if self.tty else summary + "\n")
        self.stream.flush()
