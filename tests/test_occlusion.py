"""Occlusion raster against a numpy painter's algorithm (farthest first, nearest last, overwriting) on
random scenes: odd image sizes, several downscales, targets behind a camera or outside its image,
zero targets, one camera and several."""

import numpy as np
import pytest

from camera_helpers import random_camera
from mhtrack.camera import Camera
from mhtrack.ops.occlusion import OcclusionTest


def painter_reference(regions, distance, width, height, ds):
    """Label rasters, visible fractions and union masks by painting sorted rectangles in numpy."""
    T, M = regions.shape[:2]
    cy, cx = -(-height // ds), -(-width // ds)
    labels = np.full((M, cy, cx), -1, np.int64)
    union = np.zeros((M, height, width), np.uint8)
    fraction = np.zeros((T, M))
    cells = np.zeros((T, M, 4), np.int64)
    for m in range(M):
        order = sorted(range(T), key=lambda t: (-distance[t, m], t))  # far first; stable for ties
        for t in order:
            x0, y0, x1, y1 = (int(v) for v in regions[t, m])
            if x0 >= x1 or y0 >= y1:
                continue
            c = (x0 // ds, y0 // ds, -(-x1 // ds), -(-y1 // ds))
            cells[t, m] = c
            labels[m, c[1]:c[3], c[0]:c[2]] = t
            union[m, y0:y1, x0:x1] = 255
    for t in range(T):
        for m in range(M):
            x0, y0, x1, y1 = cells[t, m]
            area = (x1 - x0) * (y1 - y0)
            if area:
                fraction[t, m] = (labels[m, y0:y1, x0:x1] == t).sum() / area
    return labels, fraction, union


def check(device, cameras, positions, ds):
    occ = OcclusionTest(device, cameras, ds)
    result = occ.compute(positions)
    host = result.boxes.read(device.queue)
    labels, fraction, union = painter_reference(host["regions"], host["distance"], cameras[0].width,
                                                cameras[0].height, ds)
    np.testing.assert_array_equal(occ.read_labels(result), labels)
    np.testing.assert_allclose(result.visible_fraction, fraction, atol=1e-6)
    np.testing.assert_array_equal(occ.read_union_mask(result), union)
    # the painted regions come to the host with the fractions
    np.testing.assert_array_equal(result.regions, host["regions"])
    np.testing.assert_array_equal(result.distance, host["distance"])
    # without the union mask: the same raster and fractions
    bare = occ.compute(positions, union_mask=False)
    np.testing.assert_array_equal(occ.read_labels(bare), labels)
    np.testing.assert_array_equal(bare.visible_fraction, result.visible_fraction)
    assert bare.union_mask is None
    with pytest.raises(ValueError, match="without the union mask"):
        occ.read_union_mask(bare)
    return result, host


@pytest.mark.parametrize("ds", [1, 3, 4])
def test_matches_painter_reference_on_random_scenes(device, rng, ds):
    width, height = 181, 123
    cameras = [random_camera(rng, 5, width, height) for _ in range(3)]
    positions = np.column_stack([rng.uniform(0.5, 5.5, 12), rng.uniform(0.5, 5.5, 12), np.zeros(12)])
    positions[0] = cameras[1].centre - [0, 0, 0.5]   # a box around camera 1: behind it
    positions[1] = [30.0, -30.0, 0.0]               # outside every view
    result, host = check(device, cameras, positions, ds)
    assert (host["flags"][0, 1] == 1) and (host["flags"][1] != 0).all()
    assert result.visible_fraction[0, 1] == 0 and (result.visible_fraction[1] == 0).all()
    f = result.visible_fraction[2:]
    assert (f == 1).any() and ((f > 0) & (f < 1)).any()  # the scene holds occlusions


def test_occluder_on_the_line_of_sight(device):
    cam = Camera.look_at("c", (0.0, 0.0, 3.0), (4.0, 4.0, 0.0), (161, 121), 70.0)
    near, far = np.array([1.5, 1.5, 0.0]), np.array([3.0, 3.0, 0.0])
    result, _ = check(device, [cam], np.stack([far, near]), 1)
    assert result.visible_fraction[1, 0] == 1.0
    assert 0 < result.visible_fraction[0, 0] < 0.7


def test_zero_targets_and_one_target(device, rng):
    cameras = [random_camera(rng, 5, 99, 71) for _ in range(2)]
    occ = OcclusionTest(device, cameras, 4)
    result = occ.compute(np.zeros((0, 3)))
    assert result.visible_fraction.shape == (0, 2)
    np.testing.assert_array_equal(occ.read_labels(result), -1)
    np.testing.assert_array_equal(occ.read_union_mask(result), 0)
    check(device, cameras, np.array([[3.0, 3.0, 0.0]]), 4)


def test_many_targets(device, rng):
    cameras = [random_camera(rng, 5, 97, 65)]
    positions = np.column_stack([rng.uniform(0, 6, 60), rng.uniform(0, 6, 60), np.zeros(60)])
    check(device, cameras, positions, 2)


def test_bad_arguments(device, rng):
    with pytest.raises(ValueError, match="one image size"):
        OcclusionTest(device, [random_camera(rng, 5, 99, 71), random_camera(rng, 5, 98, 71)])
    with pytest.raises(ValueError, match="downscale"):
        OcclusionTest(device, [random_camera(rng)], 0)
