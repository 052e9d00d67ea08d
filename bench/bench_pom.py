"""The occupancy map (POM) on 4 views of 752 x 480: 10 mean-field iterations on the device against
the same algorithm in numpy and OpenCV (weighted corner counts by ``np.bincount``, prefix sums,
``cv2.integral`` of the absence images), at the resolution detection uses (the pipeline's tiles)
and at full resolution, on floor grids of 50 x 50 and 100 x 100 cells over 6 x 6 m, with the
pipeline's model (prior per square metre, sigma, noise). The views show 6 people drawn as the
map's own boxes; the notes give the iterations to converge from the prior, the largest occupancy
difference to numpy, and the people found by the map and by the floor scan's rule (every view that
sees a cell whole at least 40 % filled) against the 6 there."""

from __future__ import annotations

import cv2
import numpy as np

from bench.bench_hypotheses import HEIGHT, M, WIDTH, ceiling_cameras
from bench.harness import Case

PEOPLE = 6
ITERATIONS = 10


def numpy_iterations(foreground, strips, q, iterations, params):
    """The kernel's algorithm on the CPU: ``foreground`` (M, h, w) float32, ``strips`` (M, K, S, 4)
    clipped tiles, ``q`` (K,) float64; returns q after ``iterations``."""
    m, h, w = foreground.shape
    k_cells = strips.shape[1]
    x0, y0, x1, y1 = (strips[..., i].astype(np.int64) for i in range(4))
    valid = (x1 > x0) & (y1 > y0)
    cell = np.broadcast_to(np.arange(k_cells)[None, :, None], x0.shape)
    lam = np.log((1 - params.prior) / params.prior)
    pixels = float(h * w)
    totals = foreground.reshape(m, -1).sum(axis=1)
    for _ in range(iterations):
        log_absence = np.log1p(-q)
        total = np.zeros(k_cells)
        r = q / (1 - q)
        for c in range(m):
            v = valid[c]
            weights = log_absence[cell[c][v]]
            flat = np.concatenate([y0[c][v] * (w + 1) + x0[c][v], y0[c][v] * (w + 1) + x1[c][v],
                                   y1[c][v] * (w + 1) + x0[c][v], y1[c][v] * (w + 1) + x1[c][v]])
            diff = np.bincount(flat, np.concatenate([weights, -weights, -weights, weights]),
                               minlength=(h + 1) * (w + 1)).reshape(h + 1, w + 1)
            g_image = np.exp(diff.cumsum(axis=0).cumsum(axis=1)[:h, :w]).astype(np.float32)
            ii_g = cv2.integral(g_image, sdepth=cv2.CV_64F)
            ii_bg = cv2.integral(foreground[c] * g_image, sdepth=cv2.CV_64F)

            def rect(ii):
                return (ii[y1[c], x1[c]] - ii[y0[c], x1[c]] - ii[y1[c], x0[c]] + ii[y0[c], x0[c]]) * valid[c]

            g, bg = rect(ii_g).sum(axis=1), rect(ii_bg).sum(axis=1)
            num = pixels - totals[c] - ii_g[h, w] + 2 * ii_bg[h, w]
            den = pixels * (1 + params.noise) - ii_g[h, w]
            step = g - 2 * bg
            with np.errstate(divide="ignore", invalid="ignore"):
                delta = (num + step) / (den + g) - (num - r * step) / (den - r * g)
            total += np.where(g > 0, delta, 0.0)
        fresh = 1 / (1 + np.exp(lam + total / params.sigma))
        q = np.clip(params.damping * q + (1 - params.damping) * fresh, 1e-6, 1 - 1e-6)
    return q


def _case(device, cells_per_side: int, block: int | None) -> Case:
    """``block``: tile side in pixels, None for the pipeline's."""
    from mhtrack.ops.occupancy import Occupancy
    from mhtrack.config import TrackerConfig
    from mhtrack.ops.pom import OccupancyMap, block_strips
    from mhtrack.pipeline import MAP_STRIPS, map_block, map_model
    from mhtrack.tracking.detection import (candidates, filled_in_view, floor_grid, grid_shape, map_peaks,
                                            silhouette_strips)
    step = 6.0 / cells_per_side
    block = map_block(WIDTH) if block is None else block
    box, params = map_model(TrackerConfig().box_size, step)
    h, w = -(-HEIGHT // block), -(-WIDTH // block)

    def setup(rng):
        cameras = ceiling_cameras(rng)
        cells = floor_grid((0, 0, 6, 6), step)
        people = np.column_stack([rng.uniform(0.8, 5.2, (PEOPLE, 2)), np.zeros(PEOPLE)])
        full = [silhouette_strips(c, cells, box, MAP_STRIPS) for c in cameras]
        strips = np.stack([s for s, _ in full])
        in_view = np.stack([v for _, v in full], axis=1)
        mask = np.zeros((M, HEIGHT, WIDTH), np.uint8)
        for c, cam in enumerate(cameras):
            for x0, y0, x1, y1 in silhouette_strips(cam, people, box, MAP_STRIPS)[0].reshape(-1, 4):
                mask[c, y0:y1, x0:x1] = 255
        occ = Occupancy(device, M, HEIGHT, WIDTH)
        occ.integrate(mask)
        tiles = block_strips(strips, block, h, w)
        pom_map = OccupancyMap(device, tiles, h, w, params)
        pom_map.foreground_from(occ.integral, HEIGHT, WIDTH, block)
        return {"map": pom_map, "occ": occ, "cells": cells, "people": people, "strips": strips,
                "in_view": in_view, "tiles": tiles, "foreground": pom_map.read_foreground(),
                "params": params}

    def ours(s):
        return s["map"].solve(max_iterations=ITERATIONS, tolerance=0.0, batch=ITERATIONS)

    def reference(s):
        return numpy_iterations(s["foreground"], s["tiles"], np.full(len(s["cells"]), s["params"].prior),
                                ITERATIONS, s["params"])

    def found(s, points):
        d = np.linalg.norm(points[:, None, :2] - s["people"][None, :, :2], axis=2) if len(points) else None
        hits = 0 if d is None else int(np.sum(d.min(axis=0) < 0.5))
        return hits, len(points) - (0 if d is None else int(np.sum(d.min(axis=1) < 0.5)))

    def extra(s):
        gap = float(np.abs(ours(s) - reference(s)).max())
        q = s["map"].solve(max_iterations=200, tolerance=1e-3)
        converged = s["map"].iterations
        peaks = map_peaks(s["cells"], q, grid_shape((0, 0, 6, 6), step), 0.35)
        map_hits, map_phantoms = found(s, np.array([p for p, _ in peaks]).reshape(-1, 3))
        fg, area = s["occ"].rectangles(s["strips"].reshape(M, -1, 4))[1:]
        fill = (fg.reshape(M, len(s["cells"]), MAP_STRIPS).sum(axis=2)
                / np.maximum(area.reshape(M, len(s["cells"]), MAP_STRIPS).sum(axis=2), 1)).T
        passing = filled_in_view(fill, s["in_view"], 0.4, 3)
        scan = candidates(s["cells"], fill, s["in_view"], 0.4, 3, 0.5) if passing.any() else []
        scan_hits, scan_phantoms = found(s, np.array([p for p, _ in scan]).reshape(-1, 3))
        return {"iterations to 1e-3": converged, "max q diff": gap,
                "map found": f"{map_hits}/{PEOPLE} +{map_phantoms} phantoms",
                "scan found": f"{scan_hits}/{PEOPLE} +{scan_phantoms} phantoms"}

    resolution = f"tiles of {block} px" if block > 1 else "full resolution"
    return Case(name=f"occupancy map, {ITERATIONS} iterations ({resolution})",
                size=f"{M}x{WIDTH}x{HEIGHT}, {cells_per_side}x{cells_per_side} cells",
                setup=setup, ours=ours, reference=reference,
                reference_name="numpy + cv2.integral, same algorithm",
                bytes_moved=ITERATIONS * M * h * w * 4 * 8, repeats=10, warmup=2, extra=extra)


def register(suite) -> None:
    suite.add(_case(suite.device, 50, None))
    suite.add(_case(suite.device, 100, None))
    suite.add(_case(suite.device, 50, 1))
