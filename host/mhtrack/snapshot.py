"""What the tracker publishes each frame, and the engine protocol the live service drives.

The tracker (``TrackerEngine``), the replay of a recording (:class:`ReplayEngine`), the TCP server,
the dashboard and the :class:`~mhtrack.recorder.Recorder` all speak in :class:`Snapshot` objects.
Units: metres, seconds, metres per second; the world frame is the cameras' (z up, floor at z = 0);
a target's ``position`` is the centre of its box's footprint on the floor.

Event dicts (``Snapshot.events``) always carry ``type`` and ``frame``; the types in use:

- ``target_registered`` / ``target_exited`` / ``target_lost`` with ``id``;
- ``lighting_change`` with ``camera``, ``from`` and ``to`` (lighting class names): the replay reads
  these back to show each camera's lighting class;
- ``background_update`` with ``state`` (``"updating"`` or ``"idle"``);
- ``zone_enter`` / ``zone_leave`` / ``intrusion`` / ``intrusion_cleared`` with ``zone`` and ``id``
  (raised by the server's zone monitor, :mod:`mhtrack.server.zones`);
- ``state`` with ``state`` (running / standby / stopped) and ``source_ended`` (raised by the server).
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Protocol, runtime_checkable

import numpy as np

from mhtrack import config as _config

TARGET_STATES = ("tracking", "coasting", "lost")
BACKGROUND_STATES = ("idle", "updating")
TARGET_FIELDS = ("id", "position", "velocity", "state", "views", "weights", "trajectory", "regions")
# Image keys of ``Engine.latest_images``: "<camera>" is the camera image, "<camera>:<stage>" a
# processing stage of it (for example "cam0:foreground").
STAGE_SEPARATOR = ":"
STAGES = ("foreground", "hs_bins", "flow")
# Events the server's zone monitor and state machine raise itself; a replay does not repeat the
# recorded ones, so that they are raised once, from the zones and state of the replaying server.
SERVER_EVENT_TYPES = ("zone_enter", "zone_leave", "intrusion", "intrusion_cleared", "state", "source_ended")

# Parameters that may change while the tracker runs (thresholds, particle budget, penalty, fusion
# rules); everything else needs a restart.
ONLINE_PARAMS = (
    "detector.enabled", "detector.occupancy_threshold", "detector.confirm_frames",
    "occlusion.visibility_threshold",
    "tracker.particle_budget", "tracker.position_noise", "tracker.acceleration_noise",
    "tracker.adapt_to_speed", "tracker.likelihood_lambda", "tracker.penalty", "tracker.penalty_distance",
    "tracker.penalty_factor", "tracker.smoothing", "tracker.loss_distance", "tracker.loss_frames",
    "fusion.enabled", "fusion.speed_threshold", "fusion.distance_threshold",
    "fusion.heading_threshold_deg", "fusion.rule",
    "lighting.enabled",
)


class SourceError(ValueError):
    """A source (recording, input folder) that cannot be opened or read; the message names it."""


@dataclass(frozen=True)
class TargetState:
    """One tracked person in one frame.

    Attributes:
        id: target id, unique while the target is tracked (freed when it leaves).
        position: (x, y, z) footprint centre of the target's box, metres.
        velocity: (vx, vy, vz) estimated velocity, m/s.
        state: "tracking" (updated from evidence), "coasting" (predicted only: too few views) or
            "lost" (declared lost this frame).
        views: names of the cameras whose evidence the filter used this frame.
        weights: (w_colour, w_flow) modality weights of the fusion, each in [0, 1].
        trajectory: recent (x, y) floor positions, metres, oldest first.
        regions: camera name -> (x0, y0, x1, y1) pixel box of the target's projected 3D box, clipped
            to the image; cameras where it is not visible are absent.
    """

    id: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    state: str = "tracking"
    views: tuple[str, ...] = ()
    weights: tuple[float, float] = (1.0, 0.0)
    trajectory: tuple[tuple[float, float], ...] = ()
    regions: Mapping[str, tuple[float, float, float, float]] = field(default_factory=dict)

    def __post_init__(self):
        if self.state not in TARGET_STATES:
            raise ValueError(f"target {self.id}: state must be one of {TARGET_STATES}, got {self.state!r}")
        # a non-finite position would reach robots as invalid JSON: refuse it where it is made
        for name in ("position", "velocity", "weights"):
            value = getattr(self, name)
            if not all(math.isfinite(v) for v in value):
                raise ValueError(f"target {self.id}: {name} must be finite, got {tuple(value)}")

    def to_dict(self, fields=None) -> dict:
        """JSON-ready dict of the chosen ``fields`` (all of :data:`TARGET_FIELDS` by default)."""
        out = {}
        for name in fields or TARGET_FIELDS:
            value = getattr(self, name)
            if name == "trajectory":
                value = [list(p) for p in value]
            elif name == "regions":
                value = {k: list(v) for k, v in value.items()}
            elif isinstance(value, tuple):
                value = list(value)
            out[name] = value
        return out


@dataclass(frozen=True)
class Snapshot:
    """Everything the tracker publishes for one frame.

    Attributes:
        frame: frame number of the source.
        timestamp: time of the frame, seconds since the start of the source.
        targets: the targets of this frame.
        lighting: camera name -> lighting class name ("good", "insufficient", ...).
        background_update: "idle" or "updating" (the background model update procedure runs).
        timings_ms: pipeline stage -> milliseconds spent on it this frame.
        events: event dicts raised this frame, each with "type" and "frame" (see the module doc).
    """

    frame: int
    timestamp: float
    targets: tuple[TargetState, ...] = ()
    lighting: Mapping[str, str] = field(default_factory=dict)
    background_update: str = "idle"
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    events: tuple[dict, ...] = ()

    def target(self, target_id: int) -> TargetState | None:
        for t in self.targets:
            if t.id == target_id:
                return t
        return None

    def to_dict(self, fields=None) -> dict:
        """JSON-ready dict; ``fields`` selects the target fields."""
        return {"frame": self.frame, "timestamp": self.timestamp,
                "targets": [t.to_dict(fields) for t in self.targets],
                "lighting": dict(self.lighting), "background_update": self.background_update,
                "timings_ms": dict(self.timings_ms), "events": [dict(e) for e in self.events]}


@runtime_checkable
class Engine(Protocol):
    """What the live service drives (the tracker, or a replay).

    ``step`` runs in the server's engine thread; ``latest_images`` and ``get_params`` may be called
    from another thread and must return objects that are not modified afterwards. ``set_param`` is
    called between two ``step`` calls. Optional methods: ``reset()`` (rewind the source; called on
    ``start`` after ``stop``) and ``close()``.
    """

    cameras: tuple[str, ...]
    fps: float  # frame rate of the source (frames/s); the server plays the source at this rate, 0 = unpaced

    def step(self) -> Snapshot | None:
        """Process the next frame; None when the source has ended."""

    def latest_images(self) -> dict[str, np.ndarray]:
        """Image key ("cam0", "cam0:foreground") -> (H, W, 3) BGR uint8 image of the last frame."""

    def get_params(self) -> dict:
        """The online parameters (:data:`ONLINE_PARAMS`) as "section.key" -> value."""

    def set_param(self, key: str, value) -> None:
        """Change one online parameter; raises ConfigError naming the key and what is allowed."""


class OnlineParams:
    """The online parameters of a configuration: reads them and validates changes.

    ``set`` checks the key against :data:`ONLINE_PARAMS` and the value through
    :func:`mhtrack.config.with_value`, raising :class:`~mhtrack.config.ConfigError`.
    """

    def __init__(self, cfg: _config.Config):
        self.config = cfg

    def get(self) -> dict:
        data = _config.to_dict(self.config)
        out = {}
        for key in ONLINE_PARAMS:
            section, name = key.split(".", 1)
            out[key] = data[section][name]
        return out

    def set(self, key: str, value) -> _config.Config:
        if key not in ONLINE_PARAMS:
            raise _config.ConfigError([f"{key}: not a parameter that may change online; "
                                       f"online: {', '.join(ONLINE_PARAMS)}"])
        self.config = _config.with_value(self.config, key, value)
        return self.config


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


# replay ---------------------------------------------------------------------------------------

_REQUIRED_COLUMNS = ("frame", "id", "x", "y", "z", "vx", "vy", "vz")
_VIDEO_SUFFIXES = (".mkv", ".avi", ".mp4", ".mov")


def _read_tracks(path: Path) -> dict[int, list[dict]]:
    rows: dict[int, list[dict]] = collections.defaultdict(list)
    try:
        f = path.open(newline="")
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror})") from None
    with f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        missing = [c for c in _REQUIRED_COLUMNS if c not in header]
        if missing:
            raise SourceError(f"{path}: header must start with {','.join(_REQUIRED_COLUMNS)}; "
                              f"missing {', '.join(missing)}")
        for line, row in enumerate(reader, start=2):
            try:
                frame, tid = int(row["frame"]), int(row["id"])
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
            rows[frame].append(values)
    return rows


def _read_events(path: Path) -> dict[int, list[dict]]:
    events: dict[int, list[dict]] = collections.defaultdict(list)
    if not path.exists():
        return events
    try:
        text_lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    for line, text in enumerate(text_lines, start=1):
        if not text.strip():
            continue
        try:
            event = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SourceError(f"{path}:{line}: not JSON ({exc.msg})") from None
        if not isinstance(event, dict) or not isinstance(event.get("frame"), int) or "type" not in event:
            raise SourceError(f"{path}:{line}: an event needs an integer 'frame' and a 'type'")
        events[event["frame"]].append(event)
    return events


def _source_fps(run_dir: Path, input_dir: Path | None) -> float | None:
    meta = run_dir / "run.json"
    if meta.exists():
        try:
            fps = json.loads(meta.read_text()).get("fps")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            raise SourceError(f"{meta}: not a readable JSON object") from None
        if fps is not None:
            if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and 0 < fps < math.inf):
                raise SourceError(f"{meta}: fps must be a positive number, got {fps!r}")
            return float(fps)
    if input_dir is not None:
        for scenario in sorted(input_dir.glob("*.toml")):
            try:
                fps = tomllib.loads(scenario.read_text()).get("scenario", {}).get("fps")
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
    targets included). Trajectories are rebuilt from the recorded positions; with ``input_dir`` (a
    simulator output folder: ``<camera>/%06d.png`` or ``<camera>.mkv`` plus ``calibration/``) the
    camera images are shown and each target's box is projected into every camera (``regions``);
    ``views`` are then the cameras the box projects into. The frame rate is ``fps`` if given, else
    ``RUN/run.json``'s, else the scenario's in ``input_dir``, else 25.

    Args:
        run_dir: the recording folder.
        input_dir: optional simulator output folder the recording was made from.
        config: configuration (box size, camera names, fixed weights for recordings without
            weights, the online parameters).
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
        frames = set(self._rows) | set(self._events)
        if not frames:
            raise SourceError(f"{tracks}: the recording holds no frame")
        self.first_frame, self.last_frame = min(frames), max(frames)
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
        self._next = self.first_frame
        self._frame = None
        self._history: dict[int, collections.deque] = {}
        self._lighting: dict[str, str] = {}
        self._background = "idle"
        for cap in self._videos.values():
            cap.release()
        self._videos = {}

    def step(self) -> Snapshot | None:
        if self._next > self.last_frame:
            if not self.loop:
                return None
            self.reset()
        frame = self._next
        self._next += 1
        cfg = self._params.config
        events = [e for e in self._events.get(frame, ()) if e.get("type") not in SERVER_EVENT_TYPES]
        for e in events:
            if e.get("type") == "lighting_change" and "camera" in e and "to" in e:
                self._lighting[str(e["camera"])] = str(e["to"])
            elif e.get("type") == "background_update" and e.get("state") in BACKGROUND_STATES:
                self._background = e["state"]
        targets = []
        present = set()
        for row in self._rows.get(frame, ()):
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
                        timings_ms={}, events=tuple(events))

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
        self._params.set(key, value)

    def close(self) -> None:
        for cap in self._videos.values():
            cap.release()
        self._videos = {}


__all__ = ["TargetState", "Snapshot", "Engine", "OnlineParams", "ReplayEngine", "SourceError", "project_box",
           "TARGET_FIELDS", "TARGET_STATES", "ONLINE_PARAMS", "STAGES", "STAGE_SEPARATOR",
           "SERVER_EVENT_TYPES"]
