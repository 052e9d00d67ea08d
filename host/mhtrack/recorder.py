"""Recording of everything the tracker publishes, as it happens.

``RUN/tracks.csv``: one row per target and frame, header
``frame,id,x,y,z,vx,vy,vz,w_colour,w_flow,state,segment`` (metres, m/s, weights in [0, 1]).
``RUN/events.jsonl``: one JSON object per event (each with ``type`` and ``frame``).
``RUN/run.json``: optional metadata given at creation (``fps``, ``cameras``, ``source``).

A recording is one or more segments, numbered from 0. A new segment begins whenever the frame
numbers start again (the live service's ``start`` after a ``stop`` begins the source again; a
looping replay comes round): its rows carry its number in ``segment``, and a ``segment_started``
event (``frame``: its first frame, ``segment``: its number) in ``events.jsonl`` marks where its
events begin, so that no (segment, frame, id) repeats. Recordings made before segments have no
``segment`` column and are segment 0 throughout.

Both files are flushed after every frame, so a crash of the process loses at most the frame in
flight; with ``[recorder] fsync`` they are also fsynced, so that a crash of the machine (a power
cut) does too. What a power cut leaves is a last line without its newline: :func:`recorded_lines`
leaves it out with a :class:`RecordingWarning`. :class:`mhtrack.replay.ReplayEngine` reads a
recording back; :func:`mhtrack.evaluation.read_tracks` scores one segment.
"""

from __future__ import annotations

import json
import math
import os
import threading
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

from mhtrack.config import RecorderConfig
from mhtrack.snapshot import Snapshot

TRACKS_HEADER = ("frame", "id", "x", "y", "z", "vx", "vy", "vz", "w_colour", "w_flow", "state", "segment")
SEGMENT_STARTED = "segment_started"


class RecordingWarning(UserWarning):
    """A recording read back with something left out (a torn last line)."""


def recorded_lines(path: Path) -> list[str]:
    """The complete lines of a recorded file (``tracks.csv``, ``events.jsonl``), without their
    newlines. The recorder writes whole lines, so a last line without its newline is a write cut
    short (a power cut): it is left out, with a :class:`RecordingWarning` naming the file and line.
    Raises OSError (unreadable) or UnicodeDecodeError (not UTF-8)."""
    lines = path.read_bytes().split(b"\n")
    torn = lines.pop()  # b"" where the file ends with its newline
    if torn:
        warnings.warn(f"{path}:{len(lines) + 1}: the last line is cut short (a write interrupted by a crash "
                      "or power cut); left out", RecordingWarning, stacklevel=2)
    # decoded line by line, after the torn one is gone: a cut may split a multi-byte character
    return [line.decode("utf-8") for line in lines]


def event_segments(events: Iterable[dict]) -> Iterator[tuple[int, dict]]:
    """(segment, event) for the events of ``events.jsonl`` in their order: each event belongs to
    the segment of the last ``segment_started`` before it (a marker to its own), 0 before any."""
    segment = 0
    for e in events:
        if e.get("type") == SEGMENT_STARTED and isinstance(e.get("segment"), int):
            segment = e["segment"]
        yield segment, e


class Recorder:
    """Writes snapshots to a run folder. Thread-safe; use as a context manager.

    Args:
        run_dir: the run folder (created with its parents).
        meta: optional metadata written to ``RUN/run.json`` (for example ``{"fps": 25.0}``).
        overwrite: replace an existing recording; otherwise an existing ``tracks.csv`` raises
            FileExistsError naming it.
        settings: the [recorder] section (``fsync``).
    """

    def __init__(self, run_dir, meta: dict | None = None, overwrite: bool = False,
                 settings: RecorderConfig = RecorderConfig()):
        self.run_dir = Path(run_dir)
        tracks = self.run_dir / "tracks.csv"
        if tracks.exists() and not overwrite:
            raise FileExistsError(f"{tracks}: a recording exists already (choose another run folder)")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._fsync = settings.fsync
        if meta is not None:
            with (self.run_dir / "run.json").open("w", encoding="utf-8") as f:
                f.write(json.dumps(meta, indent=1) + "\n")
                self._flush(f)
        self._lock = threading.Lock()
        self._tracks = tracks.open("w", newline="", encoding="utf-8")
        self._events = (self.run_dir / "events.jsonl").open("w", encoding="utf-8")
        self._tracks.write(",".join(TRACKS_HEADER) + "\n")
        self._flush(self._tracks, self._events)
        if self._fsync:  # a new file survives a power cut only once its folder's entry for it does
            folder = os.open(self.run_dir, os.O_RDONLY)
            try:
                os.fsync(folder)
            finally:
                os.close(folder)
        self.frames_written = 0
        self.segment = 0
        self._last_frame = -math.inf

    def _flush(self, *files) -> None:
        for f in files:
            f.flush()
            if self._fsync:
                os.fsync(f.fileno())

    def write(self, snapshot: Snapshot) -> None:
        """Append one frame's targets and events and flush both files; a frame number that does
        not follow the last one written begins a new segment."""
        with self._lock:
            events = []
            if snapshot.frame <= self._last_frame:
                self.segment += 1
                events.append({"type": SEGMENT_STARTED, "frame": snapshot.frame, "segment": self.segment})
            self._last_frame = snapshot.frame
            lines = []
            for t in snapshot.targets:
                x, y, z = t.position
                vx, vy, vz = t.velocity
                lines.append(f"{snapshot.frame},{t.id},{x:.6f},{y:.6f},{z:.6f},{vx:.6f},{vy:.6f},{vz:.6f},"
                             f"{t.weights[0]:.4f},{t.weights[1]:.4f},{t.state},{self.segment}\n")
            events.extend(snapshot.events)
            self._tracks.writelines(lines)
            self._events.writelines(json.dumps(e, default=str) + "\n" for e in events)
            self._flush(self._tracks, self._events)
            self.frames_written += 1

    def write_event(self, event: dict) -> None:
        """Append one event raised outside a frame (for example a state change) and flush."""
        with self._lock:
            self._events.write(json.dumps(event, default=str) + "\n")
            self._flush(self._events)

    def close(self) -> None:
        with self._lock:
            self._tracks.close()
            self._events.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
