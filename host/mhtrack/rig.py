"""The rig: the cameras and the floor they watch.

The tracker takes its tracking and detection areas from the input, never from a built-in room:

1. the configuration's ``[areas]``, where it sets them (an installation that tracks part of a room);
2. else the room of the input: ``scenario.toml`` beside a simulator output (its ``[room]
   tracking_area``);
3. else the floor the rig sees: the bounding box of the floor points that ``MIN_VIEWS_TO_LOCATE``
   cameras see whole.

Where no detection area is given, it is the tracking area less ``DETECTION_INSET_M`` on every side,
so that a person registered at the edge is not dropped again at once.

:func:`coverage` counts the cameras that see a person standing at each floor point; the tracker
asks for as many views as the rig has there (never fewer than ``MIN_VIEWS_TO_LOCATE``), and
:func:`coverage_warning` says at start where part of the tracking area has fewer, and
:func:`crossing_warning` where the cameras that see it all look from nearly one direction.
:func:`check_views` refuses a calibration under which a camera cannot be watching the tracking area.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mhtrack.camera import Camera
from mhtrack.snapshot import SourceError

MIN_VIEWS_TO_LOCATE = 2     # one view gives a ray, two a position on the floor
PERSON_TOP_M = 1.7          # a floor point counts as seen where a camera sees it and 1.7 m above it
MIN_PERSON_PX = 20          # ... and a person standing there is at least this tall in its image
DETECTION_INSET_M = 0.25
SEEN_FLOOR_LIMIT_M = 50.0   # the search for the seen floor stops this far from the cameras
SEEN_FLOOR_STEP_M = 0.1
# Larger tracking areas are refused: the 0.1 m grids of the coverage checks hold 10^7 cells at
# this size (a hall of 316 x 316 m), and beyond it soon more than memory
MAX_AREA_M2 = 1.0e5
# a calibration that squeezes the whole tracking area into less than this of its image (fx = 1e-9,
# a camera 1e30 m away) is no camera's that watches it
MIN_VIEW_PX2 = 1.0
VIEW_SAMPLES = 33  # points along each side of the area, and of the image, that check_views projects
# two views whose floor lines cross at less than this locate a person about three times worse
# along them than across (1 / sin 20°)
WEAK_CROSSING_DEG = 20.0


class RigError(SourceError):
    """The rig leaves nothing to track (no floor that two cameras see, an area nobody sees)."""


@dataclass(frozen=True)
class Areas:
    """Floor rectangles (xmin, ymin, xmax, ymax) in metres, and where the tracking area came from."""

    tracking: tuple[float, float, float, float]
    detection: tuple[float, float, float, float]
    origin: str


def coverage(cameras: list[Camera], area, step_m: float = 0.25) -> np.ndarray:
    """Cameras that see each floor point of ``area`` (xmin, ymin, xmax, ymax) whole: the point and
    the point ``PERSON_TOP_M`` above it inside the image and in front of the camera, and near
    enough that a person there spans ``MIN_PERSON_PX`` (its height over its distance, times the
    focal length; farther away a person is too small to track).

    Returns:
        (ny, nx) int32 camera counts over a grid of ``step_m`` spacing (cell centres).
    """
    gx, gy = _grid(area, step_m)
    return sum((_seen(cam, gx, gy) for cam in cameras), np.zeros(gx.shape, np.int32))


def _grid(area, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(ny, nx) x and y of the cell centres of a ``step_m`` grid over ``area``."""
    x0, y0, x1, y1 = area
    return np.meshgrid(np.arange(x0 + step_m / 2, x1, step_m), np.arange(y0 + step_m / 2, y1, step_m))


def _seen(cam: Camera, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(ny, nx) bool: ``cam`` sees a person standing at each floor point whole (:func:`coverage`)."""
    seen = np.ones(gx.shape, bool)
    for z in (0.0, PERSON_TOP_M):
        px, front = cam.project(np.stack([gx, gy, np.full_like(gx, z)], axis=-1))
        with np.errstate(invalid="ignore"):
            seen &= front & (px[..., 0] >= 0) & (px[..., 0] < cam.width) & \
                (px[..., 1] >= 0) & (px[..., 1] < cam.height)
    middle = np.stack([gx, gy, np.full_like(gx, PERSON_TOP_M / 2)], axis=-1)
    distance = np.linalg.norm(middle - cam.centre, axis=-1)
    return seen & (min(cam.K[0, 0], cam.K[1, 1]) * PERSON_TOP_M >= MIN_PERSON_PX * distance)


def crossing_angles(cameras: list[Camera], area, step_m: float = 0.25) -> np.ndarray:
    """(ny, nx) the widest angle (degrees, 0 to 90) at which the floor lines of two cameras that
    see a person there whole cross at each floor point of ``area``; NaN where fewer than two see
    it. A view places a person on the floor line from its camera's foot through them, so two views
    whose lines cross at a small angle leave the position along them poorly determined."""
    gx, gy = _grid(area, step_m)
    seen = [_seen(cam, gx, gy) for cam in cameras]
    bearing = [np.arctan2(gy - cam.centre[1], gx - cam.centre[0]) for cam in cameras]
    widest = np.full(gx.shape, np.nan)
    for a in range(len(cameras)):
        for b in range(a + 1, len(cameras)):
            turn = np.abs(np.angle(np.exp(1j * (bearing[a] - bearing[b]))))  # 0 to pi
            crossing = np.degrees(np.minimum(turn, np.pi - turn))           # lines, not rays
            both = seen[a] & seen[b]
            widest[both] = np.fmax(widest[both], crossing[both])
    return widest


def _floor_hits(cam: Camera) -> np.ndarray:
    """(k, 2) floor points (z = 0) seen at the image's border and centre lines, within
    ``SEEN_FLOOR_LIMIT_M`` of the camera: a bound on the floor that ``cam`` can see."""
    u = np.linspace(0, cam.width, 17)
    v = np.linspace(0, cam.height, 17)
    pix = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
    kinv = np.linalg.inv(cam.K)
    rays = (np.column_stack([pix, np.ones(len(pix))]) @ kinv.T) @ cam.R  # world directions
    centre = cam.centre
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -centre[2] / rays[:, 2]
    hits = centre[None, :2] + s[:, None] * rays[:, :2]
    keep = (s > 0) & np.all(np.abs(hits - centre[None, :2]) < SEEN_FLOOR_LIMIT_M, axis=1)
    # rays above the horizon see the floor up to the limit, in their direction
    far = (s <= 0) | ~keep
    flat = rays[far, :2] / np.maximum(np.linalg.norm(rays[far, :2], axis=1, keepdims=True), 1e-12)
    return np.concatenate([hits[keep], centre[None, :2] + SEEN_FLOOR_LIMIT_M * flat])


def seen_floor(cameras: list[Camera], views: int = MIN_VIEWS_TO_LOCATE) -> tuple[float, float, float, float]:
    """The bounding box (xmin, ymin, xmax, ymax) of the floor points that ``views`` cameras see
    whole (:func:`coverage`), on a ``SEEN_FLOOR_STEP_M`` grid. Raises :class:`RigError` if none."""
    hits = [_floor_hits(c) for c in cameras]
    if views >= 2:
        # a point that two cameras see lies in both their bounds: a bound that meets no other
        # (a camera that looks elsewhere, or one its calibration puts kilometres away) is left out
        # of the grid, whose size it would set
        boxes = [(h.min(axis=0), h.max(axis=0)) for h in hits]
        hits = [h for i, (h, (lo, hi)) in enumerate(zip(hits, boxes))
                if any(np.all(lo <= hi_b) and np.all(lo_b <= hi) for j, (lo_b, hi_b) in enumerate(boxes) if j != i)]
    counts = np.zeros((0, 0))
    if hits:
        lo, hi = np.concatenate(hits).min(axis=0), np.concatenate(hits).max(axis=0)
        step = max(SEEN_FLOOR_STEP_M, float(np.max(hi - lo)) / 800)  # at most 800 x 800 points
        counts = coverage(cameras, (lo[0], lo[1], hi[0], hi[1]), step)
    iy, ix = np.nonzero(counts >= views)
    if not len(ix):
        raise RigError(f"no floor point is seen by {views} of the {len(cameras)} cameras "
                       f"({', '.join(c.name for c in cameras)}): nothing can be tracked")
    return (round(float(lo[0] + ix.min() * step), 2), round(float(lo[1] + iy.min() * step), 2),
            round(float(lo[0] + (ix.max() + 1) * step), 2), round(float(lo[1] + (iy.max() + 1) * step), 2))


def _room(folder) -> dict:
    """The ``[room]`` table of the ``scenario.toml`` beside a source folder ({} where none)."""
    path = Path(folder) / "scenario.toml"
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")).get("room", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RigError(f"{path}: cannot read the room ({exc})") from None


def room_tracking_area(folder) -> tuple[float, ...] | None:
    """The tracking area of the room described beside a source folder (``scenario.toml``'s
    ``[room] tracking_area``), or None where the folder describes no room."""
    area = _room(folder).get("tracking_area")
    if area is None:
        return None
    if not (isinstance(area, list) and len(area) == 4 and all(isinstance(v, (int, float)) for v in area)
            and area[0] < area[2] and area[1] < area[3]):
        raise RigError(f"{Path(folder) / 'scenario.toml'}: room.tracking_area must be [xmin, ymin, xmax, ymax], "
                       f"got {area!r}")
    return tuple(float(v) for v in area)


def room_size(folder) -> tuple[float, float, float] | None:
    """The size (x, y, z, metres; the room spans [0, x] x [0, y] x [0, z]) of the room described
    beside a source folder (``scenario.toml``'s ``[room] size``), or None where none is."""
    size = _room(folder).get("size")
    if size is None:
        return None
    if not (isinstance(size, list) and len(size) == 3 and all(isinstance(v, (int, float)) and v > 0 for v in size)):
        raise RigError(f"{Path(folder) / 'scenario.toml'}: room.size must be [x, y, z] > 0, got {size!r}")
    return tuple(float(v) for v in size)


def inset(area, margin_m: float) -> tuple[float, float, float, float]:
    """``area`` less ``margin_m`` on every side (at most a quarter of its width and depth)."""
    x0, y0, x1, y1 = area
    m = min(margin_m, (x1 - x0) / 4, (y1 - y0) / 4)
    return (x0 + m, y0 + m, x1 - m, y1 - m)


def resolve_areas(tracking_area, detection_area, room_area, cameras: list[Camera]) -> Areas:
    """The areas in force: the configured ones where given (non-empty), else the room's
    (``room_area``, may be None), else the floor the rig sees (:func:`seen_floor`)."""
    if tracking_area:
        tracking, origin = tuple(tracking_area), "the configuration"
    elif room_area is not None:
        tracking, origin = tuple(room_area), "the input's room (scenario.toml)"
    else:
        tracking, origin = seen_floor(cameras), f"the floor that {MIN_VIEWS_TO_LOCATE} cameras see"
    detection = tuple(detection_area) if detection_area else inset(tracking, DETECTION_INSET_M)
    t, d = tracking, detection
    if (t[2] - t[0]) * (t[3] - t[1]) > MAX_AREA_M2:
        raise RigError(f"the tracking area {list(t)} (from {origin}) covers {(t[2] - t[0]) * (t[3] - t[1]):.3g} m²; "
                       f"at most {MAX_AREA_M2:g} m² can be tracked (its floor grids would not fit in memory)")
    if not (t[0] <= d[0] and t[1] <= d[1] and d[2] <= t[2] and d[3] <= t[3]):
        raise RigError(f"the detection area {list(d)} must lie inside the tracking area {list(t)} "
                       f"(from {origin})")
    return Areas(tuple(map(float, t)), tuple(map(float, d)), origin)


def check_views(cameras: list[Camera], areas: Areas) -> None:
    """Raises :class:`RigError` for the first camera whose calibration cannot be that of a camera
    watching the tracking area: the area's points (a grid on the floor and at ``PERSON_TOP_M``) in
    front of it project all into less than ``MIN_VIEW_PX2`` of its image (their convex hull), or
    the area lies wholly behind it or outside its image (no point of it projects into the image
    and no pixel's ray meets it there). A camera that sees part of the area passes. Non-finite
    pixels are left out: with values in float32's range (:class:`~mhtrack.camera.Camera` refuses
    others) only a rational model's vanishing denominator, far outside the view, gives them."""
    area = areas.tracking
    where = f"the tracking area {list(area)} (from {areas.origin})"
    x0, y0, x1, y1 = area
    gx, gy = np.meshgrid(np.linspace(x0, x1, VIEW_SAMPLES), np.linspace(y0, y1, VIEW_SAMPLES))
    points = np.concatenate([np.stack([gx, gy, np.full_like(gx, z)], -1).reshape(-1, 3) for z in (0.0, PERSON_TOP_M)])
    for cam in cameras:
        px, front = cam.project(points)
        px = px[front & np.all(np.isfinite(px), axis=-1)]
        if not len(px):
            raise RigError(f"camera {cam.name}: {where} lies wholly behind it: check its calibration (the sign and "
                           f"units of tvec), or leave the camera out with cameras.names")
        spread = _hull_px2(px)
        if spread < MIN_VIEW_PX2:
            distance = float(np.linalg.norm(cam.centre - [(x0 + x1) / 2, (y0 + y1) / 2, 0.0]))
            raise RigError(f"camera {cam.name}: its calibration (fx {cam.K[0, 0]:.3g}, fy {cam.K[1, 1]:.3g}, "
                           f"{distance:.3g} m from the area) projects all of {where} into {spread:.2g} px² of "
                           f"its image: check the calibration")
        if not (cam.in_image(px).any() or _rays_meet(cam, area)):
            raise RigError(f"camera {cam.name}: none of {where} falls in its {cam.width}x{cam.height} image: "
                           f"check its calibration, or leave the camera out with cameras.names")


def _hull_px2(pixels: np.ndarray) -> float:
    """Area (px²) of the convex hull of (n, 2) finite pixels, scaled to unit size first so that
    float32 (cv2.convexHull's) loses nothing at any size."""
    centre = pixels.mean(axis=0)
    scale = float(np.max(np.abs(pixels - centre)))
    if scale == 0:
        return 0.0
    hull = cv2.convexHull(((pixels - centre) / scale).astype(np.float32))
    return float(cv2.contourArea(hull)) * scale ** 2


def _rays_meet(cam: Camera, area) -> bool:
    """True where the ray of some pixel of a ``VIEW_SAMPLES`` grid over ``cam``'s image meets
    ``area`` on the floor or at ``PERSON_TOP_M``: it sees a part of the area too small for the
    area's own grid to land in."""
    x0, y0, x1, y1 = area
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, VIEW_SAMPLES), np.linspace(0, cam.height - 1, VIEW_SAMPLES))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    for z in (0.0, PERSON_TOP_M):
        p, hit = cam.pixel_to_plane(pixels, z)
        if np.any(hit & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)):
            return True
    return False


def coverage_warning(cameras: list[Camera], area, views: int = MIN_VIEWS_TO_LOCATE) -> str | None:
    """A one-line warning where part of ``area`` is seen whole by fewer than ``views`` cameras
    (nobody is tracked there), or None."""
    counts = coverage(cameras, area, 0.1)
    short = float(np.mean(counts < views)) if counts.size else 1.0
    if short <= 0.005:
        return None
    unseen = float(np.mean(counts == 0)) if counts.size else 1.0
    return (f"{short:.0%} of the tracking area {list(area)} is seen whole by fewer than {views} of the "
            f"{len(cameras)} cameras ({unseen:.0%} by none): nobody can be tracked there")


def crossing_warning(cameras: list[Camera], area) -> str | None:
    """A one-line warning where more than half of the part of ``area`` that two cameras see is seen
    only from directions less than ``WEAK_CROSSING_DEG`` apart (:func:`crossing_angles`):
    positions there are uncertain along the line of sight and two people in line are taken for
    one; None otherwise."""
    widest = crossing_angles(cameras, area, 0.1)
    located = ~np.isnan(widest)
    if not located.any():
        return None
    weak = float(np.mean(widest[located] < WEAK_CROSSING_DEG))
    if weak <= 0.5:
        return None
    return (f"{weak:.0%} of the tracking area that two cameras see is seen only from directions less than "
            f"{WEAK_CROSSING_DEG:g}° apart: positions there are uncertain along the line of sight and people "
            f"in line with the cameras are taken for one; place cameras on different sides of the area")
