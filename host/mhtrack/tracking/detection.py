"""On-line target detection (thesis §3.5.3): a scan of the floor grid with the target model.

At every grid cell of the detection area, away from existing targets, the target's box is
projected into each camera and the foreground fraction inside it (the occupancy) measured. The
region is the silhouette of the projected box (the hull of its 8 corners), cut into horizontal
strips so that an integral image measures it exactly as rectangles: the bounding rectangle of a
box seen obliquely is up to half empty, which no threshold could tell from a miss. A cell
is a candidate when its occupancy passes the threshold in every view that sees the whole box, with
at least ``min_views`` such views; neighbouring candidates are suppressed around the best one, and a
candidate that persists for ``confirm_frames`` frames is handed over for registration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhtrack.ops.project import box_corners
from mhtrack.rig import MIN_VIEWS_TO_LOCATE


def floor_grid(area, step: float) -> np.ndarray:
    """(C, 3) cell centres (x, y, 0) of a grid with spacing ``step`` m over ``area`` (xmin, ymin,
    xmax, ymax)."""
    x0, y0, x1, y1 = area
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


def scan_area(detection_area, tracking_area, edge_margin: float) -> tuple:
    """The floor the detector scans: ``detection_area`` grown by ``edge_margin`` on every side,
    within ``tracking_area`` (each xmin, ymin, xmax, ymax)."""
    (x0, y0, x1, y1), (t0, u0, t1, u1) = detection_area, tracking_area
    m = edge_margin
    return max(x0 - m, t0), max(y0 - m, u0), min(x1 + m, t1), min(y1 + m, u1)


def grid_shape(area, step: float) -> tuple[int, int]:
    """(nx, ny): the cells of :func:`floor_grid` over ``area`` with spacing ``step``, which lists
    them x-major (cell i is at row i // ny, column i % ny)."""
    x0, y0, x1, y1 = area
    return len(np.arange(x0 + step / 2, x1, step)), len(np.arange(y0 + step / 2, y1, step))


def neighbourhood_sums(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(C,) the sum of ``values`` (C,) over each cell of a :func:`floor_grid` of ``shape`` and its
    eight neighbours (cells beyond the grid count zero): the expected number of people within a
    cell's reach on an occupancy map, where one person's probability spreads over the cells
    around them."""
    grid = np.pad(np.asarray(values, np.float64).reshape(shape), 1)
    nx, ny = shape
    total = sum(grid[i:i + nx, j:j + ny] for i in range(3) for j in range(3))
    return total.ravel()


_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])


def _projected_corners(camera, positions: np.ndarray, box_size):
    """(N, 8, 2) image points of the boxes' corners (zeros for a box with a corner behind the
    camera), (N,) every corner in front, (N,) every corner in front and inside the image."""
    px, front = camera.project(box_corners(positions, box_size))
    ok = front.all(axis=1)
    px = np.where(ok[:, None, None], px, 0.0)
    return px, ok, ok & camera.in_image(px).all(axis=1)


def _clipped(rects: np.ndarray, camera, ok: np.ndarray) -> np.ndarray:
    """Rectangles (N, ..., 4) clipped to the image, zeros where ``ok`` (N,) is false; int32."""
    rects[..., [0, 2]] = np.clip(rects[..., [0, 2]], 0, camera.width)
    rects[..., [1, 3]] = np.clip(rects[..., [1, 3]], 0, camera.height)
    rects[~ok] = 0
    return rects.astype(np.int32)


def silhouette_strips(camera, positions: np.ndarray, box_size, n_strips: int = 6):
    """The projected box's silhouette as ``n_strips`` horizontal rectangles per position.

    Returns:
        rects: (N, S, 4) int32 x0, y0, x1, y1 (exclusive ends), clipped to the image; empty strips
            have x1 <= x0.
        in_view: (N,) bool, every corner is in front of the camera and inside the image.
    """
    px, ok, inside = _projected_corners(camera, positions, box_size)
    n = len(px)
    top, bottom = np.floor(px[..., 1].min(axis=1)), np.ceil(px[..., 1].max(axis=1))
    a, b = px[:, _EDGES[:, 0]], px[:, _EDGES[:, 1]]                     # (N, 28, 2)
    # whole-pixel band limits, so that neighbouring strips share no row
    bands = np.round(top[:, None] + (bottom - top)[:, None] * np.linspace(0, 1, n_strips + 1)[None])
    lo_y, hi_y = bands[:, :-1], bands[:, 1:]                            # (N, S)
    # each segment clipped to each band; the silhouette's x-extent in a band is the extent of all
    # corner-to-corner segments there (a convex hull is the union of its chords)
    ya, yb = a[..., 1][:, :, None], b[..., 1][:, :, None]
    seg_lo, seg_hi = np.minimum(ya, yb), np.maximum(ya, yb)
    y0 = np.maximum(seg_lo, lo_y[:, None, :])
    y1 = np.minimum(seg_hi, hi_y[:, None, :])
    overlap = y1 >= y0
    dy = yb - ya
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(np.abs(dy) > 1e-12, (y0 - ya) / dy, 0.0)
        t1 = np.where(np.abs(dy) > 1e-12, (y1 - ya) / dy, 1.0)
    xa, xb = a[..., 0][:, :, None], b[..., 0][:, :, None]
    x_at0, x_at1 = xa + t0 * (xb - xa), xa + t1 * (xb - xa)
    xmin = np.where(overlap, np.minimum(x_at0, x_at1), np.inf).min(axis=1)
    xmax = np.where(overlap, np.maximum(x_at0, x_at1), -np.inf).max(axis=1)
    rects = np.stack([np.floor(xmin), lo_y, np.ceil(xmax), hi_y], axis=-1)
    rects = np.where(np.isfinite(rects), rects, 0)
    return _clipped(rects, camera, ok).reshape(n, n_strips, 4), inside


def box_rectangles(camera, positions: np.ndarray, box_size):
    """The projected boxes' bounding rectangles, the silhouette as one strip (what
    :func:`silhouette_strips` gives with ``n_strips=1``, without its per-band clipping): the CPU
    reference of the head boxes the pipeline projects on the device (``kernels/project.cl``,
    ``project_box_bounds``).

    Returns:
        rects: (N, 4) int32 x0, y0, x1, y1 (exclusive ends), clipped to the image; zeros where a
            corner is behind the camera.
        in_view: (N,) bool, every corner is in front of the camera and inside the image.
    """
    px, ok, inside = _projected_corners(camera, positions, box_size)
    rects = np.concatenate([np.floor(px.min(axis=1)), np.ceil(px.max(axis=1))], axis=1)
    return _clipped(rects, camera, ok), inside


def split_by_cover(rect, cover: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rectangle ``rect`` (4,) x0, y0, x1, y1 (exclusive ends) cut along the edges of the
    rectangles ``cover`` (K, 4), same layout, that meet it: (n, 4) int64 disjoint cells that tile
    it, and (n,) bool whether each lies inside one of the cover rectangles (an empty rectangle
    gives no cell). For a few small rectangles (a head box against the tracked people's strips):
    the cells can be measured in the integral images, as rectangles."""
    x0, y0, x1, y1 = (int(v) for v in rect)
    cover = np.asarray(cover, np.int64).reshape(-1, 4)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 4), np.int64), np.zeros(0, bool)
    cover = cover[(cover[:, 0] < x1) & (cover[:, 2] > x0) & (cover[:, 1] < y1) & (cover[:, 3] > y0)
                  & (cover[:, 2] > cover[:, 0]) & (cover[:, 3] > cover[:, 1])]
    xs = np.unique(np.clip(np.concatenate([[x0, x1], cover[:, 0], cover[:, 2]]), x0, x1))
    ys = np.unique(np.clip(np.concatenate([[y0, y1], cover[:, 1], cover[:, 3]]), y0, y1))
    gx0, gy0 = np.meshgrid(xs[:-1], ys[:-1], indexing="ij")
    gx1, gy1 = np.meshgrid(xs[1:], ys[1:], indexing="ij")
    cells = np.column_stack([gx0.ravel(), gy0.ravel(), gx1.ravel(), gy1.ravel()])
    # a cell lies wholly inside or wholly outside each cover rectangle: test its first pixel
    inside = ((cells[:, None, 0] >= cover[None, :, 0]) & (cells[:, None, 0] < cover[None, :, 2])
              & (cells[:, None, 1] >= cover[None, :, 1]) & (cells[:, None, 1] < cover[None, :, 3]))
    return cells, inside.any(axis=1)


def filled_in_view(fill: np.ndarray, in_view: np.ndarray, threshold: float, min_views) -> np.ndarray:
    """(C,) bool: at least ``min_views`` (an int, or (C,) ints per cell) views see the box whole,
    and ``fill`` (C, M) reaches ``threshold`` in every one of them (views that do not see it whole
    are ignored)."""
    return (in_view.sum(axis=1) >= min_views) & np.all((fill >= threshold) | ~in_view, axis=1)


def views_to_detect(in_view: np.ndarray, min_views: int) -> np.ndarray:
    """(C,) views whose silhouettes a candidate at each cell must fill, from the (C, M) bool views
    that see its box whole: ``min_views`` where the rig has that many views of the cell, else all
    it has, never fewer than ``MIN_VIEWS_TO_LOCATE`` (a floor point that two cameras see is found
    with two)."""
    return np.maximum(np.minimum(min_views, in_view.sum(axis=1)), MIN_VIEWS_TO_LOCATE)


def filled_in_enough_views(fill: np.ndarray, in_view: np.ndarray, threshold: float, views) -> np.ndarray:
    """(C,) bool: ``fill`` (C, M) reaches ``threshold`` in at least ``views`` (an int or (C,) ints)
    of the views ``in_view`` (C, M) bool that see the box whole; the others may be emptier (a map
    peak needs this much of the scan's evidence: the map has already judged who hides whom)."""
    return np.sum(in_view & (fill >= threshold), axis=1) >= views


# How far from a map peak its box may be found filled (m): the peak is the mean of a 3 x 3
# neighbourhood, a cell or two off the person where a neighbour stands close
FILL_REACH = 0.2


def _within_reach(cells: np.ndarray, peaks: list) -> np.ndarray:
    """(P, C) bool: the floor ``cells`` (C, 3) within ``FILL_REACH`` of each of the ``peaks``."""
    positions = np.array([p for p, _ in peaks]).reshape(-1, 3)
    d = np.hypot(cells[None, :, 0] - positions[:, None, 0], cells[None, :, 1] - positions[:, None, 1])
    return d <= FILL_REACH + 1e-9


def filled_peaks(peaks: list, cells: np.ndarray, observer, views: np.ndarray, threshold: float,
                 min_views: int) -> list:
    """The ``peaks`` that have a cell within ``FILL_REACH`` whose box is filled in enough views:
    what the map makes of foreground that no whole silhouette holds (a strip of floor uncovered as
    someone walks off it, a long shadow) is no one.

    Args:
        peaks: [(position (3,), score)] of :func:`map_peaks` over the floor ``cells`` (C, 3).
        observer: its ``occupancy`` measures the box fill of the cells within reach
            (:class:`mhtrack.tracking.observer.Observer`).
        views: (M,) bool, the views detection may use.
        threshold, min_views: as for :func:`filled_in_enough_views` and :func:`views_to_detect`.
    """
    reach = _within_reach(cells, peaks)
    probed = reach.any(axis=0)
    fill, in_view = observer.occupancy(cells[probed])
    in_view = in_view & views
    filled = filled_in_enough_views(fill, in_view, threshold, views_to_detect(in_view, min_views))
    return [p for p, keep in zip(peaks, (reach[:, probed] & filled[None]).any(axis=1)) if keep]


def mean_fill(fill: np.ndarray, in_view: np.ndarray) -> np.ndarray:
    """(C,) the mean of ``fill`` (C, M) over the views ``in_view`` (C, M) bool that see each box
    whole; 0 where none does."""
    return np.where(in_view, fill, 0.0).sum(axis=1) / np.maximum(in_view.sum(axis=1), 1)


def candidates(cells: np.ndarray, occupancy: np.ndarray, in_view: np.ndarray, threshold: float,
               min_views, suppression_radius: float) -> list[tuple[np.ndarray, float]]:
    """Detections of one frame.

    Args:
        cells: (C, 3) scanned positions, m.
        occupancy: (C, M) foreground fraction of each cell's box in each view.
        in_view: (C, M) bool, the box lies wholly inside that view.
        min_views: views that must see a cell's box whole, an int or (C,) ints.
    Returns:
        [(position (3,), score)] best first; position is the occupancy-weighted mean of the
        passing cells next to the peak (sub-cell accuracy), score its mean occupancy.
    """
    passing = filled_in_view(occupancy, in_view, threshold, min_views)
    if not passing.any():
        return []
    score = mean_fill(occupancy, in_view)
    idx = np.flatnonzero(passing)
    idx = idx[np.argsort(-score[idx], kind="stable")]
    ranked, ranked_score = cells[idx], score[idx]
    x, y = ranked[:, 0].copy(), ranked[:, 1].copy()
    weight = ranked_score - threshold + 1e-6
    taken = np.zeros(len(idx), dtype=bool)
    out = []
    # one pass per peak, not per passing cell: the best cell not yet taken is the next peak
    while not taken.all():
        k = int(np.argmin(taken))
        dx, dy = x - x[k], y - y[k]
        near = np.sqrt(dx * dx + dy * dy) < suppression_radius
        near[k] = True  # (a radius of 0 suppresses nothing)
        taken |= near
        w = weight[near][:, None]
        out.append(((ranked[near] * w).sum(axis=0) / w.sum(axis=0)[0], float(ranked_score[k])))
    return out


# A person stands where the occupancy map expects at least half a person within a cell's reach
MAP_PRESENT = 0.5


def map_peaks(cells: np.ndarray, occupancy: np.ndarray, shape: tuple[int, int],
              suppression_radius: float) -> list[tuple[np.ndarray, float]]:
    """Detections on an occupancy map: the cells where the expected number of people within reach
    (:func:`neighbourhood_sums`) reaches ``MAP_PRESENT``, best first, none within
    ``suppression_radius`` of a better one; each at the occupancy-weighted mean of its cell and
    its eight neighbours (a person's probability spreads over the cells around them, and a wider
    mean would lean towards a neighbour standing close).

    Args:
        cells: (C, 3) the cells of a :func:`floor_grid` of ``shape``, m.
        occupancy: (C,) each cell's probability of being occupied.
    Returns:
        [(position (3,), expected people within reach)] best first.
    """
    occupancy = np.asarray(occupancy, np.float64)
    expected = neighbourhood_sums(occupancy, shape)
    idx = np.flatnonzero(expected >= MAP_PRESENT)
    idx = idx[np.argsort(-expected[idx], kind="stable")]
    nx, ny = shape
    taken = np.zeros(len(idx), bool)
    out = []
    while not taken.all():
        k = int(np.argmin(taken))
        peak = idx[k]
        d = np.linalg.norm(cells[idx, :2] - cells[peak, :2], axis=1)
        taken |= d < suppression_radius
        taken[k] = True
        i, j = divmod(int(peak), ny)
        near = [a * ny + b for a in range(max(i - 1, 0), min(i + 2, nx)) for b in range(max(j - 1, 0), min(j + 2, ny))]
        w = occupancy[near]
        out.append(((cells[near] * w[:, None]).sum(axis=0) / w.sum(), float(expected[peak])))
    return out


# Longest wait (frames) before a refused candidate that persists is handed over again: a phantom
# where tracked people's view cones cross persists while they stand, and was tested and refused
# every third frame (8 people on the bench: 0.95 refusals per frame); a person refused while
# still hidden waits at most this much longer than before.
REFUSED_WAIT_MAX = 6


@dataclass
class _Pending:
    position: np.ndarray
    frames: int
    last_frame: int
    refusals: int = 0  # at registration, in a row while it persists


class Confirmation:
    """Keeps candidates across frames; one that reappears within ``radius`` m for ``frames``
    consecutive frames is confirmed. One refused at registration (:meth:`refuse`) must persist
    ``frames`` frames anew, twice as many after each further refusal while it persists (up to
    ``REFUSED_WAIT_MAX``)."""

    def __init__(self, frames: int, radius: float):
        self.frames, self.radius = frames, radius
        self.pending: list[_Pending] = []

    def update(self, frame: int, found: list[tuple[np.ndarray, float]]) -> list[np.ndarray]:
        """Feed this frame's detections; returns the positions confirmed now."""
        confirmed = []
        kept = []
        for position, _ in found:
            match = next((p for p in self.pending if p.last_frame == frame - 1
                          and np.linalg.norm(p.position[:2] - position[:2]) < self.radius), None)
            if match is None:
                match = _Pending(position, 0, frame)
            match.position, match.frames, match.last_frame = position, match.frames + 1, frame
            if match.frames >= self._needed(match.refusals):
                confirmed.append(position)
            kept.append(match)  # until registered (forget_near): registration may be postponed
        self.pending = [p for p in kept if p.last_frame == frame]
        return confirmed

    def forget_near(self, xy: np.ndarray, radius: float) -> None:
        self.pending = [p for p in self.pending if np.linalg.norm(p.position[:2] - xy[:2]) >= radius]

    def refuse(self, xy: np.ndarray) -> None:
        """The candidates within ``radius`` of ``xy`` were refused at registration: each counts
        anew (:meth:`_needed`)."""
        for p in self.pending:
            if np.linalg.norm(p.position[:2] - xy[:2]) < self.radius:
                p.refusals += 1
                p.frames = 0

    def _needed(self, refusals: int) -> int:
        """Consecutive frames to confirm a candidate refused ``refusals`` times: ``frames``, then
        ``frames`` times 2^(refusals - 1), at most ``REFUSED_WAIT_MAX``."""
        return self.frames if refusals == 0 else min(REFUSED_WAIT_MAX, self.frames * 2 ** (refusals - 1))
