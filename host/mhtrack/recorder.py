"""Recording of everything the tracker publishes, as it happens.

``RUN/tracks.csv``: one row per target and frame, header
``frame,id,x,y,z,vx,vy,vz,w_colour,w_flow,state`` (metres, m/s, weights in [0, 1]).
``RUN/events.jsonl``: one JSON object per event (each with ``type`` and ``frame``).
``RUN/run.json``: optional metadata given at creation (``fps``, ``cameras``, ``source``).
Both files are flushed after every frame, so a crash loses at most the frame in flight.
:class:`mhtrack.replay.ReplayEngine` reads a recording back.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from mhtrack.snapshot import Snapshot

TRACKS_HEADER = ("frame", "id", "x", "y", "z", "vx", "vy", "vz", "w_colour", "w_flow", "state")


class Recorder:
    """Writes snapshots to a run folder. Thread-safe; use as a context manager.

    Args:
        run_dir: the run folder (created with its parents).
        meta: optional metadata written to ``RUN/run.json`` (for example ``{"fps": 25.0}``).
        overwrite: replace an existing recording; otherwise an existing ``tracks.csv`` raises
            FileExistsError naming it.
    """

    def __init__(self, run_dir, meta: dict | None = None, overwrite: bool = False):
        self.run_dir = Path(run_dir)
        tracks = self.run_dir / "tracks.csv"
        if tracks.exists() and not overwrite:
            raise FileExistsError(f"{tracks}: a recording exists already (choose another run folder)")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if meta is not None:
            (self.run_dir / "run.json").write_text(json.dumps(meta, indent=1) + "\n")
        self._lock = threading.Lock()
        self._tracks = tracks.open("w", newline="")
        self._events = (self.run_dir / "events.jsonl").open("w")
        self._tracks.write(",".join(TRACKS_HEADER) + "\n")
        self._tracks.flush()
        self.frames_written = 0

    def write(self, snapshot: Snapshot) -> None:
        """Append one frame's targets and events and flush both files."""
        lines = []
        for t in snapshot.targets:
            x, y, z = t.position
            vx, vy, vz = t.velocity
            lines.append(f"{snapshot.frame},{t.id},{x:.6f},{y:.6f},{z:.6f},{vx:.6f},{vy:.6f},{vz:.6f},"
                         f"{t.weights[0]:.4f},{t.weights[1]:.4f},{t.state}\n")
        events = [json.dumps(e, default=str) + "\n" for e in snapshot.events]
        with self._lock:
            self._tracks.writelines(lines)
            self._events.writelines(events)
            self._tracks.flush()
            self._events.flush()
            self.frames_written += 1

    def write_event(self, event: dict) -> None:
        """Append one event raised outside a frame (for example a state change) and flush."""
        with self._lock:
            self._events.write(json.dumps(event, default=str) + "\n")
            self._events.flush()

    def close(self) -> None:
        with self._lock:
            self._tracks.close()
            self._events.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
