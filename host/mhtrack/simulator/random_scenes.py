"""Random scenarios: rooms, rigs, people and light drawn from ranges (``mhtrack simulate --random``).

Each scene is written as an ordinary scenario file that :func:`~mhtrack.simulator.scenario.load_scenario`
validates and ``mhtrack simulate`` renders. What a scene is made of:

* a room of 3 x 3 to 12 x 10 m, its tracking area 0.4-0.8 m inside the walls;
* 2-8 cameras at 2.2-4.5 m on the walls, in the corners or on the ceiling, 60-100 degrees of
  field of view, 640 x 400 to 1280 x 720 pixels; a rig is kept only if it sees most of the
  tracking area from two cameras at least (:func:`mhtrack.rig.coverage`), else it is drawn again, with more
  cameras if need be;
* 1-15 people (at most one per ``FLOOR_PER_PERSON_M2`` of tracking area), present in the first
  frame or entering from a wall, walking between random points at 0.5-1.4 m/s, standing for up to
  20 s, some side by side in pairs, some dressed alike; nobody comes closer to another than
  ``MIN_SEPARATION_M`` (bodies do not pass through each other);
* lights on a ceiling grid at a level from dim (0.3) to saturated (1.5) times the lab's, with a
  drop, a ramp or flicker in some scenes; camera noise and optical blur of varying level.

The draw is a pure function of the seed, so a suite is reproducible from its arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhtrack.camera import Camera
from mhtrack.rig import coverage
from mhtrack.simulator.scenario import loads_scenario

MIN_SEPARATION_M = 0.5      # closest centre distance of two people (shoulder to shoulder)
FLOOR_PER_PERSON_M2 = 2.5   # the densest crowd drawn
LAB_LIGHT = 0.35            # the thesis lab's light intensity, the unit of a scene's light level
RESOLUTIONS = ((640, 400), (752, 480), (800, 600), (960, 540), (1024, 576), (1280, 720))
CLOTHES = ((200, 40, 40), (40, 90, 200), (230, 200, 40), (40, 160, 60), (30, 30, 30), (240, 240, 240),
           (120, 120, 120), (110, 70, 40), (150, 40, 150), (240, 130, 40), (40, 40, 140), (90, 60, 40),
           (60, 150, 170), (200, 170, 140), (160, 20, 60), (20, 60, 30))
SKIN = ((200, 160, 130), (170, 120, 90), (120, 80, 60), (230, 190, 160), (90, 60, 45))
HAIR = ((60, 40, 30), (30, 25, 20), (150, 110, 60), (200, 190, 170), (100, 40, 20))


@dataclass(frozen=True)
class Mix:
    """The ranges scenes are drawn from (lo, hi, inclusive) and the shares of their features."""

    room_m: tuple[tuple[float, float], tuple[float, float]] = ((3.0, 12.0), (3.0, 10.0))
    cameras: tuple[int, int] = (2, 8)
    people: tuple[int, int] = (1, 15)
    frames: tuple[int, int] = (250, 500)
    resolutions: tuple[tuple[int, int], ...] = RESOLUTIONS
    fps: float = 25.0
    present_share: float = 0.35     # share of people in the room in the first frame
    pair_share: float = 0.2         # share of people who walk beside another
    lookalike_share: float = 0.2    # share of people dressed like another
    stop_share: float = 0.3         # share of waypoints where a person stands
    light_level: tuple[float, float] = (0.3, 1.5)
    light_event_share: float = 0.35  # share of scenes with a drop, a ramp or flicker
    min_coverage: float = 0.85      # share of the tracking area seen by >= 2 cameras

    @classmethod
    def suite(cls) -> "Mix":
        """The mix of the fixed suites (``configs/suites``): the full ranges, less the largest images
        and rigs and the longest scenes, so that a 30-scene suite runs in an hour on 2 cores."""
        return cls(cameras=(2, 6), people=(1, 12), frames=(200, 300), resolutions=RESOLUTIONS[:3])

    def __post_init__(self):
        problems = []
        for name in ("cameras", "people", "frames", "light_level"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                problems.append(f"{name}: needs lo <= hi, got {lo}-{hi}")
        if self.cameras[0] < 1 or self.people[0] < 0 or self.frames[0] < 2:
            problems.append("cameras >= 1, people >= 0 and frames >= 2 are needed")
        if problems:
            raise ValueError("; ".join(problems))


def _camera_spec(rng, kind: str, size, area, height_m: float) -> tuple[tuple, tuple]:
    """Position and look-at point of a camera of ``kind`` (wall, corner, ceiling)."""
    sx, sy, _ = size
    x0, y0, x1, y1 = area
    inset = 0.1
    if kind == "ceiling":
        pos = (rng.uniform(x0, x1), rng.uniform(y0, y1), height_m)
        # Straight down or a little tilted: the offset keeps look_at apart from position.
        ang, off = rng.uniform(0, 2 * math.pi), rng.uniform(0.05, 1.5)
        look = (pos[0] + off * math.cos(ang), pos[1] + off * math.sin(ang), 0.0)
        return pos, look
    if kind == "corner":
        pos = (inset if rng.random() < 0.5 else sx - inset, inset if rng.random() < 0.5 else sy - inset, height_m)
    else:
        wall = int(rng.integers(4))
        t = rng.uniform(0.15, 0.85)
        pos = ((t * sx, inset), (sx - inset, t * sy), (t * sx, sy - inset), (inset, t * sy))[wall] + (height_m,)
    # Aim into the tracking area, around its centre.
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    look = (cx + rng.uniform(-0.3, 0.3) * (x1 - x0), cy + rng.uniform(-0.3, 0.3) * (y1 - y0), rng.uniform(0.0, 1.0))
    return pos, look


def _draw_rig(rng, mix: Mix, size, area):
    """Cameras (list of dicts) that cover ``mix.min_coverage`` of the area with two views; more
    cameras are added (up to mix.cameras[1]) where the drawn number cannot."""
    n = int(rng.integers(mix.cameras[0], mix.cameras[1] + 1))
    top = min(4.5, size[2] - 0.1)
    while True:
        for _ in range(25):
            specs = []
            for m in range(n):
                kind = rng.choice(("wall", "corner", "ceiling"), p=(0.45, 0.35, 0.2))
                height = rng.uniform(2.2, top)
                pos, look = _camera_spec(rng, kind, size, area, height)
                res = mix.resolutions[int(rng.integers(len(mix.resolutions)))]
                specs.append(dict(name=f"cam{m}", resolution=res, position=pos, look_at=look,
                                  hfov_deg=float(rng.uniform(60.0, 100.0)), gain=float(rng.uniform(0.85, 1.2)),
                                  kind=str(kind)))
            cams = [Camera.look_at(s["name"], s["position"], s["look_at"], s["resolution"], s["hfov_deg"])
                    for s in specs]
            if np.mean(coverage(cams, area) >= min(2, n)) >= mix.min_coverage:
                return specs
        if n >= mix.cameras[1]:
            return specs  # the best we can do: the scene says how much it covers
        n += 1


def _separated(path: np.ndarray, others: list[np.ndarray], partner: int | None) -> bool:
    """Whether per-frame positions ``path`` (F, 2; NaN while absent) keep MIN_SEPARATION_M from every
    other path (the partner walking beside is drawn at a fixed distance and is exempt)."""
    for k, other in enumerate(others):
        if k == partner:
            continue
        d = np.linalg.norm(path - other, axis=1)
        if np.nanmin(d, initial=np.inf) < MIN_SEPARATION_M:
            return False
    return True


def _sample_positions(keys: list[tuple[float, float, float]], frames: int) -> np.ndarray:
    """(frames, 2) positions of a path's keys, NaN outside them."""
    k = np.asarray(keys, np.float64)
    f = np.arange(frames, dtype=np.float64)
    out = np.stack([np.interp(f, k[:, 0], k[:, 1]), np.interp(f, k[:, 0], k[:, 2])], axis=1)
    out[(f < k[0, 0]) | (f > k[-1, 0])] = np.nan
    return out


def _entry_point(rng, size) -> tuple[float, float]:
    """A point just inside a wall, away from the furniture along the far wall (y = sy)."""
    sx, sy, _ = size
    wall = int(rng.integers(3))  # the far wall holds the table and the robot cell
    return ((rng.uniform(0.3, sx - 0.3), 0.15), (sx - 0.15, rng.uniform(0.3, sy - 1.0)),
            (0.15, rng.uniform(0.3, sy - 1.0)))[wall]


def _walk(rng, mix: Mix, size, area, frames: int) -> list[tuple[float, float, float]]:
    """Path keys [frame, x, y] of one person: present at the start or entering from a wall, walking
    between random points of the tracking area, standing at some, leaving through a wall or not."""
    x0, y0, x1, y1 = area
    fps = mix.fps
    inner = (x0 + 0.2, y0 + 0.2, max(x0 + 0.2, x1 - 0.2), max(y0 + 0.2, min(y1, size[1] - 0.9) - 0.2))

    def waypoint():
        return rng.uniform(inner[0], inner[2]), rng.uniform(inner[1], inner[3])

    if rng.random() < mix.present_share:
        frame, (x, y) = 0.0, waypoint()
    else:
        frame, (x, y) = float(rng.integers(0, max(1, int(0.6 * frames)))), _entry_point(rng, size)
    keys = [(frame, x, y)]
    speed = rng.uniform(0.5, 1.4)
    leaves = rng.random() < 0.4
    # An entering person stands only once inside; one present at the start may stand from frame 0.
    stands = frame == 0
    while keys[-1][0] < frames - 1:
        if stands and rng.random() < mix.stop_share:
            keys.append((keys[-1][0] + rng.uniform(1.0, 20.0) * fps, x, y))
        nx, ny = waypoint()
        dist = math.hypot(nx - x, ny - y)
        keys.append((keys[-1][0] + max(1.0, dist / speed * fps), nx, ny))
        x, y, stands = nx, ny, True
    if leaves and len(keys) > 2:
        # Drop the keys past the end and walk out through the nearest wall instead.
        while len(keys) > 2 and keys[-1][0] > frames - 1:
            keys.pop()
        ex, ey = _entry_point(rng, size)
        lx, ly = keys[-1][1], keys[-1][2]
        keys.append((keys[-1][0] + max(1.0, math.hypot(ex - lx, ey - ly) / speed * fps), ex, ey))
    return [(float(round(f)), float(round(px, 3)), float(round(py, 3))) for f, px, py in _strictly_increasing(keys)]


def _strictly_increasing(keys):
    out = []
    for f, x, y in keys:
        f = round(f)
        if out and f <= out[-1][0]:
            f = out[-1][0] + 1
        out.append((f, x, y))
    return out


def _beside(keys, offset) -> list[tuple[float, float, float]]:
    """The keys of a person walking beside another at a fixed floor offset (m)."""
    return [(f, round(x + offset[0], 3), round(y + offset[1], 3)) for f, x, y in keys]


def _in_room(keys, size) -> bool:
    return all(0.05 <= x <= size[0] - 0.05 and 0.05 <= y <= size[1] - 0.05 for _, x, y in keys)


def _draw_people(rng, mix: Mix, size, area, frames: int) -> list[dict]:
    x0, y0, x1, y1 = area
    cap = max(1, int((x1 - x0) * (y1 - y0) / FLOOR_PER_PERSON_M2))
    n = min(cap, int(rng.integers(mix.people[0], mix.people[1] + 1)))
    people, paths = [], []
    for i in range(n):
        partner = None
        for _ in range(40):
            if people and rng.random() < mix.pair_share:
                partner = int(rng.integers(len(people)))
                ang = rng.uniform(0, 2 * math.pi)
                d = rng.uniform(0.55, 0.75)
                keys = _beside(people[partner]["path"], (d * math.cos(ang), d * math.sin(ang)))
                if not _in_room(keys, size):
                    partner = None
                    continue
            else:
                partner, keys = None, _walk(rng, mix, size, area, frames)
            pos = _sample_positions(keys, frames)
            if _separated(pos, paths, partner):
                break
        else:
            continue  # no room for this person
        if people and rng.random() < mix.lookalike_share:
            model = people[int(rng.integers(len(people)))]
            shirt, trousers = model["shirt"], model["trousers"]
        else:
            shirt, trousers = (CLOTHES[int(k)] for k in rng.choice(len(CLOTHES), 2, replace=False))
        people.append(dict(id=i + 1, shirt=shirt, trousers=trousers, skin=SKIN[int(rng.integers(len(SKIN)))],
                           hair=HAIR[int(rng.integers(len(HAIR)))], height=round(float(rng.uniform(1.55, 1.95)), 2),
                           path=keys, beside=None if partner is None else people[partner]["id"]))
        paths.append(pos)
    return people


def _light_schedule(rng, mix: Mix, frames: int) -> tuple[list[list[float]], str]:
    """Keys [frame, level] shared by all lights (in units of the lab's light) and a word for them."""
    # Log-uniform: as many scenes between 0.3 and 0.67 as between 0.67 and 1.5.
    level = float(np.exp(rng.uniform(*np.log(mix.light_level))))
    if rng.random() >= mix.light_event_share:
        return [[0, level]], "steady"
    kind = rng.choice(("drop", "ramp", "flicker"))
    at = int(rng.integers(frames // 4, max(frames // 4 + 1, 3 * frames // 4)))
    if kind == "drop":
        return [[0, level], [at, level], [at + 1, level * rng.uniform(0.1, 0.5)]], "drop"
    if kind == "ramp":
        end = min(frames - 1, at + int(rng.uniform(2, 8) * mix.fps))
        return [[0, level], [at, level], [max(end, at + 1), level * rng.uniform(0.35, 1.6)]], "ramp"
    keys, f = [[0, level]], at
    for _ in range(int(rng.integers(2, 6))):
        if f + 4 >= frames:
            break
        dip = int(rng.integers(1, 4))
        keys += [[f, level], [f + 1, level * rng.uniform(0.2, 0.7)], [f + dip + 1, level]]
        f += dip + 2 + int(rng.integers(5, 40))
    return keys, "flicker"


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.1f}"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def random_scenario_text(seed: int, index: int, mix: Mix = Mix()) -> str:
    """The TOML text of scene ``index`` of the suite drawn with ``seed``."""
    rng = np.random.default_rng([seed, index])
    (xlo, xhi), (ylo, yhi) = mix.room_m
    sx, sy = round(float(rng.uniform(xlo, xhi)), 2), round(float(rng.uniform(ylo, yhi)), 2)
    sz = round(float(rng.uniform(2.7, 5.0)), 2)
    size = (sx, sy, sz)
    m = round(float(rng.uniform(0.4, 0.8)), 2)
    area = (m, m, round(sx - m, 2), round(sy - m, 2))
    frames = int(rng.integers(mix.frames[0], mix.frames[1] + 1))
    cams = _draw_rig(rng, mix, size, area)
    people = _draw_people(rng, mix, size, area, frames)
    schedule, light_kind = _light_schedule(rng, mix, frames)
    # Taller rooms need stronger lights for the same floor brightness (irradiance falls with distance).
    fall = (1 + (sz / 2.5) ** 2) / (1 + (3.0 / 2.5) ** 2)
    nlx, nly = max(1, math.ceil(sx / 3.0)), max(1, math.ceil(sy / 3.0))
    calibrated = [Camera.look_at(c["name"], c["position"], c["look_at"], c["resolution"], c["hfov_deg"]) for c in cams]
    seen2 = float(np.mean(coverage(calibrated, area) >= 2))
    name = f"random_{seed}_{index:03d}"
    tags = [f"{len(cams)} cameras ({', '.join(sorted({c['kind'] for c in cams}))})", f"{len(people)} people",
            f"{sum(p['path'][0][0] == 0 for p in people)} present at start",
            f"{sum(p['beside'] is not None for p in people)} beside another",
            f"light {schedule[0][1]:.2f} {light_kind}", f"{seen2:.0%} of the area seen twice"]
    lines = [f"# Random scene {index} of seed {seed} (mhtrack simulate --random): {sx} x {sy} x {sz} m room;",
             "# " + "; ".join(tags) + ".",
             "[scenario]", f'name = "{name}"', f"frames = {frames}", f"fps = {_fmt(mix.fps)}",
             f"seed = {int(rng.integers(1, 2**31))}",
             f"noise_gain = {_fmt(round(float(rng.uniform(0.5, 2.0)), 2))}",
             f"blur_sigma_px = {_fmt(round(float(rng.uniform(0.3, 1.2)), 2) if rng.random() < 0.4 else 0.0)}", "",
             "[room]", f"size = {_fmt(size)}", f"tracking_area = {_fmt(area)}",
             f"ambient = {_fmt(round(float(rng.uniform(0.05, 0.12)) * schedule[0][1], 3))}", ""]
    for c in cams:
        lines += ["[[camera]]", f'name = "{c["name"]}"', f"resolution = {_fmt(list(c['resolution']))}",
                  f"position = {_fmt([round(v, 3) for v in c['position']])}",
                  f"look_at = {_fmt([round(v, 3) for v in c['look_at']])}",
                  f"hfov_deg = {_fmt(round(c['hfov_deg'], 1))}", f"gain = {_fmt(round(c['gain'], 3))}", ""]
    light_keys = [[int(f), round(LAB_LIGHT * fall * v, 4)] for f, v in schedule]
    for i in range(nlx):
        for j in range(nly):
            lines += ["[[light]]", f"position = {_fmt([round((i + 0.5) * sx / nlx, 3), round((j + 0.5) * sy / nly, 3), round(sz - 0.05, 3)])}",
                      f"schedule = {_fmt(light_keys)}", ""]
    for p in people:
        lines += ["[[target]]", f"id = {p['id']}", f"shirt = {_fmt(list(p['shirt']))}",
                  f"trousers = {_fmt(list(p['trousers']))}", f"skin = {_fmt(list(p['skin']))}",
                  f"hair = {_fmt(list(p['hair']))}", f"height = {_fmt(p['height'])}",
                  "path = " + _fmt([[int(f), x, y] for f, x, y in p["path"]]), ""]
    return "\n".join(lines)


def write_random_suite(out: str | Path, count: int, seed: int, mix: Mix = Mix(),
                       overwrite: bool = False) -> list[Path]:
    """Write ``count`` random scenario files ``out/random_<seed>_<i>.toml``; returns their paths.
    Each is validated (:func:`loads_scenario`) before it is written."""
    out = Path(out)
    if count < 1:
        raise ValueError(f"--random needs at least 1 scene, got {count}")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(count):
        path = out / f"random_{seed}_{i:03d}.toml"
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: exists; pass --overwrite to replace it")
        text = random_scenario_text(seed, i, mix)
        loads_scenario(text, str(path))
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths

