"""Colour and flow distance kernels against cv2.calcHist + cv2.compareHist(HISTCMP_BHATTACHARYYA) and a
numpy flow-direction histogram, on random images and regions: regions clipped by the image, wholly
outside, behind a camera, empty of foreground, one pixel; strides 1-3; tiles split over several
launches; zero targets; a uint16 bin image."""

import cv2
import numpy as np
import pytest

from camera_helpers import random_camera
from mhtrack.ops.likelihood import HypothesisLikelihood
from mhtrack.ops.project import BoxProjector, ProjectedBoxes

H_RANGE, S_RANGE = (0, 180), (0, 256)


def opencv_bin_lut(bins, value_range):
    """The bin cv2.calcHist puts each 8-bit value in (asked of OpenCV itself, so the test's bin image
    follows calcHist's own rounding at the bin edges)."""
    values = np.arange(256, dtype=np.uint8).reshape(1, -1)
    lut = np.full(256, -1)
    for v in range(256):
        h = cv2.calcHist([values[:, v:v + 1]], [0], None, [bins], list(value_range)).ravel()
        if h.sum():
            lut[v] = int(np.argmax(h))
    return lut


def random_frames(rng, M, width, height, hs_bins, no_bin=255, dtype=np.uint8):
    """HSV images, foreground masks (background in a vertical strip and random holes) and the H-S bin
    images that the pre-processing produces from them."""
    hsv = np.empty((M, height, width, 3), np.uint8)
    hsv[..., 0] = rng.integers(0, 180, (M, height, width))
    hsv[..., 1] = rng.integers(0, 256, (M, height, width))
    hsv[..., 2] = rng.integers(0, 256, (M, height, width))
    # smooth colour blobs, so that region histograms differ from one another
    for m in range(M):
        for _ in range(6):
            x, y = rng.integers(0, width), rng.integers(0, height)
            r = rng.integers(5, max(6, width // 4))
            yy, xx = np.ogrid[:height, :width]
            inside = (xx - x) ** 2 + (yy - y) ** 2 < r * r
            hsv[m, inside, 0] = rng.integers(0, 180)
            hsv[m, inside, 1] = rng.integers(0, 256)
    mask = (rng.random((M, height, width)) < 0.7).astype(np.uint8) * 255
    mask[:, :, : width // 5] = 0
    hb, sb = hs_bins
    hl, sl = opencv_bin_lut(hb, H_RANGE), opencv_bin_lut(sb, S_RANGE)
    bins = (hl[hsv[..., 0]] * sb + sl[hsv[..., 1]]).astype(dtype)
    bins[mask == 0] = no_bin
    return hsv, mask, bins


def random_flow(rng, M, fw, fh, n_dir, min_mag):
    """Flow fields whose directions and magnitudes keep away from the bin edges and the threshold, so
    that float32 rounding cannot move a vector between bins."""
    width = 2 * np.pi / n_dir
    angle = rng.uniform(-np.pi, np.pi, (M, fh, fw))
    offset = (angle / width + 0.5) % 1.0
    angle = np.where(np.minimum(offset, 1 - offset) < 0.01, angle + 0.05 * width, angle)
    mag = rng.uniform(0, 4 * min_mag, (M, fh, fw))
    mag = np.where(np.abs(mag - min_mag) < 0.01, min_mag + 0.02, mag)
    mag[:, : fh // 3, : fw // 3] = 0.0  # a still corner: regions there have no flow vector
    return np.stack([mag * np.cos(angle), mag * np.sin(angle)], axis=-1).astype(np.float32)


def reference_colour(hsv, mask, regions, refs, counts, hs_bins, stride, labels=None, downscale=1, masked=None):
    """cv2.calcHist + compareHist per region; with ``labels`` (M, cells_y, cells_x), a raster of
    ``downscale`` pixels per cell, pixels whose cell shows a target s with ``masked[t, s]`` (t: the
    region's target) are masked out."""
    P, M = regions.shape[:2]
    target_of = np.repeat(np.arange(len(counts)), counts)
    dist = np.ones((P, M))
    pixels = np.zeros((P, M), np.int64)
    for p in range(P):
        for m in range(M):
            x0, y0, x1, y1 = regions[p, m]
            gx0, gy0 = -(-x0 // stride) * stride, -(-y0 // stride) * stride
            crop = np.ascontiguousarray(hsv[m, gy0:y1:stride, gx0:x1:stride])
            cmask = np.ascontiguousarray(mask[m, gy0:y1:stride, gx0:x1:stride])
            if crop.size == 0:
                continue
            if labels is not None:
                ys, xs = np.arange(gy0, y1, stride) // downscale, np.arange(gx0, x1, stride) // downscale
                shown = labels[m][ys[:, None], xs[None, :]]
                known = (shown >= 0) & (shown < len(masked))
                cmask[known & masked[target_of[p]][np.clip(shown, 0, len(masked) - 1)]] = 0
            hist = cv2.calcHist([crop], [0, 1], cmask, list(hs_bins), [*H_RANGE, *S_RANGE])
            pixels[p, m] = int(hist.sum())
            ref = refs[target_of[p], m].reshape(hs_bins).astype(np.float32)
            dist[p, m] = cv2.compareHist(hist, ref, cv2.HISTCMP_BHATTACHARYYA)
    return dist, pixels


def reference_flow(flow, regions, motion, scale, n_dir, min_mag):
    P, M = regions.shape[:2]
    fh, fw = flow.shape[1:3]
    dist = np.ones((P, M))
    vectors = np.zeros((P, M), np.int64)
    width = 2 * np.pi / n_dir
    for p in range(P):
        for m in range(M):
            x0, y0, x1, y1 = regions[p, m].astype(np.float32)
            if x0 >= x1 or y0 >= y1:
                continue
            s = np.float32(scale)
            fx0, fy0 = int(np.clip(np.floor(x0 * s), 0, fw)), int(np.clip(np.floor(y0 * s), 0, fh))
            fx1, fy1 = int(np.clip(np.ceil(x1 * s), 0, fw)), int(np.clip(np.ceil(y1 * s), 0, fh))
            f = flow[m, fy0:fy1, fx0:fx1].reshape(-1, 2).astype(np.float64)
            mag = np.hypot(f[:, 0], f[:, 1])
            keep = mag >= min_mag * scale
            vectors[p, m] = keep.sum()
            du, dv = motion[p, m]
            if not keep.any() or (du == 0 and dv == 0):
                continue
            k = np.round(np.arctan2(f[keep, 1], f[keep, 0]) / width).astype(int) % n_dir
            hist = np.bincount(k, weights=mag[keep], minlength=n_dir)
            hist /= hist.sum()
            a = np.arctan2(dv, du) / width
            ref = np.zeros(n_dir)
            ref[int(np.floor(a)) % n_dir] += 1 - (a - np.floor(a))
            ref[(int(np.floor(a)) + 1) % n_dir] += a - np.floor(a)
            dist[p, m] = np.sqrt(max(0.0, 1 - np.sum(np.sqrt(hist * ref))))
    return dist, vectors


def synthetic_boxes(device, regions, motion):
    """ProjectedBoxes holding given regions (P, M, 4) and reference motions (P, M, 2)."""
    P, M = regions.shape[:2]
    flags = np.where((regions[..., 0] < regions[..., 2]) & (regions[..., 1] < regions[..., 3]), 0, 2)
    def buf(a):
        return device.to_device(a) if a.size else device.empty(4)
    return ProjectedBoxes(buf(regions.astype(np.int32)), buf(flags.astype(np.int32)),
                          buf(np.ones((P, M), np.float32)), buf(motion.astype(np.float32)), P, M)


def random_regions(rng, counts, M, width, height):
    """Per target a cluster of overlapping rectangles of varied sizes, some clipped by the image, one
    pixel regions, empty ones (flagged) and some wholly in the background strip."""
    regions = []
    for n in counts:
        cx, cy = rng.uniform(-0.1, 1.1, M) * width, rng.uniform(-0.1, 1.1, M) * height
        w = rng.uniform(1, width / 2, M)
        h = rng.uniform(1, height / 1.5, M)
        x0 = cx[None] + rng.normal(0, 4, (n, M)) - w / 2
        y0 = cy[None] + rng.normal(0, 4, (n, M)) - h / 2
        x1 = x0 + w * rng.uniform(0.8, 1.2, (n, M))
        y1 = y0 + h * rng.uniform(0.8, 1.2, (n, M))
        r = np.stack([x0, y0, x1, y1], axis=-1).round().astype(np.int64)
        r[..., [0, 2]] = np.clip(r[..., [0, 2]], 0, width)
        r[..., [1, 3]] = np.clip(r[..., [1, 3]], 0, height)
        regions.append(r)
    r = np.concatenate(regions) if regions else np.zeros((0, M, 4), np.int64)
    P = len(r)
    if P:
        one = rng.random((P, M)) < 0.05
        px, py = rng.integers(0, width, (P, M)), rng.integers(0, height, (P, M))
        r[one] = np.stack([px, py, px + 1, py + 1], axis=-1)[one]
        r[rng.random((P, M)) < 0.05] = 0  # behind the camera or outside the image: flagged, no region
    empty = (r[..., 0] >= r[..., 2]) | (r[..., 1] >= r[..., 3])
    r[empty] = 0
    return r


def random_labels(rng, T, M, width, height, downscale):
    """An occlusion raster (M, ceil(H / ds), ceil(W / ds)) int32: rectangles of targets 0..T-1 painted
    over -1, some overlapping, one of an index beyond the targets'."""
    cy, cx = -(-height // downscale), -(-width // downscale)
    labels = np.full((M, cy, cx), -1, np.int32)
    for m in range(M):
        for t in list(range(T)) * 2 + [T + 3]:
            x0, y0 = rng.integers(0, cx), rng.integers(0, cy)
            labels[m, y0:y0 + rng.integers(1, cy), x0:x0 + rng.integers(1, max(2, cx // 2))] = t
    return labels


def run_case(device, rng, *, counts, M, width, height, stride, hs_bins=(10, 10), flow_scale=0.5, n_dir=8,
             min_mag=0.3, workspace_bytes=None, no_bin=255, dtype=np.uint8, labels_downscale=None):
    hsv, mask, bins = random_frames(rng, M, width, height, hs_bins, no_bin, dtype)
    fw, fh = max(1, round(width * flow_scale)), max(1, round(height * flow_scale))
    flow = random_flow(rng, M, fw, fh, n_dir, min_mag)
    regions = random_regions(rng, counts, M, width, height)
    P = len(regions)
    motion = rng.normal(0, 3, (P, M, 2))
    motion[rng.random((P, M)) < 0.05] = 0.0
    NB = hs_bins[0] * hs_bins[1]
    refs = rng.random((len(counts), M, NB)) ** 4
    # appearance models use part of the bins (the integrals count only those): 0-90 % of bins empty
    refs[rng.random(refs.shape) < rng.uniform(0, 0.9, (len(counts), M, 1))] = 0.0
    if len(counts):
        refs[0, 0] = 0.0  # no appearance model yet in this view
    kwargs = {} if workspace_bytes is None else {"workspace_bytes": workspace_bytes}
    lik = HypothesisLikelihood(device, M, width, height, hs_bins=hs_bins, pixel_stride=stride,
                               flow_direction_bins=n_dir, flow_min_magnitude_px=min_mag, no_bin=no_bin,
                               bin_dtype=dtype, flow_scale=flow_scale, flow_size=(fw, fh), **kwargs)
    boxes = synthetic_boxes(device, regions, motion)
    labels, others, masked = None, None, None
    if labels_downscale is not None:
        T = len(counts)
        labels = random_labels(rng, T, M, width, height, labels_downscale)
        masked = (rng.random((T, T)) < 0.8) & ~np.eye(T, dtype=bool)
        others = (device.to_device(labels), labels_downscale, masked)
    got = lik.compute(boxes, counts, device.to_device(bins), refs, device.to_device(flow), others=others)
    ref_c, ref_px = reference_colour(hsv, mask, regions, refs, counts, hs_bins, stride, labels,
                                     labels_downscale or 1, masked)
    if labels is not None:  # the raster changes the answer
        plain, _ = reference_colour(hsv, mask, regions, refs, counts, hs_bins, stride)
        assert np.mean(np.abs(plain - ref_c) > 1e-3) > 0.1
    motion32 = motion.astype(np.float32).astype(np.float64)
    ref_f, ref_n = reference_flow(flow, regions, motion32, flow_scale, n_dir, min_mag)
    np.testing.assert_array_equal(got.colour_pixels, ref_px)
    np.testing.assert_allclose(got.colour, ref_c, atol=1e-4, rtol=0)
    np.testing.assert_array_equal(got.flow_vectors, ref_n)
    np.testing.assert_allclose(got.flow, ref_f, atol=1e-4, rtol=0)
    return got, regions


def test_every_pixel_matches_opencv_on_odd_sized_images(device, rng):
    got, regions = run_case(device, rng, counts=[40, 25, 35], M=3, width=161, height=119, stride=1)
    empty = (regions[..., 0] >= regions[..., 2])
    # the scene covers every case the tracker meets
    assert empty.any() and (got.colour_pixels == 0).sum() > empty.sum()
    assert (got.colour < 0.999).sum() > 100 and (got.flow < 0.999).sum() > 100
    assert ((regions[..., 2] - regions[..., 0] == 1) & (regions[..., 3] - regions[..., 1] == 1)).any()
    np.testing.assert_array_equal(got.colour[empty], 1.0)


@pytest.mark.parametrize("stride", [2, 3])
def test_subsampled_histograms_match_opencv_on_the_same_samples(device, rng, stride):
    run_case(device, rng, counts=[30, 30], M=2, width=153, height=101, stride=stride, flow_scale=0.3)


def test_many_targets_with_few_hypotheses_each(device, rng):
    run_case(device, rng, counts=[3] * 40, M=2, width=91, height=67, stride=1)


@pytest.mark.parametrize("stride", [1, 3])
def test_tiles_split_over_several_launches_give_the_same_result(device, rng, stride):
    # a workspace of a few rows forces row bands and batches, exercising the accumulation path
    run_case(device, rng, counts=[30, 20], M=2, width=97, height=83, stride=stride, workspace_bytes=70_000)


def test_uint16_bins_many_bins_custom_no_bin_and_flow_at_full_scale(device, rng):
    run_case(device, rng, counts=[25, 0, 15], M=1, width=77, height=65, stride=1, hs_bins=(20, 18),
             flow_scale=1.0, n_dir=12, min_mag=0.5, no_bin=65535, dtype=np.uint16)


@pytest.mark.parametrize("stride, downscale", [(1, 4), (3, 2), (2, 5)])
def test_pixels_of_other_targets_in_the_occlusion_raster_are_left_out(device, rng, stride, downscale):
    # downscales that divide neither the image size nor the stride; tiles split over launches
    run_case(device, rng, counts=[30, 25, 20], M=2, width=133, height=97, stride=stride,
             labels_downscale=downscale, workspace_bytes=90_000)


def test_identical_region_and_reference_give_zero_distance(device, rng):
    M, width, height = 1, 121, 91
    hsv, mask, bins = random_frames(rng, M, width, height, (10, 10))
    region = np.array([[[30, 10, 110, 80]]])
    ref, _ = reference_colour(hsv, mask, region, np.ones((1, 1, 100)), [1], (10, 10), 1)
    hist = cv2.calcHist([np.ascontiguousarray(hsv[0, 10:80, 30:110])], [0, 1],
                        np.ascontiguousarray(mask[0, 10:80, 30:110]), [10, 10], [0, 180, 0, 256])
    lik = HypothesisLikelihood(device, M, width, height, pixel_stride=1)
    got = lik.compute(synthetic_boxes(device, region, np.zeros((1, 1, 2))), [1], device.to_device(bins),
                      hist.reshape(1, 1, 100))
    assert got.colour[0, 0] < 1e-3  # the cancellation-free form keeps ~0 where 1 - sum would not
    np.testing.assert_array_equal(got.flow, 1.0)  # no flow field given


def test_projected_hypotheses_behind_and_outside_cameras(device, rng):
    width, height = 131, 97
    cameras = [random_camera(rng, 5, width, height) for _ in range(2)]
    targets = np.array([[3.0, 3.0, 0.0], [1.0, 5.0, 0.0]])
    counts = [60, 60]
    particles = np.repeat(targets, counts, axis=0) + rng.normal(0, 0.1, (120, 3)) * [1, 1, 0]
    particles[:5] = cameras[0].centre + [0, 0, -0.5]   # a box around the camera: behind it
    particles[5:10] = [40.0, 40.0, 0.0]                 # far outside every view
    boxes = BoxProjector(device, cameras, (0.2, 0.3, 1.8)).project(particles, rng.normal(0, 1, (120, 3)), 0.04)
    host = boxes.read(device.queue)
    assert (host["flags"][:5, 0] == 1).all() and (host["flags"][5:10] == 2).all()
    hsv, mask, bins = random_frames(rng, 2, width, height, (10, 10))
    flow = random_flow(rng, 2, 66, 49, 8, 0.3)
    refs = rng.random((2, 2, 100))
    lik = HypothesisLikelihood(device, 2, width, height, pixel_stride=1, flow_scale=0.5, flow_size=(66, 49))
    got = lik.compute(boxes, counts, device.to_device(bins), refs, device.to_device(flow))
    ref_c, ref_px = reference_colour(hsv, mask, host["regions"], refs, counts, (10, 10), 1)
    ref_f, ref_n = reference_flow(flow, host["regions"], host["motion_px"].astype(np.float64), 0.5, 8, 0.3)
    np.testing.assert_allclose(got.colour, ref_c, atol=1e-4, rtol=0)
    np.testing.assert_array_equal(got.colour_pixels, ref_px)
    np.testing.assert_allclose(got.flow, ref_f, atol=1e-4, rtol=0)
    np.testing.assert_array_equal(got.flow_vectors, ref_n)
    np.testing.assert_array_equal(got.colour[:10, :1], 1.0)
    assert (got.colour < 0.999).sum() > 50


def test_zero_targets_and_zero_hypotheses(device, rng):
    lik = HypothesisLikelihood(device, 2, 64, 48)
    bins = device.to_device(np.full((2, 48, 64), 255, np.uint8))
    got = lik.compute(synthetic_boxes(device, np.zeros((0, 2, 4), np.int64), np.zeros((0, 2, 2))), [], bins,
                      np.zeros((0, 2, 100)))
    assert got.colour.shape == (0, 2) and got.flow_vectors.shape == (0, 2)


def test_bad_inputs_raise_clear_errors(device, rng):
    lik = HypothesisLikelihood(device, 2, 64, 48)
    boxes = synthetic_boxes(device, np.tile([[[1, 1, 9, 9]]], (3, 2, 1)), np.zeros((3, 2, 2)))
    bins = device.to_device(np.zeros((2, 48, 64), np.uint8))
    with pytest.raises(ValueError, match="sum to the 3 hypotheses"):
        lik.compute(boxes, [2], bins, np.ones((1, 2, 100)))
    with pytest.raises(ValueError, match=r"references must be \(T, M, bins\)"):
        lik.compute(boxes, [3], bins, np.ones((1, 2, 99)))
    with pytest.raises(ValueError, match="bins buffer holds"):
        lik.compute(boxes, [3], device.to_device(np.zeros(10, np.uint8)), np.ones((1, 2, 100)))
    with pytest.raises(ValueError, match="do not fit uint8"):
        HypothesisLikelihood(device, 1, 10, 10, hs_bins=(16, 16))
    labels = device.to_device(np.zeros((2, 12, 16), np.int32))  # 4 pixels per cell
    with pytest.raises(ValueError, match="downscale must be >= 1"):
        lik.compute(boxes, [3], bins, np.ones((1, 2, 100)), others=(labels, 0, np.zeros((1, 1), bool)))
    with pytest.raises(ValueError, match="labels buffer holds"):
        lik.compute(boxes, [3], bins, np.ones((1, 2, 100)), others=(labels, 2, np.zeros((1, 1), bool)))
    with pytest.raises(ValueError, match=r"masked must be \(T, T\)"):
        lik.compute(boxes, [3], bins, np.ones((1, 2, 100)), others=(labels, 4, np.zeros((2, 2), bool)))


def test_counts_stay_exact_past_16_bits(device, rng):
    """Windows over 65536 cells (16-bit prefix sums wrap) and a region over 65536 cells (32-bit
    counts): both must agree with OpenCV."""
    M, width, height = 1, 401, 301
    hsv, mask, bins = random_frames(rng, M, width, height, (10, 10))
    mask[:] = 255  # every pixel foreground: the largest counts
    hl, sl = opencv_bin_lut(10, H_RANGE), opencv_bin_lut(10, S_RANGE)
    bins = (hl[hsv[..., 0]] * 10 + sl[hsv[..., 1]]).astype(np.uint8)
    lik = HypothesisLikelihood(device, M, width, height, pixel_stride=1)
    halves = np.array([[[0, 0, 200, 300]], [[200, 0, 401, 301]]])
    whole = np.array([[[0, 0, 401, 301]]])
    for regions, counts, wrap in ((halves, [2], 1), (np.concatenate([halves, whole]), [2, 1], 0)):
        refs = rng.random((len(counts), M, 100))
        got = lik.compute(synthetic_boxes(device, regions, np.zeros(regions.shape[:2] + (2,))), counts,
                          device.to_device(bins), refs)
        assert lik._wrap == wrap
        ref_c, ref_px = reference_colour(hsv, mask, regions, refs, counts, (10, 10), 1)
        np.testing.assert_array_equal(got.colour_pixels, ref_px)
        np.testing.assert_allclose(got.colour, ref_c, atol=1e-4, rtol=0)


@pytest.mark.parametrize("stride, workspace, downscale", [(1, None, None), (2, 150_000, None), (1, None, 3),
                                                         (3, None, 1)])
def test_region_histograms_match_calchist(device, rng, stride, workspace, downscale):
    """With a raster (``downscale``), the pixels whose cell shows a target that the region's own
    target masks are left out, as for the likelihoods (appearance models taken in a group)."""
    M, width, height, counts = 2, 113, 87, [20, 15, 0]
    hsv, mask, bins = random_frames(rng, M, width, height, (10, 10))
    regions = random_regions(rng, counts, M, width, height)
    kwargs = {} if workspace is None else {"workspace_bytes": workspace}
    lik = HypothesisLikelihood(device, M, width, height, pixel_stride=stride, **kwargs)
    others, labels = None, None
    if downscale is not None:
        labels = random_labels(rng, len(counts), M, width, height, downscale)
        masked = (rng.random((3, 3)) < 0.7) & ~np.eye(3, dtype=bool)
        others = (device.to_device(labels), downscale, masked)
    got = lik.region_histograms(synthetic_boxes(device, regions, np.zeros(regions.shape[:2] + (2,))), counts,
                                device.to_device(bins), others=others)
    target_of = np.repeat(np.arange(len(counts)), counts)
    left_out = 0
    for p in range(len(regions)):
        for m in range(M):
            x0, y0, x1, y1 = regions[p, m]
            gx0, gy0 = -(-x0 // stride) * stride, -(-y0 // stride) * stride
            crop = np.ascontiguousarray(hsv[m, gy0:y1:stride, gx0:x1:stride])
            if crop.size == 0:
                assert not got[p, m].any()
                continue
            cmask = np.ascontiguousarray(mask[m, gy0:y1:stride, gx0:x1:stride])
            if labels is not None:
                ys, xs = np.arange(gy0, y1, stride) // downscale, np.arange(gx0, x1, stride) // downscale
                shown = labels[m][ys[:, None], xs[None, :]]
                out = (shown >= 0) & (shown < 3) & masked[target_of[p]][np.clip(shown, 0, 2)]
                left_out += int(np.sum(out & (cmask > 0)))
                cmask[out] = 0
            hist = cv2.calcHist([crop], [0, 1], cmask, [10, 10], [0, 180, 0, 256])
            np.testing.assert_array_equal(got[p, m], hist.ravel().astype(np.int32))
    assert labels is None or left_out > 100  # the raster changes the answer
