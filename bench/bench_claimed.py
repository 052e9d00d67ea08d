"""Claimed cells of 2000 hypotheses of 8 targets in 4 cameras at 752 x 480 (label raster at the
default downscale 4), the cells shown by other targets and those nearer than the hypothesis,
against numpy's summed-area tables on the raster read back (``claimed_fraction``, the tracker's
code before the kernel): the tables of one raster, then both questions."""

from __future__ import annotations

import numpy as np

from bench.bench_hypotheses import BOX, HEIGHT, M, WIDTH, ceiling_cameras
from bench.harness import Case

DOWNSCALE = 4
TARGETS = 8
HYPOTHESES = 2000


def register(suite) -> None:
    device = suite.device

    def setup(rng):
        from mhtrack.ops.claimed import ClaimedCounts
        from mhtrack.ops.occlusion import OcclusionTest
        from mhtrack.ops.project import BoxProjector
        from mhtrack.tracking.claimed import counted_targets
        cameras = ceiling_cameras(rng)
        angle = 2 * np.pi * np.arange(TARGETS) / TARGETS + rng.uniform(0, 1)
        targets = np.column_stack([3 + 1.6 * np.cos(angle), 3 + 1.6 * np.sin(angle), np.zeros(TARGETS)])
        owner = np.repeat(np.arange(TARGETS), HYPOTHESES // TARGETS)
        particles = targets[owner] + np.column_stack([rng.normal(0, 0.1, (len(owner), 2)), np.zeros(len(owner))])
        occ = OcclusionTest(device, cameras, DOWNSCALE, BOX)
        test = occ.compute(targets, union_mask=False)
        boxes = BoxProjector(device, cameras, BOX).project(particles)
        pairs = ~np.eye(TARGETS, dtype=bool)
        return {"occ": occ, "test": test, "counter": ClaimedCounts(device, occ), "boxes": boxes,
                "projected": boxes.read(device.queue), "painted": test.boxes.read(device.queue),
                "owner": owner, "pairs": pairs,
                "counted": counted_targets(owner, pairs, TARGETS)}

    def ours(s):
        tables = s["counter"].tables(s["test"])
        claimed, nearer, cells = s["counter"].counts(tables, s["boxes"], s["owner"], s["counted"])
        return [np.where(cells > 0, c / np.maximum(cells, 1), 0.0) for c in (claimed, nearer)]

    def reference(s):
        from mhtrack.ops.occlusion import raster_cells
        from mhtrack.tracking.claimed import ClaimedCells
        painted, projected = s["painted"], s["projected"]
        tables = ClaimedCells(s["occ"].read_labels(s["test"]), raster_cells(painted["regions"], DOWNSCALE),
                              target_depth=painted["distance"])
        cells = raster_cells(projected["regions"], DOWNSCALE)
        return [tables.fraction(cells, s["owner"], None, s["pairs"]),
                tables.fraction(cells, s["owner"], projected["distance"], s["pairs"])]

    def extra(s):
        got, want = ours(s), reference(s)
        return {"max fraction diff": float(max(np.abs(g - w).max() for g, w in zip(got, want))),
                "mean claimed share": float(want[0].mean())}

    cells = M * (-(-WIDTH // DOWNSCALE)) * (-(-HEIGHT // DOWNSCALE))
    suite.add(Case("claimed", f"{HYPOTHESES} hypotheses of {TARGETS} targets x {M} cams, 1/{DOWNSCALE} raster",
                   setup, ours, reference, "numpy summed-area tables",
                   bytes_moved=cells * 4 + HYPOTHESES * M * (16 + 4 + 12), repeats=20, extra=extra))
