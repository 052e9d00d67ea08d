"""The empty room's first background, from the views that agree (issue 21: people present at start).

The background model learns its first frames as the background, and a person who stands in the
room when the run starts would stay in it, unseen, for as long as they stand. What is behind
them is seen by the other cameras: a point of the room's surfaces (the floor, and the walls where
the room is described) has one colour whichever camera looks at it, up to the
cameras' gains, while a person in front of it shows in one camera's ray to it and not in
another's. So, on the first frame set:

1. each camera's pixels are mapped through the room's surfaces into every other camera; where
   most of the views that see the same surface point disagree on its colour, something stands in
   front of the surface (:func:`disagreement`);
2. the occupancy map explains those masks by people (it tells which of two disagreeing views
   holds the person: the one whose ray meets a whole silhouette there);
3. inside each person's box, a pixel that disagrees takes the colour that the other views, not
   looking at a person there, see at its surface point (:func:`empty_room`), and the background
   model starts from that.

Where no other view shows the surface point behind a person, the pixel is left without a mode:
the model learns it the first frame it is not frozen.
"""

from __future__ import annotations

import cv2
import numpy as np

from mhtrack.robustness.background_update import region_mask
from mhtrack.tracking.detection import box_rectangles, filled_peaks, map_peaks, silhouette_strips

DISAGREE = 0.15       # relative colour difference |a - b| / (a + b + 10) of one channel that disagrees
BLUR_SIGMA_PX = 1.5   # the images compared are smoothed: cameras sample the surfaces differently
GAIN_RANGE = (10.0, 245.0)  # the cameras' gain ratio is taken over pixels neither dark nor clipped
GAIN_SAMPLES = 20000  # surface points a gain ratio is taken over (at most; evenly spaced)
SAMPLED_WIDTH = 320   # the views are compared at one pixel in stride, stride = width // this


def sample_stride(width: int) -> int:
    """The stride of the pixels at which views ``width`` pixels wide are compared."""
    return max(1, int(width) // SAMPLED_WIDTH)


def surface_at(camera, pixels: np.ndarray, room=None) -> tuple[np.ndarray, np.ndarray]:
    """Where the rays of ``pixels`` (..., 2) meet the room: the floor, and with ``room`` (x, y, z
    sizes, metres, the room spanning [0, x] x [0, y] x [0, z]) the walls, whichever comes first.

    Returns:
        points: (..., 3) float64 world points, metres (NaN where the ray meets no surface).
        hit: (...,) bool, the ray meets a surface in front of the camera (inside the room's
            floor rectangle where the room is given).
    """
    rays = camera.pixel_rays(np.asarray(pixels, np.float64))
    c = camera.centre
    with np.errstate(divide="ignore", invalid="ignore"):
        if room is None:
            s = -c[2] / rays[..., 2]
        else:
            # the nearest of the box's faces in the direction of the ray (the camera is inside)
            size = np.asarray(room, np.float64)
            bound = np.where(rays > 0, size, 0.0)
            s = np.where(rays != 0, (bound - c) / rays, np.inf).min(axis=-1)
    hit = np.isfinite(s) & (s > 0)
    points = c + np.where(hit, s, np.nan)[..., None] * rays
    if room is not None:
        # not the ceiling: dark, and lit by its own panels, it is seen in noise; no one stands
        # in front of it
        tol = 1e-6
        hit &= np.all((points >= -tol) & (points <= np.asarray(room) + tol), axis=-1)
        hit &= points[..., 2] < room[2] - tol
    return points, hit


def sampled_pixels(height: int, width: int, stride: int) -> np.ndarray:
    """(ceil(H / stride), ceil(W / stride), 2) float64 x, y of every ``stride``-th pixel."""
    ys, xs = np.mgrid[0:height:stride, 0:width:stride]
    return np.stack([xs, ys], axis=-1).astype(np.float64)


def surface_points(camera, room=None, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """:func:`surface_at` of every ``stride``-th pixel of ``camera``'s image: (h, w, 3) points
    and (h, w) hit, h = ceil(H / stride), w = ceil(W / stride)."""
    return surface_at(camera, sampled_pixels(camera.height, camera.width, stride), room)


def _blurred(frame: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(frame.astype(np.float32), (0, 0), BLUR_SIGMA_PX)


def view_map(points: np.ndarray, hit: np.ndarray, other) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the surface points ``points`` (..., 3) of one camera (valid where ``hit``) lie in
    the camera ``other``: map x, map y (...) float32 for ``cv2.remap`` and (...) bool seen there.
    The room is convex and the cameras inside it: a surface point in front of ``other`` and inside
    its image is in its view unless something stands between."""
    uv, front = other.project(np.where(hit[..., None], points, 0.0))
    uv = np.nan_to_num(uv, nan=-1.0)
    seen = hit & front & other.in_image(uv)
    return (np.where(seen, uv[..., 0], -1).astype(np.float32),
            np.where(seen, uv[..., 1], -1).astype(np.float32), seen)


class SurfaceMaps:
    """The geometry by which the views of a rig are compared: the room's surface point at every
    :func:`sample_stride`-th pixel of each camera, and where it lies in every other camera
    (:func:`view_map`). Computed once, for cameras that do not move.

    Args:
        cameras: M cameras of one image size.
        room: (x, y, z) metres or None, as for :func:`surface_at`.
    """

    def __init__(self, cameras, room=None):
        self.cameras, self.room = list(cameras), room
        self.stride = sample_stride(self.cameras[0].width)
        self.maps: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for m, cam in enumerate(self.cameras):
            points, hit = surface_points(cam, room, self.stride)
            for n, other in enumerate(self.cameras):
                if n != m:
                    self.maps[m, n] = view_map(points, hit, other)


REMAP_ROW = 4096  # remap's maps are at most 32767 wide: points of any shape go as rows this long


def _remap(image: np.ndarray, mx: np.ndarray, my: np.ndarray, interpolation=cv2.INTER_LINEAR, border=0):
    """``image`` sampled at the points (map x, map y) of any shape."""
    shape, n = mx.shape, mx.size
    rows = -(-n // REMAP_ROW)
    grid = [np.full(rows * REMAP_ROW, -1, np.float32) for _ in range(2)]
    grid[0][:n], grid[1][:n] = mx.ravel(), my.ravel()
    out = cv2.remap(image, grid[0].reshape(rows, REMAP_ROW), grid[1].reshape(rows, REMAP_ROW), interpolation,
                    borderValue=border)
    return out.reshape((rows * REMAP_ROW,) + image.shape[2:])[:n].reshape(shape + image.shape[2:])


def _gain(mine: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """(3,) the per-channel ratio of one camera's colours (N, 3) to another's at the same surface
    points (median: the people in either view are few)."""
    lo, hi = GAIN_RANGE
    step = max(1, len(mine) // GAIN_SAMPLES)
    mine, theirs = mine[::step], theirs[::step]
    ok = np.all((mine > lo) & (mine < hi) & (theirs > lo) & (theirs < hi), axis=1)
    if ok.sum() < 100:
        return np.ones(3, np.float32)
    return np.median(mine[ok] / theirs[ok], axis=0).astype(np.float32)


def _differs(mine: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    return (np.abs(mine - theirs) / (mine + theirs + 10.0)).max(axis=-1) > DISAGREE


def disagreement(frames: np.ndarray, maps: SurfaceMaps) -> tuple[np.ndarray, np.ndarray]:
    """The pixels whose surface point most of the other views that see it show in another colour
    (more than half of them; the one other where only one sees it), compared at the sampled
    pixels of ``maps``.

    Args:
        frames: (M, H, W, 3) uint8 BGR, one frame set of the cameras of ``maps``.
        maps: the rig's :class:`SurfaceMaps`.
    Returns:
        differs: (M, H, W) bool.
        gains: (M, M, 3) float32, the per-channel ratio of camera m's colours to camera n's at the
            surface points both see (1 where they share too few).
    """
    m_count, height, width = frames.shape[:3]
    stride = maps.stride
    blurred = [_blurred(f) for f in frames]
    differs = np.zeros(frames.shape[:3], bool)
    gains = np.ones((m_count, m_count, 3), np.float32)
    for m in range(m_count):
        mine = blurred[m][::stride, ::stride]
        votes = np.zeros(mine.shape[:2], np.int32)
        counted = np.zeros_like(votes)
        for n in range(m_count):
            if n == m:
                continue
            mx, my, seen = maps.maps[m, n]
            theirs = _remap(blurred[n], mx, my)
            gains[m, n] = _gain(mine[seen], theirs[seen])
            votes += seen & _differs(mine, theirs * gains[m, n])
            counted += seen
        sampled = 2 * votes > counted  # with one other view: that one disagrees
        differs[m] = np.repeat(np.repeat(sampled, stride, axis=0), stride, axis=1)[:height, :width]
    return differs, gains


def person_masks(cameras, positions: np.ndarray, box_size, height: int, width: int,
                 margin_px: int = 0) -> np.ndarray:
    """(M, H, W) bool: the union of the boxes at ``positions`` (N, 3) in each view, each grown by
    ``margin_px``."""
    masks = np.zeros((len(cameras), height, width), bool)
    grow = np.array([-1, -1, 1, 1]) * margin_px
    for m, cam in enumerate(cameras):
        rects, _ = box_rectangles(cam, positions, box_size)
        whole = (rects[:, 2] > rects[:, 0]) & (rects[:, 3] > rects[:, 1])  # empty: behind the camera or off the image
        masks[m] = region_mask(rects[whole].astype(np.int64) + grow, height, width)
    return masks


def empty_room(frames: np.ndarray, maps: SurfaceMaps, differs: np.ndarray, gains: np.ndarray,
               people: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frame set with the people at start replaced by what the other views see behind them.

    Args:
        frames: (M, H, W, 3) uint8 BGR, the first frame set, of the cameras of ``maps``.
        maps: the rig's :class:`SurfaceMaps`.
        differs, gains: :func:`disagreement` of ``frames``.
        people: (M, H, W) bool, the people's boxes in each view (:func:`person_masks`).
    Returns:
        background: (M, H, W, 3) uint8, ``frames`` with the replaced pixels.
        replaced: (M, H, W) bool, the pixels inside a person's box that disagreed and whose surface
            point another view shows: one that agrees with the others there or, where it does not,
            sees it outside every person's box. They take the mean of those views' colours,
            gain-corrected.
    """
    background = frames.copy()
    replaced = np.zeros(frames.shape[:3], bool)
    cameras = maps.cameras
    for m, cam in enumerate(cameras):
        ys, xs = np.nonzero(people[m] & differs[m])
        if not len(ys):
            continue
        points, hit = surface_at(cam, np.column_stack([xs, ys]), maps.room)
        total = np.zeros((len(ys), 3), np.float32)
        count = np.zeros(len(ys), np.float32)
        for n, other in enumerate(cameras):
            if n == m:
                continue
            mx, my, seen = view_map(points, hit, other)
            # n shows the surface there where the views agree with it, or (two views: each
            # disagrees with the other) where no one's box covers the point in n
            clear = _remap((people[n] & differs[n]).astype(np.uint8), mx, my, cv2.INTER_NEAREST, border=1) == 0
            use = seen & clear
            if use.any():
                total[use] += _remap(frames[n].astype(np.float32), mx[use], my[use]) * gains[m, n]
                count[use] += 1
        got = count > 0
        background[m, ys[got], xs[got]] = np.clip(np.rint(total[got] / count[got][:, None]), 0, 255).astype(np.uint8)
        replaced[m, ys[got], xs[got]] = True
    return background, replaced


class MaskFill:
    """The box fill of masks, for :func:`mhtrack.tracking.detection.filled_peaks`: the share of
    set pixels of (M, H, W) bool ``masks`` in the silhouettes of boxes of ``box_size``."""

    def __init__(self, masks: np.ndarray, cameras, box_size, n_strips: int = 6):
        self.cameras, self.box_size, self.n_strips = cameras, box_size, n_strips
        self.integral = np.stack([cv2.integral(m.astype(np.uint8)) for m in masks]).astype(np.int64)

    def occupancy(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """(N, M) the share of set pixels in each box's silhouette strips, (N, M) bool the box is
        wholly in view."""
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        fill = np.zeros((len(pos), len(self.cameras)))
        in_view = np.zeros((len(pos), len(self.cameras)), bool)
        for m, cam in enumerate(self.cameras):
            rects, in_view[:, m] = silhouette_strips(cam, pos, self.box_size, self.n_strips)
            x0, y0, x1, y1 = (rects[..., i].astype(np.int64) for i in range(4))
            x1, y1 = np.maximum(x1, x0), np.maximum(y1, y0)
            ii = self.integral[m]
            count = ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]
            area = (x1 - x0) * (y1 - y0)
            fill[:, m] = count.sum(axis=1) / np.maximum(area.sum(axis=1), 1)
        return fill, in_view


START_MAP_ITERATIONS = 100  # the map of the first frame set starts from the prior


def first_background(processor, frames: np.ndarray, maps: SurfaceMaps, cells: np.ndarray, grid: tuple[int, int],
                     detector, box_size, margin_px: int) -> np.ndarray:
    """Start ``processor``'s background model from the empty room, after its first frame set.

    Args:
        processor: the :class:`mhtrack.pipeline.FrameProcessor` that has just processed ``frames``.
        frames: (M, H, W, 3) uint8 BGR, the first frame set.
        maps: the :class:`SurfaceMaps` of its cameras.
        cells, grid: the detector's floor cells (C, 3) and their (nx, ny) grid.
        detector: the ``detector`` settings (occupancy_threshold, min_views, contact_radius).
        box_size: the person box (width, depth, height), metres.
        margin_px: the people's boxes are grown by this many pixels where they are replaced.
    Returns:
        (N, 3) the floor positions of the people found standing in the first frame set, metres.
    """
    cameras = processor.cameras
    differs, gains = disagreement(frames, maps)
    views = np.ones(len(cameras), bool)
    occupancy = processor.occupancy_map(cells, views, foreground=differs, iterations=START_MAP_ITERATIONS)
    peaks = map_peaks(cells, occupancy, grid, detector.contact_radius)
    if peaks:
        peaks = filled_peaks(peaks, cells, MaskFill(differs, cameras, box_size), views,
                             detector.occupancy_threshold, detector.min_views)
    positions = np.array([p for p, _ in peaks]).reshape(-1, 3)
    if len(positions):
        people = person_masks(cameras, positions, box_size, processor.height, processor.width, margin_px)
        background, replaced = empty_room(frames, maps, differs, gains, people)
        processor.bgsub.reinitialise(background, replaced)
        # what no other view shows behind the people is not known: learned once they leave
        processor.bgsub.forget(people & differs & ~replaced)
    return positions
