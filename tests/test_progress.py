"""mhtrack.progress: a bar redrawn in place on a terminal, plain lines elsewhere, one summary."""

import io

import pytest

from mhtrack import progress
from mhtrack.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def clock(monkeypatch):
    """progress's clock, advanced by hand (seconds)."""
    now = [100.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    return now


def test_not_a_terminal_a_line_every_tenth_and_a_summary(clock):
    out = io.StringIO()
    bar = Progress(20, "track", stream=out)
    for k in range(20):
        clock[0] += 0.5
        bar.update(note=f"targets {k % 3}")
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [line.split(",")[0] for line in lines[:-1]] == [f"track: frame {2 * k}/20 ({10 * k} %)"
                                                           for k in range(1, 11)]
    assert lines[0] == "track: frame 2/20 (10 %), 2.0 frames/s, ETA 9 s, targets 1"
    assert lines[-2] == "track: frame 20/20 (100 %), 2.0 frames/s, done, targets 1"
    assert lines[-1] == "track: 20 frames in 10.0 s (targets 1)"


def test_not_a_terminal_a_line_every_ten_seconds_of_a_slow_job(clock):
    out = io.StringIO()
    bar = Progress(1000, "simulate s", stream=out)
    for _ in range(3):
        clock[0] += 11
        bar.update()
    assert out.getvalue().splitlines() == [f"simulate s: frame {k}/1000 (0 %), {1 / 11:.1f} frames/s, "
                                           f"ETA {(1000 - k) * 11} s" for k in (1, 2, 3)]


def test_not_a_terminal_names_the_unit_of_a_step(clock):
    out = io.StringIO()
    bar = Progress(2, "simulate-lighting", unit="images", stream=out)
    clock[0] += 1
    bar.update()
    assert out.getvalue() == "simulate-lighting: image 1/2 (50 %), 1.0 images/s, ETA 1 s\n"


def test_on_a_terminal_one_line_redrawn_then_the_summary(clock):
    out = _Terminal()
    bar = Progress(4, "simulate-lighting", unit="images", stream=out)
    for _ in range(4):
        clock[0] += 0.25
        bar.update()
    bar.close()
    text = out.getvalue()
    assert "\n" not in text[:-1] and text.endswith("\n")  # all on one line, redrawn by \r
    draws = text.split("\r")[1:]
    assert draws[0].startswith("simulate-lighting [#######.......................] 1/4 images, 4.0 images/s, ETA 1 s")
    assert draws[3].startswith("simulate-lighting [" + "#" * 30 + "] 4/4 images") and "done" in draws[3]
    assert draws[-1] == "simulate-lighting: 4 images in 1.0 s\x1b[K\n"


def test_a_terminal_is_redrawn_at_most_five_times_a_second(clock):
    out = _Terminal()
    bar = Progress(1000, "track", stream=out)
    for _ in range(100):
        clock[0] += 0.01
        bar.update()
    assert out.getvalue().count("\r") == 5  # one second: at 0.2, 0.4, ... 1.0 s


def test_disabled_writes_nothing(clock):
    out = _Terminal()
    bar = Progress(3, "x", stream=out, enabled=False)
    bar.update()
    bar.close()
    assert out.getvalue() == ""
