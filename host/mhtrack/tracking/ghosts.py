"""Ghosts: the floor revealed where a person stood while the background model learned.

A person in the room when the model starts, or one who stands still long enough, is learned into
the background; once they walk away, the floor they hid shows as foreground, a "ghost" the floor
scan finds like anyone else. What tells it from a person is its colour: revealed floor looks like
the floor around it, a person does not. :func:`surroundings_distance` compares the colours of the
foreground pixels of a box's region with those of the background pixels in a ring around it, in
hue-saturation and in brightness (a person in black on a white floor differs in brightness
alone). A view where the region's foreground moves (:func:`moving_share`) shows a person there, not a
ghost, whatever its colours: a person walking off the spot they stood on is half floor for a
moment. The tracker refuses a candidate whose mean distance to its surroundings over its clean views is
under ``GHOST_DISTANCE``, and the engine re-learns the background there, so that the ghost is gone
the next frame. A ghost registered beside the person who walked away from it matched less well
while they stood close; targets standing still are checked again every half second, and dropped as
ghosts where they match their surroundings. How ``GHOST_DISTANCE`` was chosen is in
docs/tracking.md.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

GHOST_DISTANCE = 0.57   # largest mean distance, over its clean views, of a ghost's colours to its surroundings
MOTION_FRAMES = 5       # a ghost's pixels are the same as this many frames before ...
MOTION_DN = 25          # ... within this much in every channel (camera noise is a few DN) ...
MOVING_SHARE = 0.2      # ... but for at most this share of them; more, and a person moves there
GHOST_CHECK_S = 0.5     # targets standing still are checked this often (s) ...
STILL_SPEED = 0.15      # ... those slower than this over that time (m/s)
RING_SHARE = 0.5        # the ring around a region is this share of its width (height) wide
MIN_PIXELS = 30         # fewer foreground or ring pixels than this tell nothing
HS_BINS = (10, 10)
V_BINS = 8


def _bhattacharyya(a: np.ndarray, b: np.ndarray, bins: int) -> float:
    """Bhattacharyya distance in [0, 1] between the histograms of two integer samples."""
    ha = np.bincount(a, minlength=bins) / max(len(a), 1)
    hb = np.bincount(b, minlength=bins) / max(len(b), 1)
    return float(np.sqrt(max(0.0, 1.0 - np.sum(np.sqrt(ha * hb)))))


def _clipped(rect, width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) clipped to a ``width`` x ``height`` image (empty where it misses it)."""
    x0, y0, x1, y1 = (int(v) for v in rect)
    return max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)


def _outside(others, x0: int, y0: int, shape) -> np.ndarray:
    """(h, w) bool: the pixels of the window at (``x0``, ``y0``) of ``shape`` outside every one of
    the (K, 4) rectangles ``others`` (x0, y0, x1, y1, end exclusive)."""
    keep = np.ones(shape, bool)
    for ox0, oy0, ox1, oy1 in np.asarray(others, np.int64).reshape(-1, 4):
        keep[max(oy0 - y0, 0):max(oy1 - y0, 0), max(ox0 - x0, 0):max(ox1 - x0, 0)] = False
    return keep


def moving_share(before_bgr: np.ndarray, now_bgr: np.ndarray, mask: np.ndarray, rect, others=()) -> float:
    """Share of the foreground pixels of a region (``rect`` x0, y0, x1, y1) whose colour changed by
    more than ``MOTION_DN`` in some channel between two (H, W, 3) uint8 images: a ghost has no
    motion, a person walking in or out of it has. The (K, 4) rectangles ``others`` of tracked
    people are left out: their motion is theirs, not the region's. 0 where the region holds no
    foreground."""
    x0, y0, x1, y1 = _clipped(rect, mask.shape[1], mask.shape[0])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    fg = (mask[y0:y1, x0:x1] == 255) & _outside(others, x0, y0, (y1 - y0, x1 - x0))
    if not fg.any():
        return 0.0
    diff = np.abs(now_bgr[y0:y1, x0:x1].astype(np.int16) - before_bgr[y0:y1, x0:x1].astype(np.int16)).max(axis=2)
    return float(np.mean(diff[fg] > MOTION_DN))


def surroundings_distance(image_bgr: np.ndarray, mask: np.ndarray, rect, others=()) -> float:
    """Distance in [0, 1] between the colours of a region's foreground and its surroundings.

    Args:
        image_bgr: (H, W, 3) uint8 image.
        mask: (H, W) uint8, 255 foreground, 127 shadow, 0 background (shadows count as neither).
        rect: (x0, y0, x1, y1) pixel rectangle of the region, end exclusive.
        others: (K, 4) rectangles of tracked people, left out of both samples (a ghost is found
            beside the person who walked away from it).
    Returns:
        The larger of the Bhattacharyya distances of the H-S and of the V histograms of the
        region's foreground pixels and of the background pixels in a ring ``RING_SHARE`` of the
        region's size wide around it; 1.0 where either holds fewer than ``MIN_PIXELS`` pixels.
    """
    h, w = mask.shape
    x0, y0, x1, y1 = _clipped(rect, w, h)
    if x1 <= x0 or y1 <= y0:
        return 1.0
    gx, gy = math.ceil(RING_SHARE * (x1 - x0)), math.ceil(RING_SHARE * (y1 - y0))
    X0, Y0, X1, Y1 = max(x0 - gx, 0), max(y0 - gy, 0), min(x1 + gx, w), min(y1 + gy, h)
    m = mask[Y0:Y1, X0:X1]
    inner = np.zeros(m.shape, bool)
    inner[y0 - Y0:y1 - Y0, x0 - X0:x1 - X0] = True
    keep = _outside(others, X0, Y0, m.shape)
    fg, bg = inner & (m == 255) & keep, ~inner & (m == 0) & keep
    if fg.sum() < MIN_PIXELS or bg.sum() < MIN_PIXELS:
        return 1.0
    hsv = cv2.cvtColor(np.ascontiguousarray(image_bgr[Y0:Y1, X0:X1]), cv2.COLOR_BGR2HSV).astype(np.int64)
    hs = (hsv[..., 0] * HS_BINS[0] // 180) * HS_BINS[1] + hsv[..., 1] * HS_BINS[1] // 256
    v = hsv[..., 2] * V_BINS // 256
    n_hs = HS_BINS[0] * HS_BINS[1]
    return max(_bhattacharyya(hs[fg], hs[bg], n_hs), _bhattacharyya(v[fg], v[bg], V_BINS))
