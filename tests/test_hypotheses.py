"""The tracker-facing hypothesis_distances, end to end against OpenCV: boxes projected with
cv2.projectPoints, region histograms with cv2.calcHist + cv2.compareHist, flow histograms in numpy."""

import numpy as np
import pytest

from camera_helpers import random_camera
from mhtrack.config import Config, with_value
from mhtrack.ops.hypotheses import FrameBuffers, HypothesisTarget, hypothesis_distances
from test_likelihood import random_flow, random_frames, reference_colour, reference_flow
from test_project import reference_projection

BOX = (0.2, 0.3, 1.8)


def scene(rng, width, height, M, counts, velocities_per_particle):
    cameras = [random_camera(rng, 5, width, height) for _ in range(M)]
    centres = np.column_stack([rng.uniform(1.5, 4.5, len(counts)), rng.uniform(1.5, 4.5, len(counts)),
                               np.zeros(len(counts))])
    P = int(sum(counts))
    positions = np.repeat(centres, counts, axis=0) + rng.normal(0, 0.15, (P, 3)) * [1, 1, 0]
    if P:
        positions[0] = cameras[0].centre - [0, 0, 0.3]  # a particle around camera 0: behind it
    target_velocity = rng.normal(0, 1, (len(counts), 3)) * [1, 1, 0]
    velocity = np.repeat(target_velocity, counts, axis=0)
    if velocities_per_particle:
        velocity = velocity + rng.normal(0, 0.3, (P, 3))
    refs = rng.random((len(counts), M, 100)) ** 3
    refs[rng.random(refs.shape) < 0.5] = 0.0  # models use part of the bins
    targets = [HypothesisTarget(n, refs[t], target_velocity[t]) for t, n in enumerate(counts)]
    particles = np.column_stack([positions, velocity]) if velocities_per_particle else positions
    return cameras, particles, positions, velocity, targets, refs


@pytest.mark.parametrize("per_particle, stride", [(False, 1), (True, 2)])
def test_distances_match_opencv_end_to_end(device, rng, per_particle, stride):
    width, height, M, counts = 151, 113, 2, [30, 45]
    cameras, particles, positions, velocity, targets, refs = scene(rng, width, height, M, counts, per_particle)
    hsv, mask, bins = random_frames(rng, M, width, height, (10, 10))
    flow = random_flow(rng, M, 76, 57, 8, 0.3)
    config = with_value(Config(), "tracker.pixel_stride", stride)
    buffers = FrameBuffers(device.to_device(bins), device.to_device(flow), dt=0.04, flow_size=(76, 57))
    colour, flow_d = hypothesis_distances(particles, targets, cameras, buffers, config=config, device=device)

    regions, flags, _, motion, ambiguous = reference_projection(cameras, positions, velocity, 0.04, BOX)
    sure = ~ambiguous  # a corner within float32 error of a pixel edge may round either way
    assert sure.mean() > 0.95
    ref_c, _ = reference_colour(hsv, mask, regions, refs, counts, (10, 10), stride)
    ref_f, _ = reference_flow(flow, regions, motion, 0.5, 8, 0.3)
    assert flags[0, 0] == 1 and colour[0, 0] == 1.0 and flow_d[0, 0] == 1.0
    np.testing.assert_allclose(colour[sure], ref_c[sure], atol=1e-4, rtol=0)
    # the reference motion is computed in float64 here: directions agree to ~1e-6 rad
    np.testing.assert_allclose(flow_d[sure], ref_f[sure], atol=2e-4, rtol=0)
    assert (colour < 0.999).sum() > 50 and (flow_d < 0.999).sum() > 50


def test_skipped_views_cost_nothing_and_give_one(device, rng):
    width, height, M, counts = 121, 91, 3, [25, 20]
    cameras, particles, _, _, targets, _ = scene(rng, width, height, M, counts, False)
    _, _, bins = random_frames(rng, M, width, height, (10, 10))
    flow = random_flow(rng, M, 61, 46, 8, 0.3)
    buffers = FrameBuffers(device.to_device(bins), device.to_device(flow), flow_size=(61, 46))
    views = np.array([[True, False, True], [False, True, True]])
    all_c, all_f = hypothesis_distances(particles, targets, cameras, buffers, device=device)
    some_c, some_f = hypothesis_distances(particles, targets, cameras, buffers, views=views, device=device)
    used = np.repeat(views, counts, axis=0)
    np.testing.assert_array_equal(some_c[used], all_c[used])
    np.testing.assert_array_equal(some_f[used], all_f[used])
    np.testing.assert_array_equal(some_c[~used], 1.0)
    np.testing.assert_array_equal(some_f[~used], 1.0)
    assert (all_c[~used] < 0.999).any()


def test_no_targets_and_no_flow(device, rng):
    cameras = [random_camera(rng, 5, 64, 48)]
    bins = device.to_device(np.full((1, 48, 64), 255, np.uint8))
    colour, flow = hypothesis_distances(np.zeros((0, 3)), [], cameras, FrameBuffers(bins), device=device)
    assert colour.shape == (0, 1) and flow.shape == (0, 1)
    target = HypothesisTarget(3, np.ones((1, 100)))
    colour, flow = hypothesis_distances(np.full((3, 3), 3.0) * [1, 1, 0], [target], cameras, FrameBuffers(bins),
                                        device=device)
    np.testing.assert_array_equal(colour, 1.0)  # background everywhere: no foreground pixel
    np.testing.assert_array_equal(flow, 1.0)    # no flow field


def test_bad_particle_arrays(device, rng):
    cameras = [random_camera(rng, 5, 64, 48)]
    bins = device.to_device(np.zeros((1, 48, 64), np.uint8))
    with pytest.raises(ValueError, match=r"\(P, 3\) positions or \(P, 6\)"):
        hypothesis_distances(np.zeros((4, 4)), [HypothesisTarget(4, np.ones((1, 100)))], cameras,
                             FrameBuffers(bins), device=device)
    with pytest.raises(ValueError, match="must add up to the 4 particles"):
        hypothesis_distances(np.zeros((4, 3)), [HypothesisTarget(3, np.ones((1, 100)))], cameras,
                             FrameBuffers(bins), device=device)
