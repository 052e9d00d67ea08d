"""The ghost tests of mhtrack.tracking.ghosts against OpenCV's histograms and plain numpy."""

import cv2
import numpy as np
import pytest

from mhtrack.tracking.ghosts import (HS_BINS, MIN_PIXELS, MOTION_DN, RING_SHARE, V_BINS, moving_share,
                                     surroundings_distance)


def _floor(rng, h=97, w=131, colour=(90, 120, 150), noise=6):
    """(h, w, 3) uint8 floor of one colour with camera noise."""
    img = np.asarray(colour, float) + rng.normal(0, noise, (h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _opencv_distance(image, fg, bg):
    """The larger Bhattacharyya distance of the H-S and the V histograms of two pixel sets, by
    OpenCV's calcHist and compareHist."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    out = []
    for channels, bins, ranges in (([0, 1], list(HS_BINS), [0, 180, 0, 256]), ([2], [V_BINS], [0, 256])):
        hists = [cv2.calcHist([hsv], channels, which.astype(np.uint8) * 255, bins, ranges) for which in (fg, bg)]
        out.append(cv2.compareHist(*[hh / hh.sum() for hh in hists], cv2.HISTCMP_BHATTACHARYYA))
    return max(out)


def _region_sets(mask, rect, others=()):
    """The foreground pixels of ``rect`` and the background pixels of its ring, less ``others``."""
    h, w = mask.shape
    x0, y0, x1, y1 = rect
    gx, gy = int(np.ceil(RING_SHARE * (x1 - x0))), int(np.ceil(RING_SHARE * (y1 - y0)))
    inner = np.zeros((h, w), bool)
    inner[y0:y1, x0:x1] = True
    window = np.zeros((h, w), bool)
    window[max(y0 - gy, 0):y1 + gy, max(x0 - gx, 0):x1 + gx] = True
    keep = np.ones((h, w), bool)
    for ox0, oy0, ox1, oy1 in others:
        keep[oy0:oy1, ox0:ox1] = False
    return inner & (mask == 255) & keep, window & ~inner & (mask == 0) & keep


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_surroundings_distance_is_opencvs_bhattacharyya_distance(seed):
    """Random colours in and around a region, a random part of it foreground: the distance is
    OpenCV's, for the H-S and V histograms of those pixels."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (61, 83, 3), dtype=np.uint8)
    mask = np.where(rng.random((61, 83)) < 0.5, 255, 0).astype(np.uint8)
    mask[rng.random((61, 83)) < 0.1] = 127  # shadows count as neither
    rect = (21, 13, 50, 44)
    others = [(40, 5, 70, 30)]
    fg, bg = _region_sets(mask, rect, others)
    assert fg.sum() >= MIN_PIXELS and bg.sum() >= MIN_PIXELS
    assert surroundings_distance(image, mask, rect, others) == pytest.approx(_opencv_distance(image, fg, bg), abs=1e-6)


def test_revealed_floor_matches_its_surroundings_and_a_person_does_not():
    rng = np.random.default_rng(4)
    image = _floor(rng)
    mask = np.zeros(image.shape[:2], np.uint8)
    rect = (50, 20, 80, 90)
    mask[20:90, 50:80] = 255
    floor = surroundings_distance(image, mask, rect)
    image[20:90, 50:80] = (40, 40, 200)  # a person in red on the same spot
    person = surroundings_distance(image, mask, rect)
    assert floor < 0.3 and person > 0.8


def test_too_few_pixels_tell_nothing():
    rng = np.random.default_rng(5)
    image = _floor(rng)
    mask = np.zeros(image.shape[:2], np.uint8)
    mask[30:33, 60:65] = 255  # 15 foreground pixels
    assert surroundings_distance(image, mask, (55, 25, 75, 45)) == 1.0
    assert surroundings_distance(image, mask, (300, 300, 320, 330)) == 1.0  # outside the image


def test_moving_share_counts_changed_foreground_pixels_outside_the_others():
    """The share of a region's foreground pixels that changed by more than MOTION_DN in some
    channel, against numpy, with the pixels of tracked people's rectangles left out."""
    rng = np.random.default_rng(6)
    before = rng.integers(0, 256, (57, 73, 3), dtype=np.uint8)
    change = rng.integers(-60, 61, before.shape)
    change[rng.random(before.shape[:2]) < 0.5] = 0
    now = np.clip(before.astype(int) + change, 0, 255).astype(np.uint8)
    mask = np.where(rng.random((57, 73)) < 0.6, 255, 0).astype(np.uint8)
    rect, others = (11, 7, 60, 50), [(30, 0, 45, 40), (0, 45, 20, 57)]
    moved = np.abs(now.astype(int) - before.astype(int)).max(axis=2) > MOTION_DN
    pick = np.zeros(mask.shape, bool)
    pick[7:50, 11:60] = True
    want = moved[pick & (mask == 255)].mean()
    assert moving_share(before, now, mask, rect) == pytest.approx(want)
    for ox0, oy0, ox1, oy1 in others:
        pick[oy0:oy1, ox0:ox1] = False
    want_outside = moved[pick & (mask == 255)].mean()
    assert want_outside != pytest.approx(want)
    assert moving_share(before, now, mask, rect, others) == pytest.approx(want_outside)


def test_a_still_region_has_no_motion():
    rng = np.random.default_rng(7)
    frame = _floor(rng)
    mask = np.full(frame.shape[:2], 255, np.uint8)
    assert moving_share(frame, frame.copy(), mask, (10, 10, 40, 60)) == 0.0
    assert moving_share(frame, 255 - frame, np.zeros_like(mask), (10, 10, 40, 60)) == 0.0  # no foreground
