"""The simulator's scenario format (TOML), validated into frozen objects.

A scenario names the room, the cameras, the lights with their intensity schedules and the targets
(people) with their key-framed paths. Every key is declared once here with ``opt(...)`` (type,
range, description), as in :mod:`mhtrack.config`; unknown keys, wrong types, out-of-range values
and missing required keys raise :class:`ScenarioError`, one line per problem, naming the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhtrack.camera import Camera
from mhtrack.config import ConfigError, _build, _toml_value, opt, read_toml

MAX_TARGETS = 250  # target labels are stored in an 8-bit render target, 0 = no target


class ScenarioError(ConfigError):
    """An invalid scenario; ``problems`` holds one message per invalid key."""

    def __init__(self, problems: list[str], source: str = "scenario"):
        super().__init__(problems, source)


@dataclass(frozen=True)
class ScenarioSection:
    name: str = opt("scenario", "name of the scenario")
    frames: int = opt(600, "number of frames", lo=1)
    fps: float = opt(25.0, "frames per second", lo=0.0, lo_open=True)
    seed: int = opt(0, "seed of all randomness (camera noise, floor texture)", lo=0)
    noise_gain: float = opt(1.0, "Poisson noise level: 0 = no noise, 1 = the default level", lo=0.0)
    blur_sigma_px: float = opt(0.0, "Gaussian optical blur before the noise, sigma in pixels; 0 = off",
                               lo=0.0, hi=3.0)


@dataclass(frozen=True)
class RoomSection:
    size: tuple[float, ...] = opt((6.0, 6.0, 3.0), "floor from (0,0) to (x,y) and ceiling height (m)",
                                  length=3, lo=0.5, hi=100.0)
    tracking_area: tuple[float, ...] = opt((0.5, 0.5, 5.5, 5.5), "xmin, ymin, xmax, ymax (m)", length=4)
    ambient: float = opt(0.12, "ambient illumination, in units of the white point", lo=0.0)
    furniture: bool = opt(True, "place the table and the robot cell")
    shadows: bool = opt(True, "soft shadows of the figures on the floor")


@dataclass(frozen=True)
class CameraSpec:
    name: str = opt("", "camera name (calibration file stem and image folder)")
    resolution: tuple[int, ...] = opt((752, 480), "width, height in pixels", length=2, lo=8, hi=8192)
    position: tuple[float, ...] = opt((0.0, 0.0, 0.0), "camera centre (m)", length=3)
    look_at: tuple[float, ...] = opt((0.0, 0.0, 0.0), "point on the optical axis (m)", length=3)
    hfov_deg: float = opt(80.0, "horizontal field of view (degrees)", lo=1.0, hi=170.0)
    gain: float = opt(1.0, "camera gain: multiplies the exposure (and the shot noise with it)",
                      lo=0.0, lo_open=True)

    def camera(self) -> Camera:
        """The calibrated camera model of this spec (:meth:`Camera.look_at`)."""
        return Camera.look_at(self.name, self.position, self.look_at, self.resolution, self.hfov_deg)


@dataclass(frozen=True)
class LightSpec:
    position: tuple[float, ...] = opt((0.0, 0.0, 0.0), "light position (m)", length=3)
    schedule: tuple[tuple[float, float], ...] = opt(((0, 1.0),), "[frame, intensity] keys, linear "
                                                    "between keys, constant outside them")

    def intensity(self, frame: float) -> float:
        """Scheduled intensity at ``frame``."""
        keys = np.asarray(self.schedule, dtype=np.float64)
        return float(np.interp(frame, keys[:, 0], keys[:, 1]))


@dataclass(frozen=True)
class TargetSpec:
    id: int = opt(1, "target id written to gt.csv", lo=0)
    shirt: tuple[int, ...] = opt((200, 40, 40), "shirt colour RGB 0-255", length=3, lo=0, hi=255)
    trousers: tuple[int, ...] = opt((40, 40, 140), "trousers colour RGB 0-255", length=3, lo=0, hi=255)
    skin: tuple[int, ...] = opt((200, 160, 130), "skin colour RGB 0-255", length=3, lo=0, hi=255)
    hair: tuple[int, ...] = opt((60, 40, 30), "hair colour RGB 0-255", length=3, lo=0, hi=255)
    height: float = opt(1.75, "body height (m)", lo=0.5, hi=2.5)
    path: tuple[tuple[float, float, float], ...] = opt((), "[frame, x, y] keys; linear between keys, "
                                                       "absent before the first and after the last")

    def position(self, frame: float) -> np.ndarray | None:
        """(2,) footprint centre (x, y) at ``frame`` in metres, or None while absent."""
        keys = np.asarray(self.path, dtype=np.float64)
        if frame < keys[0, 0] or frame > keys[-1, 0]:
            return None
        return np.array([np.interp(frame, keys[:, 0], keys[:, 1]), np.interp(frame, keys[:, 0], keys[:, 2])])


@dataclass(frozen=True)
class Scenario:
    scenario: ScenarioSection
    room: RoomSection
    cameras: tuple[CameraSpec, ...]
    lights: tuple[LightSpec, ...]
    targets: tuple[TargetSpec, ...]
    source_text: str = ""

    def calibrated_cameras(self) -> list[Camera]:
        return [c.camera() for c in self.cameras]


_TOP_LEVEL = {"scenario": ScenarioSection, "room": RoomSection, "camera": CameraSpec, "light": LightSpec,
              "target": TargetSpec}
_ARRAYS = ("camera", "light", "target")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _keys(value, where: str, columns: str, problems: list[str], increasing: bool = True):
    """A list of numeric rows ``[frame, ...]`` with strictly increasing frames, or None."""
    n = len(columns.split(","))
    if not isinstance(value, list) or not value:
        problems.append(f"{where}: expected a non-empty list of [{columns}], got {value!r}")
        return None
    rows = []
    for i, row in enumerate(value):
        if not (isinstance(row, list) and len(row) == n and all(_number(v) for v in row)):
            problems.append(f"{where}[{i}]: expected [{columns}] (numbers), got {row!r}")
            return None
        rows.append(tuple(float(v) for v in row))
    frames = [r[0] for r in rows]
    if any(f < 0 for f in frames):
        problems.append(f"{where}: frames must be >= 0, got {frames}")
        return None
    if increasing and any(b <= a for a, b in zip(frames, frames[1:])):
        problems.append(f"{where}: frames must be strictly increasing, got {frames}")
        return None
    return tuple(rows)


def _item(cls, table, where: str, required: tuple[str, ...], special: dict, problems: list[str]):
    if not isinstance(table, dict):
        problems.append(f"{where}: expected a table, got {type(table).__name__} {table!r}")
        return None
    for key in required:
        if key not in table:
            problems.append(f"{where}.{key}: required key is missing")
    plain = {k: v for k, v in table.items() if k not in special}
    n_before = len(problems)
    obj = _build(cls, plain, where, problems)
    extra = {}
    for key, parse in special.items():
        if key in table:
            parsed = parse(table[key], f"{where}.{key}", problems)
            if parsed is not None:
                extra[key] = parsed
    if len(problems) != n_before:
        return None
    return dataclasses.replace(obj, **extra)


def _cross_checks(sc: Scenario, problems: list[str]) -> None:
    sx, sy, sz = sc.room.size
    x0, y0, x1, y1 = sc.room.tracking_area
    if not (0 <= x0 < x1 <= sx and 0 <= y0 < y1 <= sy):
        problems.append(f"room.tracking_area: needs 0 <= xmin < xmax <= {sx} and 0 <= ymin < ymax <= {sy}, "
                        f"got {[x0, y0, x1, y1]}")
    names = set()
    for i, c in enumerate(sc.cameras):
        where = f"camera[{i}]"
        if not c.name or not c.name.replace("_", "").replace("-", "").isalnum():
            problems.append(f"{where}.name: must be a non-empty name of letters, digits, '_' or '-', "
                            f"got {c.name!r}")
        elif c.name in names:
            problems.append(f"{where}.name: duplicate camera name {c.name!r}")
        names.add(c.name)
        if np.linalg.norm(np.subtract(c.look_at, c.position)) < 1e-6:
            problems.append(f"{where}.look_at: must differ from position {list(c.position)}")
        if not all(0 < v < lim for v, lim in zip(c.position, (sx, sy, sz))):
            problems.append(f"{where}.position: {list(c.position)} lies outside the room "
                            f"(0, {sx}) x (0, {sy}) x (0, {sz}); the walls would hide everything")
    ids = set()
    for i, t in enumerate(sc.targets):
        where = f"target[{i}]"
        if t.id in ids:
            problems.append(f"{where}.id: duplicate target id {t.id}")
        ids.add(t.id)
        for k, (_, x, y) in enumerate(t.path):
            if not (0 <= x <= sx and 0 <= y <= sy):
                problems.append(f"{where}.path[{k}]: ({x}, {y}) lies outside the room floor [0, {sx}] x [0, {sy}]")
    for i, light in enumerate(sc.lights):
        if any(v < 0 for _, v in light.schedule):
            problems.append(f"light[{i}].schedule: intensities must be >= 0, got {[v for _, v in light.schedule]}")
    if len(sc.targets) > MAX_TARGETS:
        problems.append(f"target: at most {MAX_TARGETS} targets, got {len(sc.targets)}")


def from_dict(data: dict, source: str = "scenario", text: str = "") -> Scenario:
    """Validate a parsed scenario TOML document and build a :class:`Scenario`."""
    problems: list[str] = []
    for key in data:
        if key not in _TOP_LEVEL:
            problems.append(f"{key}: unknown section; allowed: {', '.join(_TOP_LEVEL)}")
    for key in _ARRAYS:
        if key in data and not (isinstance(data[key], list) and all(isinstance(t, dict) for t in data[key])):
            problems.append(f"{key}: must be an array of tables [[{key}]]")
    if problems:
        raise ScenarioError(problems, source)
    section = _item(ScenarioSection, data.get("scenario", {}), "scenario", (), {}, problems)
    room = _item(RoomSection, data.get("room", {}), "room", (), {}, problems)
    cams = [_item(CameraSpec, t, f"camera[{i}]", ("name", "position", "look_at"), {}, problems)
            for i, t in enumerate(data.get("camera", []))]
    lights = [_item(LightSpec, t, f"light[{i}]", ("position", "schedule"),
                    {"schedule": lambda v, w, p: _keys(v, w, "frame, intensity", p)}, problems)
              for i, t in enumerate(data.get("light", []))]
    targets = [_item(TargetSpec, t, f"target[{i}]", ("id", "path"),
                     {"path": lambda v, w, p: _keys(v, w, "frame, x, y", p)}, problems)
               for i, t in enumerate(data.get("target", []))]
    if not cams and not problems:
        problems.append("camera: a scenario needs at least one [[camera]]")
    if problems:
        raise ScenarioError(problems, source)
    sc = Scenario(section, room, tuple(cams), tuple(lights), tuple(targets), text)
    _cross_checks(sc, problems)
    if problems:
        raise ScenarioError(problems, source)
    return sc if text else dataclasses.replace(sc, source_text=scenario_toml(sc))


def scenario_toml(sc: Scenario) -> str:
    """TOML text of a scenario, every key spelled out, that :func:`loads_scenario` reads back into
    an equal scenario (the text ``mhtrack simulate`` writes beside a scenario built in code)."""
    lines = []
    for name, table in (("scenario", sc.scenario), ("room", sc.room)):
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in dataclasses.asdict(table).items()]
        lines.append("")
    for name, items in (("camera", sc.cameras), ("light", sc.lights), ("target", sc.targets)):
        for item in items:
            lines.append(f"[[{name}]]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in dataclasses.asdict(item).items()]
            lines.append("")
    return "\n".join(lines)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario TOML file."""
    data, text = read_toml(path, ScenarioError, "scenario")
    return from_dict(data, str(path), text)


def loads_scenario(text: str, source: str = "scenario") -> Scenario:
    """Validate scenario TOML text (tests and generators write scenarios as text)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"not valid TOML: {exc}"], source) from None
    return from_dict(data, source, text)
