"""Progress of a long job (rendering, tracking) on stderr, the one mechanism of every command.

On a terminal, one bar redrawn in place (at most five times a second); elsewhere (a log file, a
pipe, CI), plain lines ``LABEL: frame 8/75 (10 %), ...``, one every 10 % of the job or every 10
seconds, whichever comes first, so that a log shows the job advancing without a line per frame.
Either way :meth:`Progress.close` ends with one summary line ``LABEL: N UNIT in S s``.

    bar = Progress(len(frames), "track", enabled=not quiet)
    for frame in frames:
        ...
        bar.update(note=f"targets {k}")
    bar.close()
"""

from __future__ import annotations

import sys
import time

REDRAW_S = 0.2  # a terminal's bar is redrawn at most this often
LINE_EVERY_PERCENT = 10  # elsewhere, a line every 10 % of the job ...
LINE_EVERY_S = 10.0  # ... or every 10 seconds


class Progress:
    """``total`` steps of ``unit``; ``label`` starts every line; ``stream`` defaults to stderr (as
    it is when the bar is made); ``enabled=False`` writes nothing at all."""

    def __init__(self, total: int, label: str, unit: str = "frames", stream=None, enabled: bool = True):
        self.total, self.label, self.unit = max(1, int(total)), label, unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0
        self.note = ""
        self.start = time.perf_counter()
        self._last = self.start  # time of the last line or redraw
        self._next_percent = LINE_EVERY_PERCENT  # of the next plain line

    def _rate(self) -> float:
        elapsed = time.perf_counter() - self.start
        return self.done / elapsed if elapsed > 0 else 0.0

    def _rest(self) -> str:
        rate = self._rate()
        left = self.total - self.done
        eta = f"ETA {left / rate:.0f} s" if rate > 0 and left > 0 else ("done" if left <= 0 else "ETA ?")
        note = f", {self.note}" if self.note else ""
        return f"{rate:.1f} {self.unit}/s, {eta}{note}"

    def bar(self, width: int = 30) -> str:
        """The terminal's line: ``LABEL [####......] done/total UNIT, rate, ETA[, note]``."""
        filled = min(width, width * self.done // self.total)
        return f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} {self.unit}, " \
               f"{self._rest()}"

    def line(self) -> str:
        """A log's line: ``LABEL: frame done/total (P %), rate, ETA[, note]`` (``frame``: the unit,
        singular), as ``track`` wrote it before, so that what reads logs for it still finds it."""
        item = self.unit[:-1] if self.unit.endswith("s") else self.unit
        return f"{self.label}: {item} {self.done}/{self.total} ({100 * self.done // self.total} %), {self._rest()}"

    def update(self, n: int = 1, note: str | None = None) -> None:
        """``n`` more steps done; ``note`` (e.g. ``"targets 3"``) is shown from now on."""
        if not self.enabled:
            return
        self.done += n
        if note is not None:
            self.note = note
        now = time.perf_counter()
        if self.tty:
            if now - self._last >= REDRAW_S or self.done >= self.total:
                self._last = now
                self.stream.write("\r" + self.bar() + "\x1b[K")  # erase what a longer line left
                self.stream.flush()
            return
        if 100 * self.done >= self._next_percent * self.total or now - self._last >= LINE_EVERY_S:
            self._last = now
            while 100 * self.done >= self._next_percent * self.total:
                self._next_percent += LINE_EVERY_PERCENT
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        """Write the summary line (on a terminal, in the bar's place)."""
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        note = f" ({self.note})" if self.note else ""
        summary = f"{self.label}: {self.done} {self.unit} in {elapsed:.1f} s{note}"
        self.stream.write(("\r" + summary + "\x1b[K\n") if self.tty else summary + "\n")
        self.stream.flush()
