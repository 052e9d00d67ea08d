"""Pre-processing benchmarks: the fused bgsub kernel (MOG2 + shadows + HSV bins + grey + V
histogram) for 4 cameras of 752 x 480 against OpenCV doing the same chain on 2 threads, per model
size and storage precision, and with the model frozen in a few person-sized boxes per camera
(background.freeze_under_targets); and the CDnet 2012 highway scores (precision, recall, F-measure) of
our mask, OpenCV's MOG2 and OpenCV's KNN in the same run."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from bench.harness import Case
from mhtrack.config import BackgroundConfig
from mhtrack.ops.bgsub import BackgroundSubtractor

CAMERAS, HEIGHT, WIDTH = 4, 480, 752
REFERENCE_THREADS = 2
CDNET = "cdnet2012_baseline_highway"
CDNET_SCORED = (470, 800)  # first and last scored frame (SOURCE.md: this copy holds 1-800)


def shared_data_dir() -> Path:
    """``$MHTRACK_SHARED_DATA``, else ``../shared/data`` beside the checkout (as the tests)."""
    return Path(os.environ.get("MHTRACK_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


def opencv_chain(subtractors, h_bins: int, s_bins: int):
    """OpenCV doing our job for a frame set: MOG2, HSV, the H-S bin of foreground pixels, grey."""
    def run(frames):
        out = []
        for sub, frame in zip(subtractors, frames):
            mask = sub.apply(frame)
            hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
            bins = (hsv[..., 0].astype(np.int16) * h_bins // 180) * s_bins + hsv[..., 1].astype(np.int16) * s_bins // 256
            bins[mask != 255] = -1
            out.append((mask, bins, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)))
        return out
    return run


def _video(rng, n):
    """n frame sets of a static random scene with noise and moving bright squares."""
    base = rng.integers(0, 256, (CAMERAS, HEIGHT, WIDTH, 3)).astype(np.int16)
    for t in range(n):
        frame = base + rng.integers(-4, 5, base.shape, dtype=np.int16)
        x = (40 * t) % (WIDTH - 80)
        frame[:, 100:260, x:x + 80] = rng.integers(0, 256, 3)
        yield np.clip(frame, 0, 255).astype(np.uint8)


def _highway(rng, n, root: Path):
    """n frame sets of CDnet highway resized to 752 x 480, each camera from another start frame:
    real noise, moving cars and several modes in use per pixel."""
    starts = rng.integers(1, 800 - n, CAMERAS)
    for t in range(n):
        yield np.stack([cv2.resize(cv2.imread(str(root / "input" / f"in{s + t:06d}.jpg")), (WIDTH, HEIGHT))
                        for s in starts])


def person_boxes(rng, n: int, margin_px: int = 8) -> list[np.ndarray]:
    """Per camera n person-sized rectangles (90 x 220 px at 752 x 480, a person 3-4 m away)
    enlarged by the default freeze margin, anywhere in the image."""
    out = []
    for _ in range(CAMERAS):
        x0, y0 = rng.integers(0, WIDTH - 90, n), rng.integers(0, HEIGHT - 220, n)
        out.append(np.stack([x0 - margin_px, y0 - margin_px, x0 + 90 + margin_px, y0 + 220 + margin_px], 1))
    return out


def bgsub_case(device, modes: int, shadows: bool, storage: str, highway: Path | None = None,
               boxes_per_camera: int = 0) -> Case:
    cfg = BackgroundConfig(modes=modes, detect_shadows=shadows, learning_rate=0.0)
    warm = 30 if highway is not None else 8

    def setup(rng):
        cv2.setNumThreads(REFERENCE_THREADS)
        ours = BackgroundSubtractor(device, CAMERAS, HEIGHT, WIDTH, cfg, storage=storage)
        subs = []
        for _ in range(CAMERAS):
            s = cv2.createBackgroundSubtractorMOG2(history=cfg.history, varThreshold=cfg.var_threshold,
                                                   detectShadows=shadows)
            s.setNMixtures(modes)
            subs.append(s)
        frames = list(_video(rng, warm + 4) if highway is None else _highway(rng, warm + 4, highway))
        chain = opencv_chain(subs, *cfg.hs_bins)
        # the same history on both sides before timing
        for f in frames[:warm]:
            ours.apply(f)
            chain(f)
        device.queue.finish()
        # what a kernel touching exactly the modes in use must move, for the bandwidth fraction
        case.bytes_moved = ours.frame_bytes(ours.read_model()["modes_used"])
        boxes = person_boxes(rng, boxes_per_camera) if boxes_per_camera else None
        return {"ours": ours, "chain": chain, "frames": frames[warm:], "t": 0, "boxes": boxes}

    def run_ours(s):
        s["t"] += 1
        s["ours"].apply(s["frames"][s["t"] % 4], frozen_boxes=s["boxes"])
        device.queue.finish()

    def run_reference(s):
        s["chain"](s["frames"][s["t"] % 4])

    scene = "synthetic" if highway is None else "CDnet highway"
    if boxes_per_camera:
        scene += f", frozen in {boxes_per_camera} boxes/camera"
    case = Case(name=f"bgsub K={modes} shadows={'on' if shadows else 'off'} {storage}, {scene}",
                size=f"{CAMERAS}x{WIDTH}x{HEIGHT}", setup=setup, ours=run_ours, reference=run_reference,
                reference_name=f"OpenCV MOG2+HSV+bins+grey, {REFERENCE_THREADS} threads",
                bytes_moved=0, repeats=15, warmup=2)
    return case


def cdnet_scores(device, root: Path, frames: int = CDNET_SCORED[1], first_scored: int = CDNET_SCORED[0]):
    """Precision, recall and F-measure on CDnet highway of our mask (shadows on and off) and of
    OpenCV's MOG2 (same two settings) and KNN (default), all fed the same frames in order; scored
    with the CDnet rules: inside ROI.bmp, positives GT == 255, negatives GT in {0, 50}, GT 85 and
    170 left out; a pixel is detected when the mask is 255 (shadows count as background)."""
    roi = cv2.imread(str(root / "ROI.bmp"), cv2.IMREAD_GRAYSCALE) != 0
    h, w = roi.shape
    ours = {s: BackgroundSubtractor(device, 1, h, w, BackgroundConfig(detect_shadows=s, learning_rate=0.0)) for s in (True, False)}
    methods = {
        "mhtrack bgsub (shadows on)": lambda f: (ours[True].apply(f[None]), ours[True].read_mask()[0])[1],
        "mhtrack bgsub (shadows off)": lambda f: (ours[False].apply(f[None]), ours[False].read_mask()[0])[1],
    }
    for name, sub in (("OpenCV MOG2 (shadows on)", cv2.createBackgroundSubtractorMOG2()),
                      ("OpenCV MOG2 (shadows off)", cv2.createBackgroundSubtractorMOG2(detectShadows=False)),
                      ("OpenCV KNN (default)", cv2.createBackgroundSubtractorKNN())):
        methods[name] = sub.apply
    counts = {name: np.zeros(4, np.int64) for name in methods}  # TP, FP, FN, TN
    for t in range(1, frames + 1):
        frame = cv2.imread(str(root / "input" / f"in{t:06d}.jpg"), cv2.IMREAD_COLOR)
        if frame is None:
            raise FileNotFoundError(f"{root}/input/in{t:06d}.jpg is missing or unreadable")
        masks = {name: m(frame) for name, m in methods.items()}
        if t < first_scored:
            continue
        gt = cv2.imread(str(root / "groundtruth" / f"gt{t:06d}.png"), cv2.IMREAD_GRAYSCALE)
        positive = roi & (gt == 255)
        negative = roi & ((gt == 0) | (gt == 50))
        for name, mask in masks.items():
            detected = mask == 255
            counts[name] += [np.count_nonzero(detected & positive), np.count_nonzero(detected & negative),
                             np.count_nonzero(~detected & positive), np.count_nonzero(~detected & negative)]
    scores = {}
    for name, (tp, fp, fn, tn) in counts.items():
        precision = tp / max(tp + fp, 1)
        recall = tp / max(tp + fn, 1)
        f = 2 * precision * recall / max(precision + recall, 1e-12)
        scores[name] = {"precision": precision, "recall": recall, "f_measure": f,
                        "pwc_percent": 100.0 * (fp + fn) / max(tp + fp + fn + tn, 1)}
    return scores


def cdnet_table(scores: dict) -> str:
    lines = ["| method | precision | recall | F-measure | PWC % |", "|---|---|---|---|---|"]
    for name, s in scores.items():
        lines.append(f"| {name} | {s['precision']:.3f} | {s['recall']:.3f} | {s['f_measure']:.3f} | "
                     f"{s['pwc_percent']:.2f} |")
    return "\n".join(lines)


def register(suite) -> None:
    device = suite.device
    root = shared_data_dir() / CDNET
    for modes, shadows in ((3, False), (5, True)):
        for storage in ("float32", "float16"):
            suite.add(bgsub_case(device, modes, shadows, storage))
        for boxes in (4, 8):
            suite.add(bgsub_case(device, modes, shadows, "float32", boxes_per_camera=boxes))
        if root.is_dir():
            suite.add(bgsub_case(device, modes, shadows, "float32", highway=root))
            suite.add(bgsub_case(device, modes, shadows, "float32", highway=root, boxes_per_camera=4))
    if root.is_dir():
        def run_scores(s):
            s["scores"] = cdnet_scores(device, root)

        def extra(s):
            print("\nCDnet 2012 highway, frames 470-800 inside ROI.bmp:\n" + cdnet_table(s["scores"]))
            return {k.replace(" ", "_"): round(v["f_measure"], 4) for k, v in s["scores"].items()}

        suite.add(Case(name="bgsub CDnet highway (F-measures in notes)", size="320x240x800", setup=lambda rng: {},
                       ours=run_scores, reference=None, reference_name="-", bytes_moved=0, repeats=1,
                       warmup=0, extra=extra))
