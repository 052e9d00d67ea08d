"""occupancy kernels against numpy: integral images and clipped rectangle sums, exactly."""

import cv2
import numpy as np
import pytest

from mhtrack.config import BackgroundConfig
from mhtrack.ops.bgsub import BackgroundSubtractor
from mhtrack.ops.occupancy import Occupancy


def random_mask(rng, cams, h, w):
    """Blobs of foreground, shadows and background: only 255 counts."""
    mask = rng.choice(np.array([0, 127, 255], np.uint8), size=(cams, h, w), p=[0.5, 0.2, 0.3])
    return mask


def reference_rectangles(mask, rects):
    """Foreground count, clipped area and fraction of each rectangle by direct summation."""
    cams, h, w = mask.shape
    fg = np.zeros(rects.shape[:2], np.int64)
    area = np.zeros(rects.shape[:2], np.int64)
    for c in range(cams):
        for j, (x0, y0, x1, y1) in enumerate(rects[c]):
            x0, x1 = np.clip([x0, x1], 0, w)
            y0, y1 = np.clip([y0, y1], 0, h)
            if x1 > x0 and y1 > y0:
                fg[c, j] = np.count_nonzero(mask[c, y0:y1, x0:x1] == 255)
                area[c, j] = (x1 - x0) * (y1 - y0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(area > 0, fg / np.maximum(area, 1), 0.0)
    return fg, area, fraction


def random_rects(rng, cams, count, h, w):
    """Rectangles inside, straddling the borders, fully outside, empty and inverted."""
    x0 = rng.integers(-w // 2, w + 3, (cams, count))
    y0 = rng.integers(-h // 2, h + 3, (cams, count))
    x1 = x0 + rng.integers(-3, w, (cams, count))
    y1 = y0 + rng.integers(-3, h, (cams, count))
    rects = np.stack([x0, y0, x1, y1], -1)
    rects[:, 0] = (0, 0, w, h)
    rects[:, 1] = (-10**9, -10**9, 10**9, 10**9)
    rects[:, 2] = (3, 3, 3, 9)  # zero width
    return rects


@pytest.mark.parametrize("cams, h, w", [(1, 1, 1), (1, 29, 37), (8, 13, 6), (3, 64, 1)])
def test_integral_matches_numpy(device, rng, cams, h, w):
    mask = random_mask(rng, cams, h, w)
    occ = Occupancy(device, cams, h, w)
    occ.integrate(mask)
    expected = np.stack([cv2.integral((m == 255).astype(np.uint8)) for m in mask])
    np.testing.assert_array_equal(occ.read_integral(), expected)
    cumulative = np.pad((mask == 255).astype(np.int64).cumsum(1).cumsum(2), ((0, 0), (1, 0), (1, 0)))
    np.testing.assert_array_equal(occ.read_integral(), cumulative)


@pytest.mark.parametrize("cams, h, w, count", [(1, 31, 45, 1), (2, 31, 45, 3000), (8, 9, 11, 77)])
def test_rectangles_exact_with_clipping(device, rng, cams, h, w, count):
    mask = random_mask(rng, cams, h, w)
    rects = random_rects(rng, cams, count, h, w) if count >= 3 else np.array([[[-5, 2, 10, 100]]] * cams)
    occ = Occupancy(device, cams, h, w)
    occ.integrate(mask)
    fraction, fg, area = occ.rectangles(rects)
    ref_fg, ref_area, ref_fraction = reference_rectangles(mask, rects)
    np.testing.assert_array_equal(fg, ref_fg)
    np.testing.assert_array_equal(area, ref_area)
    np.testing.assert_allclose(fraction, ref_fraction, rtol=1e-6, atol=0)
    if count >= 3:
        assert np.all(area[:, 2] == 0) and np.all(fraction[:, 2] == 0)
        assert np.all(area[:, 0] == h * w) and np.all(area[:, 1] == h * w)
        assert np.any((area > 0) & (fraction > 0) & (fraction < 1))


def test_zero_rectangles(device, rng):
    occ = Occupancy(device, 2, 5, 6)
    occ.integrate(random_mask(rng, 2, 5, 6))
    fraction, fg, area = occ.rectangles(np.zeros((2, 0, 4), np.int32))
    assert fraction.shape == fg.shape == area.shape == (2, 0)


def test_reads_bgsub_mask_on_the_device(device, rng):
    """The integral of bgsub's mask buffer, without a host round trip, counts its 255 pixels."""
    cams, h, w = 2, 17, 21
    bs = BackgroundSubtractor(device, cams, h, w, BackgroundConfig(detect_shadows=True))
    occ = Occupancy(device, cams, h, w)
    background = rng.integers(30, 256, (cams, h, w, 3))
    for t in range(12):
        frame = np.clip(background + rng.normal(0, 2, background.shape), 0, 255)
        if t == 11:
            frame[:, 4:12, 5:15] = rng.integers(0, 256, (cams, 8, 10, 3))
            frame[:, 0:3] *= 0.7  # a shadow band
        bs.apply(frame.astype(np.uint8))
        occ.integrate(bs.mask)
    mask = bs.read_mask()
    assert np.any(mask == 127) and np.any(mask == 255)
    fraction, fg, _ = occ.rectangles(np.array([[[5, 4, 15, 12], [0, 0, w, 3]]] * cams))
    np.testing.assert_array_equal(fg[:, 0], (mask[:, 4:12, 5:15] == 255).sum(axis=(1, 2)))
    np.testing.assert_array_equal(fg[:, 1], (mask[:, 0:3] == 255).sum(axis=(1, 2)))
    assert np.all(fraction[:, 0] > 0.7)


def test_bad_input_is_a_clear_error(device):
    occ = Occupancy(device, 2, 5, 6)
    with pytest.raises(ValueError, match="shape"):
        occ.integrate(np.zeros((2, 6, 5), np.uint8))
    with pytest.raises(ValueError, match="rects"):
        occ.rectangles(np.zeros((1, 3, 4), np.int32))
    with pytest.raises(ValueError, match="integer"):
        occ.rectangles(np.zeros((2, 3, 4), np.float32))
