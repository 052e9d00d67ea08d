"""Occupancy benchmarks: integral images of 4 foreground masks of 752 x 480 against cv2.integral,
and the foreground fraction of many rectangles per camera against numpy on cv2's integral."""

from __future__ import annotations

import cv2
import numpy as np

from bench.harness import Case
from mhtrack.ops.occupancy import Occupancy

CAMERAS, HEIGHT, WIDTH = 4, 480, 752
REFERENCE_THREADS = 2


def _mask(rng):
    """Foreground blobs (255), shadows (127) and background (0)."""
    small = rng.choice(np.array([0, 127, 255], np.uint8), size=(CAMERAS, HEIGHT // 8, WIDTH // 8), p=[0.6, 0.1, 0.3])
    return np.ascontiguousarray(np.repeat(np.repeat(small, 8, axis=1), 8, axis=2))


def _reference_integral(mask):
    return [cv2.integral((m == 255).astype(np.uint8)) for m in mask]


def integral_case(device) -> Case:
    def setup(rng):
        cv2.setNumThreads(REFERENCE_THREADS)
        mask = _mask(rng)
        return {"occ": Occupancy(device, CAMERAS, HEIGHT, WIDTH), "mask": mask, "buffer": device.to_device(mask)}

    def ours(s):
        s["occ"].integrate(s["buffer"])
        device.queue.finish()

    def extra(s):
        ok = np.array_equal(s["occ"].read_integral(), np.stack(_reference_integral(s["mask"])))
        return {"exact": ok}

    n = CAMERAS * HEIGHT * WIDTH
    return Case(name="occupancy integral", size=f"{CAMERAS}x{WIDTH}x{HEIGHT}", setup=setup, ours=ours,
                reference=lambda s: _reference_integral(s["mask"]), reference_name="cv2.integral (mask == 255)",
                bytes_moved=n + 4 * CAMERAS * (HEIGHT + 1) * (WIDTH + 1) * 3, extra=extra)


def rectangles_case(device, count: int) -> Case:
    def setup(rng):
        mask = _mask(rng)
        occ = Occupancy(device, CAMERAS, HEIGHT, WIDTH)
        occ.integrate(mask)
        x0 = rng.integers(-40, WIDTH, (CAMERAS, count))
        y0 = rng.integers(-80, HEIGHT, (CAMERAS, count))
        rects = np.stack([x0, y0, x0 + rng.integers(5, 80, x0.shape), y0 + rng.integers(20, 200, y0.shape)], -1)
        return {"occ": occ, "rects": rects.astype(np.int32), "integral": np.stack(_reference_integral(mask)),
                "ours": None}

    def ours(s):
        s["ours"] = s["occ"].rectangles(s["rects"])

    def reference(s):
        ii, r = s["integral"], s["rects"]
        x0, x1 = np.clip(r[..., 0], 0, WIDTH), np.clip(r[..., 2], 0, WIDTH)
        y0, y1 = np.clip(r[..., 1], 0, HEIGHT), np.clip(r[..., 3], 0, HEIGHT)
        c = np.arange(CAMERAS)[:, None]
        fg = ii[c, y1, x1] - ii[c, y0, x1] - ii[c, y1, x0] + ii[c, y0, x0]
        area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
        return np.where(area > 0, fg / np.maximum(area, 1), 0.0), fg, area

    def extra(s):
        fraction, fg, area = s["occ"].rectangles(s["rects"])
        ref_fraction, ref_fg, ref_area = reference(s)
        return {"exact_counts": bool(np.array_equal(fg, ref_fg) and np.array_equal(area, ref_area)),
                "max_fraction_error": float(np.abs(fraction - ref_fraction).max())}

    return Case(name=f"occupancy {count} rectangles/camera (upload + read back)", size=f"{CAMERAS}x{count}",
                setup=setup, ours=ours, reference=reference, reference_name="numpy on cv2.integral",
                bytes_moved=CAMERAS * count * (16 + 16 * 4 + 12), extra=extra)


def register(suite) -> None:
    suite.add(integral_case(suite.device))
    suite.add(rectangles_case(suite.device, 5000))
