"""Box projection kernel against cv2.projectPoints on random cameras and boxes: regions clipped to
odd-sized images, boxes behind a camera, boxes outside the image, one camera and several."""

import cv2
import numpy as np
import pytest

from camera_helpers import random_camera, random_points
from mhtrack.ops.project import NEAR_M, REGION_BEHIND, REGION_OUTSIDE, BoxProjector, box_corners


def reference_projection(cameras, positions, velocities, dt, box_size):
    """Regions, flags, distances and motion with OpenCV's projectPoints (float64)."""
    P, M = len(positions), len(cameras)
    corners = box_corners(positions, box_size)
    regions = np.zeros((P, M, 4), np.int64)
    flags = np.zeros((P, M), np.int64)
    distance = np.zeros((P, M))
    motion = np.zeros((P, M, 2))
    ambiguous = np.zeros((P, M), bool)  # a corner within float32 error of a rounding boundary
    centre = np.asarray(positions, np.float64) + [0, 0, box_size[2] / 2]
    for m, cam in enumerate(cameras):
        z = cam.to_camera(corners)[..., 2]
        behind = (z < NEAR_M).any(axis=1)
        uv, _ = cv2.projectPoints(corners.reshape(-1, 3), cam.rvec, cam.t, cam.K, cam._cv_dist())
        uv = uv.reshape(P, 8, 2)
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        size = np.array([cam.width, cam.height])
        start = np.clip(np.floor(lo + 0.5), 0, size)
        end = np.clip(np.floor(hi + 0.5) + 1, 0, size)
        frac = np.concatenate([lo, hi], axis=1) + 0.5
        ambiguous[:, m] = (np.abs(frac - np.round(frac)) < 1e-3 * np.maximum(1, np.abs(frac) / 1e3)).any(axis=1)
        ambiguous[:, m] |= (np.abs(z - NEAR_M) < 1e-5).any(axis=1)
        outside = ~behind & ((start >= end).any(axis=1))
        flags[:, m] = np.where(behind, REGION_BEHIND, np.where(outside, REGION_OUTSIDE, 0))
        ok = flags[:, m] == 0
        regions[ok, m, :2] = start[ok]
        regions[ok, m, 2:] = end[ok]
        c0 = cam.to_camera(centre)
        distance[:, m] = np.linalg.norm(c0, axis=1)
        moved = centre + np.asarray(velocities, np.float64) * dt
        p0, _ = cam.project(centre)
        p1, _ = cam.project(moved)
        valid = (c0[:, 2] >= NEAR_M) & (cam.to_camera(moved)[:, 2] >= NEAR_M)
        motion[valid, m] = (p1 - p0)[valid]
    return regions, flags, distance, motion, ambiguous


def check_against_reference(device, cameras, positions, velocities, dt, box_size):
    projector = BoxProjector(device, cameras, box_size)
    got = projector.project(positions, velocities, dt).read(device.queue)
    regions, flags, distance, motion, ambiguous = reference_projection(cameras, positions, velocities, dt,
                                                                       box_size)
    sure = ~ambiguous
    np.testing.assert_array_equal(got["flags"][sure], flags[sure])
    np.testing.assert_array_equal(got["regions"][sure], regions[sure])
    assert np.abs(got["regions"].astype(int) - regions).max(initial=0) <= 1
    np.testing.assert_allclose(got["distance"], distance, rtol=1e-5, atol=1e-5)
    valid = (flags == 0) & sure
    np.testing.assert_allclose(got["motion_px"][valid], motion[valid], rtol=1e-3, atol=2e-3)
    return got, flags


@pytest.mark.parametrize("n_dist", [4, 5, 8, 12])
def test_regions_match_opencv_on_random_scenes(device, rng, n_dist):
    cameras = [random_camera(rng, n_dist, width=int(rng.integers(301, 800)) | 1,
                             height=int(rng.integers(201, 500)) | 1) for _ in range(3)]
    positions = random_points(rng, 700)
    positions[:, 2] = rng.uniform(-0.5, 1.5, len(positions))
    velocities = rng.normal(0, 1.0, positions.shape)
    got, flags = check_against_reference(device, cameras, positions, velocities, 0.04, (0.2, 0.3, 1.8))
    # The random scenes must exercise every case: inside, clipped at a border, outside, behind.
    assert (flags == 0).sum() > 100
    assert (flags == REGION_OUTSIDE).sum() > 0 and (flags == REGION_BEHIND).sum() > 0
    regions = got["regions"][flags == 0]
    widths = np.array([c.width for c in cameras])[np.nonzero(flags == 0)[1]]
    assert ((regions[:, 0] == 0) | (regions[:, 2] == widths)).sum() > 0


def test_behind_and_straddling_boxes_are_flagged_not_garbage(device, rng):
    cam = random_camera(rng, 5, width=641, height=479)
    centre = cam.centre
    forward = cam.R[2]
    positions = np.array([
        centre - 2.0 * forward,                      # wholly behind
        centre + 0.05 * forward - [0, 0, 0.9],       # straddles the camera centre: some corners behind
        centre + 3.0 * forward - [0, 0, 0.9],        # in front, on the optical axis
    ])
    got, flags = check_against_reference(device, [cam], positions, np.zeros((3, 3)), 0.0, (0.2, 0.3, 1.8))
    assert got["flags"][0, 0] == REGION_BEHIND and got["flags"][1, 0] == REGION_BEHIND
    np.testing.assert_array_equal(got["regions"][:2, 0], 0)
    assert got["flags"][2, 0] == 0
    x0, y0, x1, y1 = got["regions"][2, 0]
    assert 0 <= x0 < x1 <= cam.width and 0 <= y0 < y1 <= cam.height


def test_tiny_far_box_gives_a_one_pixel_region(device, rng):
    cam = random_camera(rng, 0, width=99, height=77)
    target = cam.centre + 400.0 * cam.R[2]
    got, flags = check_against_reference(device, [cam], target[None], np.zeros((1, 3)), 0.0,
                                         (0.01, 0.01, 0.01))
    x0, y0, x1, y1 = got["regions"][0, 0]
    assert (x1 - x0, y1 - y0) == (1, 1)


def test_zero_boxes(device, rng):
    projector = BoxProjector(device, [random_camera(rng)], (0.2, 0.3, 1.8))
    got = projector.project(np.zeros((0, 3))).read(device.queue)
    assert got["regions"].shape == (0, 1, 4) and got["flags"].shape == (0, 1)


def test_bad_inputs_raise_clear_errors(device, rng):
    cam = random_camera(rng)
    with pytest.raises(ValueError, match="box_size"):
        BoxProjector(device, [cam], (0.2, -1, 1.8))
    with pytest.raises(ValueError, match="at least one camera"):
        BoxProjector(device, [], (0.2, 0.3, 1.8))
    projector = BoxProjector(device, [cam])
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        projector.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        projector.project(np.full((1, 3), np.nan))


@pytest.mark.parametrize("n_dist, width, height", [(5, 641, 479), (12, 161, 117), (0, 99, 77)])
def test_box_bounds_match_box_rectangles(device, rng, n_dist, width, height):
    """The head boxes' bounding rectangles on the device (camera-major, raised by z_offset) against
    ``box_rectangles`` in float64: random cameras with distortion at odd sizes, boxes inside, partly
    outside and behind the cameras; float32 may move a rounded edge by one pixel where a corner
    falls within its error of a pixel boundary."""
    from mhtrack.tracking.detection import box_rectangles

    cams = [random_camera(rng, n_dist, width, height) for _ in range(3)]
    positions = random_points(rng, 500)
    positions[:, 2] = rng.uniform(0.0, 1.2, 500)
    positions[0] = cams[0].centre - 2.0 * cams[0].R[2]          # behind camera 0
    positions[1] = cams[1].centre + 0.02 * cams[1].R[2] - [0, 0, 0.06]  # straddles camera 1's centre
    box, z_offset = (0.16, 0.16, 0.12), 1.53
    got = BoxProjector(device, cams, box).bounds(positions - [0, 0, z_offset], z_offset).read(device.queue)
    assert got["rects"].shape == (3, 500, 4) and got["in_view"].shape == (3, 500)
    for m, cam in enumerate(cams):
        want, want_in = box_rectangles(cam, positions, box)
        assert np.mean(got["in_view"][m] == want_in) > 0.99
        rects = got["rects"][m]
        # an empty rectangle is empty wherever it lies (a corner within MHT_NEAR_M of the image
        # plane gives zeros here, a rectangle clipped to nothing there)
        empty = (rects[:, 2] <= rects[:, 0]) | (rects[:, 3] <= rects[:, 1])
        want_empty = (want[:, 2] <= want[:, 0]) | (want[:, 3] <= want[:, 1])
        np.testing.assert_array_equal(empty, want_empty)
        assert 0.05 < empty.mean() < 0.95
        close = np.abs(rects - want)[~empty] <= 1
        assert close.all() and np.mean(np.all(rects == want, axis=1)[~empty]) > 0.98
    np.testing.assert_array_equal(got["rects"][0, 0], 0)
    np.testing.assert_array_equal(got["rects"][1, 1], 0)
    assert not got["in_view"][0, 0] and not got["in_view"][1, 1]
    inside = got["in_view"].mean()
    assert 0.1 < inside < 0.9
    assert BoxProjector(device, cams, box).bounds(np.zeros((0, 3))).read(device.queue)["rects"].shape == (3, 0, 4)
    with pytest.raises(ValueError, match="finite"):
        BoxProjector(device, cams, box).bounds(positions, float("nan"))
