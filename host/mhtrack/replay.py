"""The replay of a recording: :class:`ReplayEngine` serves ``RUN/tracks.csv`` and
``RUN/events.jsonl`` as if live, speaking the engine protocol of :mod:`mhtrack.snapshot`."""

from __future__ import annotations

import collections
import csv
import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np

from mhtrack import config as _config
from mhtrack.health import Health
from mhtrack.recorder import SEGMENT_STARTED, event_segments, recorded_lines
from mhtrack.snapshot import (BACKGROUND_STATES, SERVER_EVENT_TYPES, TARGET_STATES, OnlineParams, Snapshot, SourceError,
                              TargetState)


def project_box(camera, position, box_size) -> tuple[float, float, float, float] | None:
    """(x0, y0, x1, y1) pixel bounds of the target box seen by ``camera`` (a
    :class:`mhtrack.camera.Camera`), clipped to the image; None when any corner is behind the camera
    or the box misses the image."""
    from mhtrack.ops.project import box_corners
    floor = np.array([[float(position[0]), float(position[1]), 0.0]])
    pixels, in_front = camera.project(box_corners(floor, box_size)[0])
    if not np.all(in_front):
        return None
    x0, y0 = np.min(pixels, axis=0)
    x1, y1 = np.max(pixels, axis=0)
    x0, y0 = max(float(x0), 0.0), max(float(y0), 0.0)
    x1, y1 = min(float(x1), float(camera.width)), min(float(y1), float(camera.height))
    if x0 >= x1 or y0 >= y1:
        return None
    return (x0, y0, x1, y1)


_REQUIRED_COLUMNS = ("frame", "id", "x", "y", "z", "vx", "vy", "vz")
# raised afresh by the replaying server and its recorder (which marks segments of its own)
_NOT_REPLAYED = (*SERVER_EVENT_TYPES, SEGMENT_STARTED)
_VIDEO_SUFFIXES = (".mkv", ".avi", ".mp4", ".mov")
# A recording holds no capture times, and its positions are of the past whatever they were: a robot
# that reaches a replay by mistake must not take them for the room's now.
REPLAY_HEALTH = Health(notes=("replay of a recording: the positions are not of the room now",))


def _read_tracks(path: Path) -> dict[tuple[int, int], list[dict]]:
    """The rows of ``tracks.csv`` by (segment, frame); without a ``segment`` column, all segment 0."""
    rows: dict[tuple[int, int], list[dict]] = collections.defaultdict(list)
    try:
        lines = recorded_lines(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    reader = csv.DictReader(lines)
    header = reader.fieldnames or []
    missing = [c for c in _REQUIRED_COLUMNS if c not in header]
    if missing:
        raise SourceError(f"{path}: header must start with {','.join(_REQUIRED_COLUMNS)}; "
                          f"missing {', '.join(missing)}")
    for line, row in enumerate(reader, start=2):
        try:
            frame, tid, segment = int(row["frame"]), int(row["id"]), int(row.get("segment") or 0)
            values = {k: float(row[k]) for k in _REQUIRED_COLUMNS[2:]}
            for k in ("w_colour", "w_flow"):
                if row.get(k) not in (None, ""):
                    values[k] = float(row[k])
        except (TypeError, ValueError):
            raise SourceError(f"{path}:{line}: not a number in {dict(row)}") from None
        if not all(math.isfinite(v) for v in values.values()):
            raise SourceError(f"{path}:{line}: non-finite value in {dict(row)}")
        state = row.get("state") or "tracking"
        if state not in TARGET_STATES:
            raise SourceError(f"{path}:{line}: state must be one of {', '.join(TARGET_STATES)}, "
                              f"got {state!r}")
        values.update(id=tid, state=state)
        rows[segment, frame].append(values)
    return rows


def _read_events(path: Path) -> dict[tuple[int, int], list[dict]]:
    """The events of ``events.jsonl`` by (segment, frame), the ``segment_started`` markers included."""
    events: dict[tuple[int, int], list[dict]] = collections.defaultdict(list)
    if not path.exists():
        return events
    try:
        text_lines = recorded_lines(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    parsed = []
    for line, text in enumerate(text_lines, start=1):
        if not text.strip():
            continue
        try:
            event = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SourceError(f"{path}:{line}: not JSON ({exc.msg})") from None
        if not isinstance(event, dict) or not isinstance(event.get("frame"), int) or "type" not in event:
            raise SourceError(f"{path}:{line}: an event needs an integer 'frame' and a 'type'")
        parsed.append(event)
    for segment, event in event_segments(parsed):
        events[segment, event["frame"]].append(event)
    return events


def _source_fps(run_dir: Path, input_dir: Path | None) -> float | None:
    meta = run_dir / "run.json"
    if meta.exists():
        try:
            fps = json.loads(meta.read_text(encoding="utf-8")).get("fps")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            raise SourceError(f"{meta}: not a readable JSON object") from None
        if fps is not None:
            if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and 0 < fps < math.inf):
                raise SourceError(f"{meta}: fps must be a positive number, got {fps!r}")
            return float(fps)
    if input_dir is not None:
        for scenario in sorted(input_dir.glob("*.toml")):
            try:
                fps = tomllib.loads(scenario.read_text(encoding="utf-8")).get("scenario", {}).get("fps")
            except tomllib.TOMLDecodeError:
                continue
            if fps:
                return float(fps)
    return None


def _recorded_areas(run_dir: Path, cfg: _config.Config) -> _config.Config:
    """``cfg`` with the areas the recording was made with (``RUN/config.toml``) where it sets none."""
    recorded = run_dir / "config.toml"
    if cfg.areas.tracking_area or not recorded.is_file():
        return cfg
    try:
        return dataclasses.replace(cfg, areas=_config.load_config(recorded).areas)
    except _config.ConfigError:
        return cfg  # an unreadable recorded config: the dashboard spans the targets instead


class ReplayEngine:
    """Replays a recording (``RUN/tracks.csv``, ``RUN/events.jsonl``) as if it were live.

    Each ``step`` returns the next frame, from the first to the last recorded frame (frames without
    targets included) of each segment in turn (:mod:`mhtrack.recorder`: a pass of the source, whose
    frame numbers start again; trajectories, lighting and background start afresh with it).
    Trajectories are rebuilt from the recorded positions; with ``input_dir`` (a simulator output
    folder: ``<camera>/%06d.png`` or ``<camera>.mkv`` plus ``calibration/``) the camera images are
    shown and each target's box is projected into every camera (``regions``); ``views`` are then the cameras the box projects into. The frame rate is ``fps`` if given, else
    ``RUN/run.json``'s, else the scenario's in ``input_dir``, else 25. The snapshots' capture time
    is when the replay read the frame (the recording holds none) and their health is never ok
    (:data:`REPLAY_HEALTH`).

    Args:
        run_dir: the recording folder.
        input_dir: optional simulator output folder the recording was made from.
        config: configuration (box size, camera names, fixed weights for recordings without
            weights); get_params shows its online parameters, which set_param refuses to change.
        loop: start again at the first frame after the last, instead of ending.
        trajectory_length: (x, y) positions kept per target.
    """

    def __init__(self, run_dir, input_dir=None, config: _config.Config | None = None, fps: float | None = None,
                 loop: bool = False, trajectory_length: int = 50):
        self.run_dir = Path(run_dir)
        tracks = self.run_dir / "tracks.csv"
        if not tracks.is_file():
            raise SourceError(f"{self.run_dir}: not a recording (no tracks.csv)")
        self._params = OnlineParams(config or _config.Config())
        self.cfg = _recorded_areas(self.run_dir, config or _config.Config())
        self._rows = _read_tracks(tracks)
        self._events = _read_events(self.run_dir / "events.jsonl")
        self.input_dir = Path(input_dir) if input_dir is not None else None
        self._cams = []
        self._videos: dict[str, object] = {}
        if self.input_dir is not None:
            self._open_input()
        spans: dict[int, list[int]] = {}
        for segment, frame in sorted(set(self._rows) | set(self._events)):
            spans.setdefault(segment, [frame, frame])[1] = frame
        if not spans:
            raise SourceError(f"{tracks}: the recording holds no frame")
        # (segment, first frame, last frame) in the order played
        self.segments = tuple((segment, lo, hi) for segment, (lo, hi) in sorted(spans.items()))
        self.cameras = tuple(c.name for c in self._cams)
        if fps is not None and not 0 < fps < math.inf:
            raise SourceError(f"{self.run_dir}: the frame rate must be positive, got {fps}")
        self.fps = float(fps or _source_fps(self.run_dir, self.input_dir) or 25.0)
        self.loop = loop
        self.trajectory_length = trajectory_length
        self._image_cache: tuple[int, dict] = (-1, {})
        self.reset()

    def _open_input(self) -> None:
        from mhtrack.camera import load_calibration_dir
        cfg = self._params.config
        calib = Path(cfg.cameras.calibration) if cfg.cameras.calibration else self.input_dir / "calibration"
        cams = load_calibration_dir(calib)
        if cfg.cameras.names:
            by_name = {c.name: c for c in cams}
            unknown = [n for n in cfg.cameras.names if n not in by_name]
            if unknown:
                raise SourceError(f"cameras.names: no calibration for {', '.join(unknown)} in {calib}")
            cams = [by_name[n] for n in cfg.cameras.names]
        self._cams = cams

    def reset(self) -> None:
        """Rewind to the first recorded frame."""
        self._frame = None
        self._begin_segment(0)

    def _begin_segment(self, index: int) -> None:
        """Go to the first frame of ``self.segments[index]``, as the engine began that pass."""
        self._segment = index
        self._next = self.segments[index][1]
        self._history: dict[int, collections.deque] = {}
        self._lighting: dict[str, str] = {}
        self._background = "idle"
        for cap in self._videos.values():
            cap.release()
        self._videos = {}

    def step(self) -> Snapshot | None:
        if self._next > self.segments[self._segment][2]:
            if self._segment + 1 < len(self.segments):
                self._begin_segment(self._segment + 1)
            elif self.loop:
                self.reset()
            else:
                return None
        segment, frame = self.segments[self._segment][0], self._next
        self._next += 1
        cfg = self._params.config
        events = [e for e in self._events.get((segment, frame), ()) if e.get("type") not in _NOT_REPLAYED]
        for e in events:
            if e.get("type") == "lighting_change" and "camera" in e and "to" in e:
                self._lighting[str(e["camera"])] = str(e["to"])
            elif e.get("type") == "background_update" and e.get("state") in BACKGROUND_STATES:
                self._background = e["state"]
        targets = []
        present = set()
        for row in self._rows.get((segment, frame), ()):
            tid = row["id"]
            present.add(tid)
            hist = self._history.setdefault(tid, collections.deque(maxlen=self.trajectory_length))
            hist.append((row["x"], row["y"]))
            position = (row["x"], row["y"], row["z"])
            regions = {}
            for cam in self._cams:
                box = project_box(cam, position, cfg.tracker.box_size)
                if box is not None:
                    regions[cam.name] = box
            weights = (row.get("w_colour", cfg.fusion.fixed_w_colour), row.get("w_flow", cfg.fusion.fixed_w_flow))
            targets.append(TargetState(id=tid, position=position, velocity=(row["vx"], row["vy"], row["vz"]),
                                       state=row["state"], views=tuple(regions), weights=weights,
                                       trajectory=tuple(hist), regions=regions))
        for tid in [t for t in self._history if t not in present]:
            del self._history[tid]
        self._frame = frame
        self._read_videos(frame)
        return Snapshot(frame=frame, timestamp=frame / self.fps, targets=tuple(targets),
                        lighting=dict(self._lighting), background_update=self._background,
                        timings_ms={}, events=tuple(events), health=REPLAY_HEALTH)

    def _read_videos(self, frame: int) -> None:
        """Videos are read in order as the frames advance; image folders are read on demand."""
        import cv2
        images = {}
        for cam in self._cams:
            video = next((self.input_dir / f"{cam.name}{s}" for s in _VIDEO_SUFFIXES
                          if (self.input_dir / f"{cam.name}{s}").is_file()), None)
            if video is None:
                continue
            cap = self._videos.get(cam.name)
            if cap is None:
                cap = self._videos[cam.name] = cv2.VideoCapture(str(video))
                cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
            ok, image = cap.read()
            if ok:
                images[cam.name] = image
        if images:
            self._image_cache = (frame, images)

    def latest_images(self) -> dict[str, np.ndarray]:
        frame = self._frame
        if frame is None or self.input_dir is None:
            return {}
        cached_frame, cached = self._image_cache
        if cached_frame == frame:
            return cached
        import cv2
        images = {}
        for cam in self._cams:
            path = self.input_dir / cam.name / f"{frame:06d}.png"
            if path.is_file():
                image = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if image is not None:
                    images[cam.name] = image
        self._image_cache = (frame, images)
        return images

    def get_params(self) -> dict:
        return self._params.get()

    def set_param(self, key: str, value) -> None:
        """Refused: a replay serves the recorded tracks and tracks nothing, so no online parameter
        would change what it serves (answering ok would claim a change that does not happen)."""
        raise _config.ConfigError([f"{key}: a replay serves the recorded tracks and applies no parameter; "
                                   "serve the source to track it with other ones"])

    def close(self) -> None:
        for cap in self._videos.values():
            cap.release()
        self._videos = {}

