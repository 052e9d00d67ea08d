"""TV-L1 flow kernels against the numpy reference of the same scheme, against exact motion, and on
Middlebury pairs with ground truth."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

import reference.tvl1 as ref
from mhtrack.config import Config, with_value
from mhtrack.flowio import endpoint_error, known_mask, read_flo
from mhtrack.ops.tvl1 import PRESETS, TVL1Flow, TVL1Params, level_sizes, params_from_config

SHORT = TVL1Params(scales=2, warps=2, inner_iterations=6, outer_iterations=2, epsilon=1e-12)


def texture(rng, h, w, sigma=1.5):
    """A smooth random grey texture (float32, 0..255)."""
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), sigma)
    img -= img.min()
    return (img * (255.0 / img.max())).astype(np.float32)


def shifted_pair(rng, h, w, dx, dy):
    """Frames (uint8) of a texture moving by (dx, dy) px: frame1(x) = frame0(x - d)."""
    big = texture(rng, h + 16, w + 16)
    m = np.float32([[1, 0, -dx], [0, 1, -dy]])  # with WARP_INVERSE_MAP: moved(x) = big(x - d)
    moved = cv2.warpAffine(big, m, (w + 16, h + 16), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
    crop = (slice(8, 8 + h), slice(8, 8 + w))
    return np.rint(big[crop]).astype(np.uint8), np.rint(np.clip(moved[crop], 0, 255)).astype(np.uint8)


def ref_flow(f0, f1, params):
    stats = {}
    flow = ref.tvl1(f0.astype(np.float32), f1.astype(np.float32), params, stats)
    return flow, stats["iterations"]


@pytest.mark.parametrize("h, w, median", [(37, 53, 5), (29, 41, 3), (24, 17, 1), (7, 5, 5)])
def test_matches_numpy_reference(device, rng, h, w, median):
    params = TVL1Params(**{**vars(SHORT), "median_filter": median})
    f0, f1 = shifted_pair(rng, h, w, 1.3, -0.6)
    expected, iterations = ref_flow(f0, f1, params)
    flow = TVL1Flow(device, 1, h, w, params)
    got = flow.compute_pair(f0[None], f1[None])[0]
    assert got.shape == (h, w, 2) and got.dtype == np.float32
    assert np.abs(expected).max() > 0.5
    np.testing.assert_allclose(got, expected, atol=2e-3, rtol=0)
    assert flow.iterations()[0] == iterations


def test_three_cameras_in_one_launch_match_each_alone(device, rng):
    h, w = 31, 45
    pairs = [shifted_pair(rng, h, w, 0.5, 0.25), shifted_pair(rng, h, w, -1.5, 1.0),
             shifted_pair(rng, h, w, 0.0, -2.5)]
    params = TVL1Params(scales=2, warps=2, inner_iterations=10, outer_iterations=3, epsilon=0.02)
    together = TVL1Flow(device, 3, h, w, params)
    got = together.compute_pair(np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
    counts = together.iterations()
    for k, (f0, f1) in enumerate(pairs):
        expected, iterations = ref_flow(f0, f1, params)
        # Stopping on epsilon is per camera: each stops when the reference does.
        assert counts[k] == iterations, k
        np.testing.assert_allclose(got[k], expected, atol=2e-3, rtol=0)
    assert len(set(counts.tolist())) > 1  # the cameras did converge at different times


def test_float_input_is_taken_as_zero_to_one(device, rng):
    h, w = 27, 35
    f0, f1 = shifted_pair(rng, h, w, 0.7, 0.3)
    a = TVL1Flow(device, 1, h, w, SHORT).compute_pair(f0[None], f1[None])
    b = TVL1Flow(device, 1, h, w, SHORT, input_dtype=np.float32).compute_pair(
        (f0[None] / np.float32(255)).astype(np.float32), (f1[None] / np.float32(255)).astype(np.float32))
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_frames_are_kept_between_pushes(device, rng):
    """Pushing frame t+1 reuses frame t's pyramid as the first image."""
    h, w = 33, 47
    big = texture(rng, h + 16, w + 16)
    frames = [np.rint(cv2.warpAffine(big, np.float32([[1, 0, -0.8 * t], [0, 1, 0.4 * t]]), big.shape[::-1],
                                     flags=cv2.INTER_CUBIC)[8:8 + h, 8:8 + w]).astype(np.uint8) for t in range(3)]
    flow = TVL1Flow(device, 1, h, w, SHORT)
    flow.push(frames[0][None])
    flow.push(frames[1][None])
    flow.compute()
    flow.push(device.to_device(frames[2][None]))  # a device buffer, as the pre-processing leaves it
    flow.compute()
    np.testing.assert_allclose(flow.read()[0], ref_flow(frames[1], frames[2], SHORT)[0], atol=2e-3)


@pytest.mark.parametrize("dx, dy", [(0.35, -0.6), (1.7, 0.45)])
def test_subpixel_translation(device, rng, dx, dy):
    h, w = 61, 83
    f0, f1 = shifted_pair(rng, h, w, dx, dy)
    got = TVL1Flow(device, 1, h, w, PRESETS["opencv"]).compute_pair(f0[None], f1[None])[0]
    inner = got[6:-6, 6:-6]
    epe = np.hypot(inner[..., 0] - dx, inner[..., 1] - dy).mean()
    assert epe < 0.1, epe


def test_rotation(device, rng):
    h, w = 81, 81
    big = texture(rng, h, w, sigma=2.0)
    angle = 3.0
    rot = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, 1.0)
    moved = cv2.warpAffine(big, rot, (w, h), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
    # frame1(x) = frame0(R x): the flow maps x to R^-1 x.
    inv = cv2.invertAffineTransform(rot)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = np.stack([inv[0, 0] * xs + inv[0, 1] * ys + inv[0, 2] - xs,
                      inv[1, 0] * xs + inv[1, 1] * ys + inv[1, 2] - ys], axis=-1)
    f0 = np.rint(big).astype(np.uint8)
    f1 = np.rint(np.clip(moved, 0, 255)).astype(np.uint8)
    got = TVL1Flow(device, 1, h, w, PRESETS["opencv"]).compute_pair(f0[None], f1[None])[0]
    margin = (slice(10, -10), slice(10, -10))
    assert np.abs(truth[margin]).max() > 1.5
    epe = np.hypot(*(got[margin] - truth[margin]).transpose(2, 0, 1)).mean()
    assert epe < 0.1, epe


def _middlebury(shared_data, seq, scale):
    root = shared_data / "middlebury_flow_other" / seq
    if not (root / "flow10.flo").is_file():
        pytest.skip(f"Middlebury {seq} not found at {root}")
    f0 = cv2.imread(str(root / "frame10.png"), cv2.IMREAD_GRAYSCALE)
    f1 = cv2.imread(str(root / "frame11.png"), cv2.IMREAD_GRAYSCALE)
    gt = read_flo(root / "flow10.flo")
    size = (int(round(f0.shape[1] * scale)), int(round(f0.shape[0] * scale)))
    f0 = cv2.resize(f0, size, interpolation=cv2.INTER_AREA)
    f1 = cv2.resize(f1, size, interpolation=cv2.INTER_AREA)
    gt = cv2.resize(gt, size, interpolation=cv2.INTER_NEAREST)
    unknown = ~known_mask(gt)  # before scaling: scaled markers could fall under the 1e9 threshold
    gt *= np.float32(scale)
    gt[unknown] = np.nan
    return f0, f1, gt


# Quarter-size pairs keep the test quick; the full-size comparison with OpenCV is bench_tvl1's.
# EPE measured with the opencv preset: RubberWhale 0.159, Venus 0.144, Urban2 0.223 px (zero flow:
# 0.314, 0.954, 2.079 px).
@pytest.mark.parametrize("seq, bound, ratio", [("RubberWhale", 0.18, 0.6), ("Venus", 0.17, 0.2),
                                               ("Urban2", 0.27, 0.15)])
def test_middlebury_quarter_size(device, shared_data, seq, bound, ratio):
    f0, f1, gt = _middlebury(shared_data, seq, 0.25)
    h, w = f0.shape
    flow = TVL1Flow(device, 1, h, w, PRESETS["opencv"])
    got = flow.compute_pair(f0[None], f1[None])[0]
    zero = endpoint_error(np.zeros_like(gt), gt)
    epe = endpoint_error(got, gt)
    assert epe < bound and epe < ratio * zero, (epe, zero)


def test_image_scale_and_full_resolution_read(device, rng):
    h, w = 64, 90
    f0, f1 = shifted_pair(rng, h, w, 1.2, -0.8)
    flow = TVL1Flow(device, 1, h, w, PRESETS["opencv"], image_scale=0.5)
    half = flow.compute_pair(f0[None], f1[None])
    assert half.shape == (1, 32, 45, 2)
    np.testing.assert_allclose(np.median(half[0, 4:-4, 4:-4], axis=(0, 1)), [0.6, -0.4], atol=0.05)
    full = flow.read(full_resolution=True)
    assert full.shape == (1, h, w, 2)
    np.testing.assert_allclose(np.median(full[0, 8:-8, 8:-8], axis=(0, 1)), [1.2, -0.8], atol=0.1)


def test_pyramid_sizes_follow_opencv():
    for h, w, step in ((480, 752, 0.8), (388, 584, 0.8), (240, 376, 0.5), (97, 146, 0.7)):
        expected = [(h, w)]
        for _ in range(4):  # OpenCV's pyramid: cv::resize by the step, stopping under 16 px
            nh, nw = cv2.resize(np.zeros(expected[-1], np.float32), None, fx=step, fy=step).shape
            if nh < 16 or nw < 16:
                break
            expected.append((nh, nw))
        assert level_sizes(h, w, 5, step) == expected
    assert level_sizes(40, 30, 5, 0.5) == [(40, 30)]


def test_presets_and_custom_from_config():
    assert params_from_config(Config().flow) == PRESETS["realtime"]
    cfg = with_value(Config(), "flow.preset", "opencv")
    assert params_from_config(cfg.flow) == TVL1Params(0.25, 0.15, 0.3, 5, 0.8, 5, 0.01, 30, 10, 5)
    cfg = with_value(with_value(Config(), "flow.preset", "custom"), "flow.warps", 7)
    custom = params_from_config(cfg.flow)
    assert custom.warps == 7 and custom.lambda_ == cfg.flow.lambda_


def test_bad_input_is_refused_clearly(device):
    flow = TVL1Flow(device, 2, 20, 30, SHORT)
    with pytest.raises(ValueError, match=r"expected grey images of shape \(2, 20, 30\) and dtype uint8"):
        flow.push(np.zeros((1, 20, 30), np.uint8))
    with pytest.raises(ValueError, match="dtype uint8"):
        flow.push(np.zeros((2, 20, 30), np.float64))
    with pytest.raises(ValueError, match="the device buffer holds 10 bytes, expected 1200"):
        flow.push(device.empty(10))
    with pytest.raises(RuntimeError, match="push two frame sets"):
        flow.compute()
    with pytest.raises(ValueError, match="too small"):
        TVL1Flow(device, 1, 2, 40, SHORT)
    with pytest.raises(ValueError, match="median_filter must be 1, 3 or 5"):
        TVL1Flow(device, 1, 20, 20, TVL1Params(median_filter=7))


@pytest.mark.slow
def test_cli_writes_flo_and_picture(tmp_path, rng):
    f0, f1 = shifted_pair(rng, 48, 64, 1.0, 0.5)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), f0)
    cv2.imwrite(str(b), f1)
    out, vis = tmp_path / "f.flo", tmp_path / "f.png"
    run = subprocess.run([sys.executable, "-m", "mhtrack", "flow", str(a), str(b), "--out", str(out),
                          "--vis", str(vis), "--preset", "realtime"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    flow = read_flo(out)
    assert flow.shape == (48, 64, 2)
    np.testing.assert_allclose(np.median(flow[6:-6, 6:-6], axis=(0, 1)), [1.0, 0.5], atol=0.1)
    assert cv2.imread(str(vis)).shape == (48, 64, 3)

    cv2.imwrite(str(b), f1[:40])
    run = subprocess.run([sys.executable, "-m", "mhtrack", "flow", str(a), str(b), "--out", str(out)],
                         capture_output=True, text=True)
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.strip() == f"mhtrack flow: the frames differ in size: {a} is 64x48, {b} is 64x40"
    run = subprocess.run([sys.executable, "-m", "mhtrack", "flow", str(tmp_path / "none.png"), str(b),
                          "--out", str(out)], capture_output=True, text=True)
    assert run.returncode == 2 and "none.png: no such file" in run.stderr


@pytest.mark.parametrize("size", [5, 3])
def test_median_kernel_matches_numpy_at_awkward_sizes(device, rng, size):
    """The median networks, lane by lane, with the edge repeated, for two cameras and ties."""
    import pyopencl as cl
    for h, w in [(17, 19), (20, 8), (16, 25)]:
        flow = TVL1Flow(device, 2, h, w, TVL1Params(median_filter=size, scales=1))
        level = flow._levels[0]
        u = rng.normal(size=(2, 2, h, w)).astype(np.float32)
        u[0, 0, :, :4] = np.round(u[0, 0, :, :4])
        padded = np.zeros((2, 2, h + 4, level.pitch), np.float32)
        padded[:, :, 2:2 + h, 2:2 + w] = u
        cl.enqueue_copy(device.queue, level.u_a, padded)
        cl.enqueue_fill_buffer(device.queue, flow._state, np.int32(0), 0, 2 * 16)
        flow._run_vec(flow._k_median, w, h, level.u_a, level.u_b, flow._state, np.int32(w), np.int32(h),
                      np.int32(level.pitch))
        out = np.empty_like(padded)
        cl.enqueue_copy(device.queue, out, level.u_b)
        expected = np.stack([np.stack([ref.median(u[c, k], size) for k in range(2)]) for c in range(2)])
        np.testing.assert_array_equal(out[:, :, 2:2 + h, 2:2 + w], expected)
