"""What the tracker publishes each frame, and the engine protocol the live service drives.

The tracker (``TrackerEngine``), the replay of a recording (:class:`mhtrack.replay.ReplayEngine`), the TCP server,
the dashboard and the :class:`~mhtrack.recorder.Recorder` all speak in :class:`Snapshot` objects.
Units: metres, seconds, metres per second; the world frame is the cameras' (z up, floor at z = 0);
a target's ``position`` is the centre of its box's footprint on the floor.

Event dicts (``Snapshot.events``) always carry ``type`` and ``frame``; the types in use:

- ``target_registered`` / ``target_exited`` / ``target_lost`` with ``id``; ``target_merged`` with
  ``id`` and ``into`` (two targets on one person: ``id`` is dropped); ``ghost_removed`` with
  ``position`` (and ``id`` where a target is dropped as one);
- ``lighting_change`` with ``camera``, ``from`` and ``to`` (lighting class names): the replay reads
  these back to show each camera's lighting class;
- ``background_update`` with ``state`` (``"updating"`` or ``"idle"``);
- ``zone_enter`` / ``zone_leave`` / ``intrusion`` / ``intrusion_cleared`` with ``zone`` and ``id``
  (raised by the server's zone monitor, :mod:`mhtrack.server.zones`);
- ``state`` with ``state`` (running / standby / stopped) and ``source_ended`` (raised by the server);
  ``tracker_reset`` with ``reason`` (raised by the server where a frame failed and the engine
  recovered: the targets are dropped, the source goes on with the next frame);
- ``deadline_missed`` with ``deadline_ms`` (no frame set processed within [server] deadline_ms)
  and ``frames_resumed`` with ``stalled_ms`` (the first frame set after it), raised by the server.

Times of day (``capture_time``, ``publish_time``, ``valid_until``) are Unix times in seconds, of
the server's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Protocol, runtime_checkable

import numpy as np

from mhtrack import config as _config
from mhtrack.health import Health

TARGET_STATES = ("tracking", "coasting", "lost")
BACKGROUND_STATES = ("idle", "updating")
TARGET_FIELDS = ("id", "position", "velocity", "state", "views", "weights", "trajectory", "regions")
# Image keys of ``Engine.latest_images``: "<camera>" is the camera image, "<camera>:<stage>" a
# processing stage of it (for example "cam0:foreground").
STAGE_SEPARATOR = ":"
STAGES = ("foreground", "hs_bins", "flow")
# Events the server's zone monitor and state machine raise itself; a replay does not repeat the
# recorded ones, so that they are raised once, from the zones and state of the replaying server.
SERVER_EVENT_TYPES = ("zone_enter", "zone_leave", "intrusion", "intrusion_cleared", "state", "source_ended",
                      "deadline_missed", "frames_resumed")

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
# Online parameters whose range while the tracker runs is narrower than a config file's (the file's
# serves offline runs too), as (lowest, highest): the filters' cost grows with the particle budget,
# and this one keeps their update within a frame period at 25 fps (docs/protocol.md, set_param).
ONLINE_RANGES = {"tracker.particle_budget": (1, 10_000)}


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
        capture_time: when the frame set was captured, Unix time (s): a time the source gives, else
            the live service sets the time the engine began to read it.
        publish_time: when the live service published the snapshot, Unix time (s).
        valid_until: until when its positions may be used, Unix time (s): ``capture_time`` plus
            [server] lifespan_ms (set by the live service).
        health: whether the positions can be trusted (:class:`mhtrack.health.Health`); the engine
            gives its part, the live service the rest.
    """

    frame: int
    timestamp: float
    targets: tuple[TargetState, ...] = ()
    lighting: Mapping[str, str] = field(default_factory=dict)
    background_update: str = "idle"
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    events: tuple[dict, ...] = ()
    capture_time: float | None = None
    publish_time: float | None = None
    valid_until: float | None = None
    health: Health = field(default_factory=Health)

    @property
    def latency_ms(self) -> float | None:
        """Milliseconds from capture to publication (None until both are known)."""
        if self.capture_time is None or self.publish_time is None:
            return None
        return 1e3 * (self.publish_time - self.capture_time)

    def freshness(self) -> dict:
        """The frame, time and freshness fields every interface carries (docs/protocol.md)."""
        latency = self.latency_ms
        return {"frame": self.frame, "timestamp": self.timestamp, "capture_time": self.capture_time,
                "publish_time": self.publish_time, "latency_ms": None if latency is None else round(latency, 3),
                "valid_until": self.valid_until, "health": self.health.to_dict()}

    def target(self, target_id: int) -> TargetState | None:
        for t in self.targets:
            if t.id == target_id:
                return t
        return None

    def to_dict(self, fields=None) -> dict:
        """JSON-ready dict; ``fields`` selects the target fields."""
        return {**self.freshness(), "targets": [t.to_dict(fields) for t in self.targets],
                "lighting": dict(self.lighting), "background_update": self.background_update,
                "timings_ms": dict(self.timings_ms), "events": [dict(e) for e in self.events]}


@runtime_checkable
class Engine(Protocol):
    """What the live service drives (the tracker, or a replay).

    ``step`` runs in the server's engine thread; ``latest_images`` and ``get_params`` may be called
    from another thread and must return objects that are not modified afterwards. ``set_param`` is
    called between two ``step`` calls. Optional methods: ``reset()`` (rewind the source; called on
    ``start`` after ``stop``), ``recover()`` (after a ``step`` that raised: start the tracking afresh
    from the next frame, the source's position kept) and ``close()``.
    """

    cameras: tuple[str, ...]
    fps: float  # frame rate of the source (frames/s); the server plays the source at this rate, 0 = unpaced

    def step(self) -> Snapshot | None:
        """Process the next frame; None when the source has ended. The snapshot's ``capture_time``
        (where the source gives one) and ``health`` are what the engine knows; the server sets the
        rest of the freshness fields."""

    def latest_images(self) -> dict[str, np.ndarray]:
        """Image key ("cam0", "cam0:foreground") -> (H, W, 3) BGR uint8 image of the last frame."""

    def get_params(self) -> dict:
        """The online parameters (:data:`ONLINE_PARAMS`) as "section.key" -> value."""

    def set_param(self, key: str, value) -> None:
        """Change one online parameter; raises ConfigError naming the key and what is allowed."""


class OnlineParams:
    """The online parameters of a configuration: reads them and validates changes.

    ``validated`` checks the key against :data:`ONLINE_PARAMS`, the value through
    :func:`mhtrack.config.with_value` and against :data:`ONLINE_RANGES`, raising
    :class:`~mhtrack.config.ConfigError`, and returns the changed configuration without keeping
    it (an engine applies it first, and may still refuse it); ``set`` also keeps it.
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

    def validated(self, key: str, value) -> _config.Config:
        if key not in ONLINE_PARAMS:
            raise _config.ConfigError([f"{key}: not a parameter that may change online; "
                                       f"online: {', '.join(ONLINE_PARAMS)}"])
        cfg = _config.with_value(self.config, key, value)
        if key in ONLINE_RANGES:
            lo, hi = ONLINE_RANGES[key]
            if not lo <= value <= hi:
                raise _config.ConfigError([f"{key}: must be in [{lo}, {hi}] while the tracker runs (more needs "
                                           f"a restart with it in the config file), got {value}"])
        return cfg

    def set(self, key: str, value) -> _config.Config:
        self.config = self.validated(key, value)
        return self.config


__all__ = ["TargetState", "Snapshot", "Engine", "OnlineParams", "SourceError", "TARGET_FIELDS", "TARGET_STATES",
           "ONLINE_PARAMS", "ONLINE_RANGES", "STAGES", "STAGE_SEPARATOR", "SERVER_EVENT_TYPES"]
