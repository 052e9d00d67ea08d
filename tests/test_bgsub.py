"""bgsub kernel against the numpy MOG2 reference, OpenCV's MOG2, cv2.cvtColor and numpy histograms."""

import cv2
import numpy as np
import pytest

from mhtrack.config import BackgroundConfig
from mhtrack.ops.bgsub import BackgroundSubtractor, BgsubParams, hsv_tables, learning_rate
from reference.mog2 import Mog2Reference, hs_bin_of, v_histogram


def scene_video(rng, cameras, height, width, frames):
    """A random static background with sensor noise, darkened patches (shadow-like), random
    bright objects and a few pixels of pure noise: every branch of the update is exercised."""
    background = rng.integers(0, 256, (cameras, height, width, 3)).astype(np.float64)
    for _ in range(frames):
        frame = background + rng.normal(0, 3, background.shape)
        dark = rng.random((cameras, height, width, 1)) < 0.08
        frame = np.where(dark, frame * rng.uniform(0.4, 0.9), frame)
        obj = rng.random((cameras, height, width, 1)) < 0.08
        frame = np.where(obj, rng.integers(0, 256, background.shape), frame)
        yield np.clip(np.rint(frame), 0, 255).astype(np.uint8)


def model_of(ref: Mog2Reference, shape):
    return {"weight": ref.weight.reshape(*shape, -1), "mean": ref.mean.reshape(*shape, -1, 3),
            "variance": ref.variance.reshape(*shape, -1), "modes_used": ref.modes_used.reshape(shape)}


def assert_models_close(ours, ref, atol):
    """modes_used equal; the used modes' parameters within ``atol``."""
    np.testing.assert_array_equal(ours["modes_used"], ref["modes_used"])
    used = np.arange(ours["weight"].shape[-1]) < ours["modes_used"][..., None]
    for key in ("weight", "variance"):
        np.testing.assert_allclose(ours[key][used], ref[key][used], rtol=0, atol=atol, err_msg=key)
    np.testing.assert_allclose(ours["mean"][used], ref["mean"][used], rtol=0, atol=atol, err_msg="mean")


@pytest.mark.parametrize("storage, modes, shadows, per_item", [
    ("float32", 5, True, 8), ("float32", 3, False, 8), ("float16", 4, True, 8), ("float32", 5, True, 1),
    ("float16", 2, False, 1)])
@pytest.mark.slow
def test_matches_numpy_reference_over_200_frames(device, rng, storage, modes, shadows, per_item):
    """Both code paths (8 pixels per work-item for CPUs, 1 for GPUs; whole work-groups and the
    tail launch: 891 pixels a camera) and both storage precisions."""
    cams, h, w = 2, 27, 33
    cfg = BackgroundConfig(modes=modes, detect_shadows=shadows, history=60, learning_rate=0.0)
    ours = BackgroundSubtractor(device, cams, h, w, cfg, storage=storage, pixels_per_item=per_item)
    ref = Mog2Reference(cams * h * w, modes, shadows, storage=storage)
    agree = []
    for frame in scene_video(rng, cams, h, w, 200):
        alpha = ours.apply(frame)
        expected = ref.apply(frame.reshape(-1, 3), BgsubParams.make(cfg, alpha)).reshape(cams, h, w)
        agree.append(np.mean(ours.read_mask() == expected))
    assert min(agree) >= 0.999, f"worst frame agreement {min(agree):.4f}"
    assert_models_close(ours.read_model(), model_of(ref, (cams, h, w)), atol=1e-4)
    assert np.any(expected == 255) and np.any(expected == 0)
    if shadows:
        assert np.any(expected == 127)


@pytest.mark.parametrize("modes, shadows", [(3, False), (5, True)])
def test_agrees_with_opencv_mog2(device, rng, modes, shadows):
    cams, h, w = 3, 31, 45
    cfg = BackgroundConfig(modes=modes, detect_shadows=shadows, history=80, learning_rate=0.0)
    ours = BackgroundSubtractor(device, cams, h, w, cfg)
    cv = []
    for _ in range(cams):
        s = cv2.createBackgroundSubtractorMOG2(history=cfg.history, varThreshold=cfg.var_threshold,
                                               detectShadows=shadows)
        s.setNMixtures(modes)
        cv.append(s)
    agree = []
    for t, frame in enumerate(scene_video(rng, cams, h, w, 120)):
        ours.apply(frame)
        expected = np.stack([cv[c].apply(frame[c]) for c in range(cams)])
        if t >= 20:  # after warm-up
            agree.append(np.mean(ours.read_mask() == expected))
    assert np.mean(agree) >= 0.97 and min(agree) >= 0.97, f"mean {np.mean(agree):.4f}, worst {min(agree):.4f}"


@pytest.mark.parametrize("cams, h, w, per_item", [(1, 41, 53, 8), (8, 23, 29, 8), (8, 5, 7, 1), (1, 41, 53, 1),
                                                   (2, 24, 32, 8)])
def test_one_and_eight_cameras_match_reference(device, rng, cams, h, w, per_item):
    cfg = BackgroundConfig(modes=4, detect_shadows=True, history=40)
    ours = BackgroundSubtractor(device, cams, h, w, cfg, pixels_per_item=per_item)
    ref = Mog2Reference(cams * h * w, cfg.modes, True)
    for frame in scene_video(rng, cams, h, w, 40):
        alpha = ours.apply(frame)
        expected = ref.apply(frame.reshape(-1, 3), BgsubParams.make(cfg, alpha)).reshape(cams, h, w)
        assert np.mean(ours.read_mask() == expected) >= 0.999
    assert_models_close(ours.read_model(), model_of(ref, (cams, h, w)), atol=1e-4)


@pytest.mark.parametrize("cams, h, w", [(1, 37, 53), (8, 5, 7), (2, 1, 1), (3, 32, 40)])
def test_hsv_bins_grey_and_histogram(device, rng, cams, h, w):
    cfg = BackgroundConfig(hs_bins=(10, 7), detect_shadows=False)
    v_bins = 13
    ours = BackgroundSubtractor(device, cams, h, w, cfg, v_bins=v_bins)
    for frame in scene_video(rng, cams, h, w, 6):
        ours.apply(frame)
    mask, bins = ours.read_mask(), ours.read_hs_bin()
    hsv = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2HSV) for f in frame])
    expected = np.where(mask == 255, hs_bin_of(hsv, 10, 7), -1)
    np.testing.assert_array_equal(bins, expected)
    np.testing.assert_array_equal(ours.read_grey(), np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frame]))
    np.testing.assert_array_equal(ours.read_v_histogram(), np.stack([v_histogram(f, v_bins) for f in frame]))


def test_hsv_of_every_colour_class(device, rng):
    """Greys, pure hues, ties between channels and random colours, against cv2; both histogram
    strategies (fused with local atomics for GPUs, a separate kernel for CPUs) give the same counts."""
    values = np.arange(256)
    special = [np.stack([values, values, values], -1), np.stack([values, 0 * values, 0 * values], -1),
               np.stack([0 * values, values, 0 * values], -1), np.stack([0 * values, 0 * values, values], -1),
               np.stack([values, values, 255 - values], -1), np.stack([255 - values, values, values], -1),
               np.stack([values, 255 - values, values], -1), rng.integers(0, 256, (4 * 256 + 51, 3))]
    pixels = np.concatenate(special).astype(np.uint8)
    w = 61  # 47 x 61 pixels: whole work-groups and a tail, in both code paths
    frame = pixels.reshape(1, -1, w, 3)
    cfg = BackgroundConfig(hs_bins=(18, 16), detect_shadows=False)
    ours = BackgroundSubtractor(device, 1, frame.shape[1], w, cfg, v_bins=256)
    ours.apply(frame)  # first frame: every pixel is foreground
    assert np.all(ours.read_mask() == 255)
    hsv = cv2.cvtColor(frame[0], cv2.COLOR_BGR2HSV)
    np.testing.assert_array_equal(ours.read_hs_bin()[0], hs_bin_of(hsv, 18, 16))
    hist = ours.read_v_histogram()
    other = BackgroundSubtractor(device, 1, frame.shape[1], w, cfg, v_bins=256,
                                 fused_histogram=not ours.fused_histogram, pixels_per_item=1)
    other.apply(frame)
    np.testing.assert_array_equal(other.read_v_histogram(), hist)
    np.testing.assert_array_equal(hist[0], v_histogram(frame[0], 256))


@pytest.mark.slow
def test_hsv_tables_reproduce_cv2_on_all_colours():
    """The fixed-point formula the kernel uses, over all 2^24 colours (in slices of 2^20), against
    cv2."""
    t = hsv_tables()
    rest = np.arange(1 << 16, dtype=np.int32)
    for b0 in range(0, 256, 16):
        b = np.repeat(np.arange(b0, b0 + 16, dtype=np.int32), 1 << 16)
        g, r = np.tile(rest >> 8, 16), np.tile(rest & 255, 16)
        img = np.stack([b, g, r], -1).astype(np.uint8).reshape(1024, 1024, 3)
        expected = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).reshape(-1, 3)
        vmax = np.maximum(np.maximum(b, g), r)
        diff = vmax - np.minimum(np.minimum(b, g), r)
        vr, vg = np.where(vmax == r, -1, 0), np.where(vmax == g, -1, 0)
        s = (diff * t[vmax] + 2048) >> 12
        h = (vr & (g - b)) + (~vr & ((vg & (b - r + 2 * diff)) + (~vg & (r - g + 4 * diff))))
        h = (h * t[256 + diff] + 2048) >> 12
        h = np.where(h < 0, h + 180, h)
        np.testing.assert_array_equal(h, expected[:, 0])
        np.testing.assert_array_equal(s, expected[:, 1])


def test_reinitialise_changes_exactly_the_masked_pixels(device, rng):
    cams, h, w = 2, 19, 23
    cfg = BackgroundConfig(modes=4)
    ours = BackgroundSubtractor(device, cams, h, w, cfg)
    video = list(scene_video(rng, cams, h, w, 31))
    for frame in video[:30]:
        ours.apply(frame)
    before = ours.read_model()
    assert np.any(before["modes_used"] > 1)
    reinit = rng.random((cams, h, w)) < 0.3
    ours.reinitialise(video[30], reinit)
    after = ours.read_model()
    keep = ~reinit
    for key in ("weight", "mean", "variance", "modes_used"):
        np.testing.assert_array_equal(after[key][keep], before[key][keep], err_msg=key)
    assert np.all(after["modes_used"][reinit] == 1)
    np.testing.assert_array_equal(after["weight"][reinit][:, 0], 1.0)
    np.testing.assert_array_equal(after["mean"][reinit][:, 0], video[30][reinit].astype(np.float32))
    np.testing.assert_array_equal(after["variance"][reinit][:, 0], np.float32(cfg.var_init))
    np.testing.assert_array_equal(after["weight"][reinit][:, 1:], 0.0)
    # the next frame classifies a re-initialised pixel that did not change as background
    ours.apply(video[30])
    assert np.all(ours.read_mask()[reinit] == 0)


def test_forgotten_pixels_are_foreground_while_frozen_then_learn_the_next_frame(device, rng):
    cams, h, w = 2, 19, 23
    cfg = BackgroundConfig(modes=4, learning_rate=0.002)
    ours = BackgroundSubtractor(device, cams, h, w, cfg)
    video = list(scene_video(rng, cams, h, w, 32))
    for frame in video[:30]:
        ours.apply(frame)
    before = ours.read_model()
    forget = rng.random((cams, h, w)) < 0.3
    ours.forget(forget)
    after = ours.read_model()
    assert np.all(after["modes_used"][forget] == 0)
    for key in ("weight", "mean", "variance", "modes_used"):
        np.testing.assert_array_equal(after[key][~forget], before[key][~forget], err_msg=key)
    # frozen everywhere: a pixel without a mode is foreground and learns nothing
    everywhere = [np.array([[0, 0, w, h]])] * cams
    ours.apply(video[30], frozen_boxes=everywhere)
    assert np.all(ours.read_mask()[forget] == 255)
    assert np.all(ours.read_model()["modes_used"][forget] == 0)
    # learned, the frame becomes the background at once, whatever the learning rate
    ours.apply(video[30])
    ours.apply(video[30])
    assert np.all(ours.read_mask()[forget] == 0)
    with pytest.raises(ValueError, match="mask must have shape"):
        ours.forget(np.zeros((h, w), bool))


def test_learning_rate_schedule_follows_opencv():
    assert learning_rate(1, 500, 0.0) == 0.5
    assert learning_rate(3, 500, 0.0) == 1 / 6
    assert learning_rate(400, 500, 0.0) == 1 / 500
    assert learning_rate(1, 500, 0.01) == 0.5
    assert learning_rate(2, 500, 0.01) == 0.01
    assert learning_rate(1, 1, 0.0) == 1.0


def test_bad_input_is_a_clear_error(device):
    ours = BackgroundSubtractor(device, 2, 4, 5)
    with pytest.raises(ValueError, match="shape"):
        ours.apply(np.zeros((2, 5, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        ours.apply(np.zeros((2, 4, 5, 3), np.float32))
    with pytest.raises(ValueError, match="reinit_mask"):
        ours.reinitialise(np.zeros((2, 4, 5, 3), np.uint8), np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match="width"):
        BackgroundSubtractor(device, 1, 4, 0)
    with pytest.raises(ValueError, match="model_storage"):
        BackgroundSubtractor(device, 1, 4, 4, storage="float8")
    with pytest.raises(ValueError, match="lighting.bins"):
        BackgroundSubtractor(device, 1, 4, 4, v_bins=0)


def test_agrees_with_opencv_mog2_on_cdnet_highway(device, shared_data):
    """Real video: the first 120 frames of CDnet 2012 highway, shadows on (the scored F-measures
    are computed by ``python -m bench bgsub``)."""
    root = shared_data / "cdnet2012_baseline_highway"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    ours, cv = None, cv2.createBackgroundSubtractorMOG2()
    agree = []
    for t in range(1, 121):
        frame = cv2.imread(str(root / "input" / f"in{t:06d}.jpg"), cv2.IMREAD_COLOR)
        if ours is None:
            ours = BackgroundSubtractor(device, 1, *frame.shape[:2], BackgroundConfig(learning_rate=0.0))
        ours.apply(frame[None])
        expected = cv.apply(frame)
        if t > 10:
            agree.append(np.mean(ours.read_mask()[0] == expected))
    assert min(agree) >= 0.97, f"worst frame agreement {min(agree):.4f}"
    assert np.any(expected == 255) and np.any(expected == 127)


def test_frames_from_device_buffers_give_the_same_result(device, rng):
    """Host arrays, a device buffer of M*H*W*3 bytes, and frames written straight into
    ``frames`` (apply(None)) are the same input."""
    import pyopencl as cl

    cams, h, w = 2, 9, 14
    subs = [BackgroundSubtractor(device, cams, h, w, BackgroundConfig(modes=3), v_bins=16) for _ in range(3)]
    assert subs[0].modes == 3 and subs[0].v_bins == 16
    for frame in scene_video(rng, cams, h, w, 5):
        subs[0].apply(frame)
        subs[1].apply(device.to_device(frame))
        cl.enqueue_copy(device.queue, subs[2].frames, frame)
        subs[2].apply(None)
    for other in subs[1:]:
        np.testing.assert_array_equal(other.read_mask(), subs[0].read_mask())
        np.testing.assert_array_equal(other.read_model()["mean"], subs[0].read_model()["mean"])
        np.testing.assert_array_equal(other.read_v_histogram(), subs[0].read_v_histogram())


def random_boxes(rng, counts, h, w):
    """Per camera ``counts[c]`` rectangles x0, y0, x1, y1 (exclusive ends), many reaching outside
    the image, some empty or wholly outside."""
    out = []
    for n in counts:
        x0 = rng.integers(-w // 2, w, n)
        y0 = rng.integers(-h // 2, h, n)
        out.append(np.stack([x0, y0, x0 + rng.integers(0, w, n), y0 + rng.integers(0, h, n)], 1))
    return out


def boxes_mask(boxes, h, w):
    """(M, H, W) bool: the pixels inside any box of their camera."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([np.zeros((h, w), bool) if len(b) == 0 else
                     np.any([(x >= x0) & (x < x1) & (y >= y0) & (y < y1) for x0, y0, x1, y1 in b], axis=0)
                     for b in boxes])


@pytest.mark.parametrize("cams, h, w, per_item, storage", [
    (3, 27, 33, 8, "float32"), (3, 9, 5, 8, "float32"), (2, 23, 31, 1, "float32"), (3, 27, 33, 8, "float16")])
def test_frozen_boxes_keep_their_model_and_the_rest_learns(device, rng, cams, h, w, per_item, storage):
    """Pixels inside a camera's boxes keep their model exactly and are classified against it;
    the others follow the reference update. Odd widths, a width under 8 (8-pixel work-items span
    rows), whole work-groups and the tail, cameras with 0, 1 and 3 boxes that move every frame."""
    cfg = BackgroundConfig(modes=4, detect_shadows=True, history=30, learning_rate=0.05)
    ours = BackgroundSubtractor(device, cams, h, w, cfg, storage=storage, pixels_per_item=per_item)
    ref = Mog2Reference(cams * h * w, cfg.modes, True, storage=storage)
    counts = [0, 1, 3][:cams] if cams == 3 else [2, 0]
    frozen_seen, changed_unfrozen, frozen_values, agree = 0, 0, set(), []
    for t, frame in enumerate(scene_video(rng, cams, h, w, 60)):
        boxes = random_boxes(rng, counts, h, w) if t >= 20 else None
        before = ours.read_model()
        alpha = ours.apply(frame, frozen_boxes=boxes)
        frozen = boxes_mask(boxes, h, w) if boxes is not None else np.zeros((cams, h, w), bool)
        expected = ref.apply(frame.reshape(-1, 3), BgsubParams.make(cfg, alpha), frozen.ravel())
        mask = ours.read_mask()
        agree.append(np.mean(mask == expected.reshape(cams, h, w)))
        after = ours.read_model()
        for key in ("weight", "mean", "variance", "modes_used"):
            np.testing.assert_array_equal(after[key][frozen], before[key][frozen], err_msg=key)
        if boxes is not None:
            frozen_seen += frozen.sum()
            frozen_values |= set(np.unique(mask[frozen]).tolist())
            changed_unfrozen += np.sum(np.any(after["weight"] != before["weight"], axis=-1) & ~frozen)
            np.testing.assert_array_equal(mask[frozen], expected.reshape(cams, h, w)[frozen])
    assert min(agree) >= 0.999, f"worst frame agreement {min(agree):.4f}"
    assert_models_close(ours.read_model(), model_of(ref, (cams, h, w)), atol=1e-3 if storage == "float16" else 1e-4)
    # the test can fail: boxes covered many pixels, and the pixels outside them did learn
    assert frozen_seen > 40 * cams * h * w * 0.05 and changed_unfrozen > 0
    assert frozen_values == {0, 127, 255}


@pytest.mark.parametrize("per_item", [8, 1])
def test_boxes_that_cover_no_pixel_change_nothing(device, rng, per_item):
    """Empty boxes and boxes wholly outside the image give, bit for bit, the ordinary update."""
    cams, h, w = 2, 13, 19
    cfg = BackgroundConfig(modes=3, learning_rate=0.02)
    plain, boxed = (BackgroundSubtractor(device, cams, h, w, cfg, pixels_per_item=per_item) for _ in range(2))
    outside = [np.array([[-9, 0, 0, h], [w, 0, w + 4, h], [0, -5, w, 0], [3, 3, 3, 9]]), np.zeros((0, 4), int)]
    for frame in scene_video(rng, cams, h, w, 12):
        plain.apply(frame)
        boxed.apply(frame, frozen_boxes=outside)
        np.testing.assert_array_equal(boxed.read_mask(), plain.read_mask())
        np.testing.assert_array_equal(boxed.read_hs_bin(), plain.read_hs_bin())
    for key, value in plain.read_model().items():
        np.testing.assert_array_equal(boxed.read_model()[key], value, err_msg=key)


@pytest.mark.parametrize("cams, h, w", [(3, 27, 33), (1, 5, 7), (2, 16, 24)])
def test_frozen_mask_paints_every_pixel_of_the_boxes(device, rng, cams, h, w):
    """The byte raster that the update reads: the pixels of any box of their camera, boxes
    partly or wholly outside the image, empty, overlapping, at the int32 limits; a camera with
    none; a second frame with other boxes leaves nothing of the first."""
    ours = BackgroundSubtractor(device, cams, h, w, BackgroundConfig(modes=3))
    frame = next(scene_video(rng, cams, h, w, 1))
    rounds = {3: ([0, 1, 5], [3, 0, 2]), 2: ([0, 4], [2, 0]), 1: ([4], [2])}[cams]
    for counts in rounds:
        boxes = random_boxes(rng, counts, h, w)
        most = int(np.argmax(counts))
        boxes[most][0] = [-2**31, -2**31, 2**31 - 1, 2]  # the whole width of the top rows
        boxes[most][1] = [w - 1, h - 1, w + 5, h + 5]     # the last pixel
        ours.apply(frame, frozen_boxes=boxes)
        want = boxes_mask(boxes, h, w)
        assert want.any()
        np.testing.assert_array_equal(ours.read_frozen_mask(), want)


def test_bad_frozen_boxes_are_a_clear_error(device):
    ours = BackgroundSubtractor(device, 2, 4, 5)
    frame = np.zeros((2, 4, 5, 3), np.uint8)
    with pytest.raises(ValueError, match="one array of boxes per camera"):
        ours.apply(frame, frozen_boxes=[np.zeros((1, 4), int)])
    with pytest.raises(ValueError, match=r"frozen_boxes\[1\]"):
        ours.apply(frame, frozen_boxes=[np.zeros((0, 4), int), np.zeros((2, 3), int)])
    with pytest.raises(ValueError, match=r"frozen_boxes\[0\]"):
        ours.apply(frame, frozen_boxes=[np.zeros((1, 4), float), np.zeros((0, 4), int)])
