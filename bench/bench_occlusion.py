"""Occlusion test of 10 targets in 4 cameras at 752 x 480 (label raster at the default downscale 4,
visible fractions, full-resolution union mask) against numpy: the same projection with the camera
model, then painting the rectangles far-to-near with array slices."""

from __future__ import annotations

import numpy as np

from bench.bench_hypotheses import BOX, HEIGHT, M, WIDTH, ceiling_cameras
from bench.harness import Case
from mhtrack.ops.project import box_corners

DOWNSCALE = 4


def numpy_occlusion(cameras, positions):
    """Visible fractions (T, M) and union masks (M, H, W) by numpy, the painter's algorithm."""
    T = len(positions)
    corners = box_corners(positions, BOX)
    centre = positions + [0, 0, BOX[2] / 2]
    cx, cy = -(-WIDTH // DOWNSCALE), -(-HEIGHT // DOWNSCALE)
    fraction = np.zeros((T, len(cameras)))
    union = np.zeros((len(cameras), HEIGHT, WIDTH), np.uint8)
    for m, cam in enumerate(cameras):
        uv, front = cam.project(corners)
        ok = front.all(axis=1)
        lo = np.clip(np.floor(uv.min(axis=1) + 0.5), 0, [WIDTH, HEIGHT]).astype(int)
        hi = np.clip(np.floor(uv.max(axis=1) + 0.5) + 1, 0, [WIDTH, HEIGHT]).astype(int)
        ok &= (lo < hi).all(axis=1)
        labels = np.full((cy, cx), -1)
        dist = np.linalg.norm(cam.to_camera(centre), axis=1)
        cells = np.concatenate([lo // DOWNSCALE, -(-hi // DOWNSCALE)], axis=1)
        for t in sorted(np.nonzero(ok)[0], key=lambda t: (-dist[t], t)):
            x0, y0, x1, y1 = cells[t]
            labels[y0:y1, x0:x1] = t
            union[m, lo[t, 1]:hi[t, 1], lo[t, 0]:hi[t, 0]] = 255
        for t in np.nonzero(ok)[0]:
            x0, y0, x1, y1 = cells[t]
            fraction[t, m] = (labels[y0:y1, x0:x1] == t).mean()
    return fraction, union


def register(suite) -> None:
    device = suite.device

    def setup(rng):
        from mhtrack.ops.occlusion import OcclusionTest
        cameras = ceiling_cameras(rng)
        positions = np.column_stack([rng.uniform(1, 5, 10), rng.uniform(1, 5, 10), np.zeros(10)])
        return {"cameras": cameras, "positions": positions, "occ": OcclusionTest(device, cameras, DOWNSCALE, BOX)}

    def ours(s):
        s["result"] = s["occ"].compute(s["positions"])
        device.queue.finish()

    def extra(s):
        fraction, union = numpy_occlusion(s["cameras"], s["positions"])
        got = s["occ"].compute(s["positions"])
        return {"max fraction diff": float(np.abs(got.visible_fraction - fraction).max()),
                "union mask px diff": int((s["occ"].read_union_mask(got) != union).sum())}

    suite.add(Case("occlusion", f"10 targets x {M} cams, 1/{DOWNSCALE} raster", setup, ours,
                   lambda s: numpy_occlusion(s["cameras"], s["positions"]), "numpy painter's algorithm",
                   bytes_moved=M * WIDTH * HEIGHT + M * (-(-WIDTH // DOWNSCALE)) * (-(-HEIGHT // DOWNSCALE)) * 8,
                   repeats=20, extra=extra))
