"""Pixels claimed by other targets (an addition to the thesis's occlusion test, §3.5.4).

The occlusion test paints the targets' boxes at their predicted positions far-to-near into a label
raster per camera: each cell shows the nearest target whose region covers it. A hypothesis of
target A whose region reaches into cells that show another target B is fed by B's pixels; for two
people who look alike those pixels match A's appearance as well as A's own, and A's filter slides
towards B (or onto B). Cells that show another target are therefore counted like background for
A's hypothesis: the share ``c`` of the region they take scales the foreground share of the region,
so the Bhattacharyya coefficient over the region's pixels, sqrt(n_fg / n) BC_fg, becomes
sqrt(1 - c) times itself (see :func:`mhtrack.pipeline.full_region_distance`).
"""

from __future__ import annotations

import numpy as np


def raster_cells(regions: np.ndarray, downscale: int) -> np.ndarray:
    """Cells of the occlusion raster that regions (..., 4) x0, y0, x1, y1 (pixels, exclusive ends)
    touch, as the occlusion kernel counts them: [floor(x0 / ds), ceil(x1 / ds)) x [floor(y0 / ds),
    ceil(y1 / ds))."""
    r = np.asarray(regions, np.int64)
    ds = int(downscale)
    return np.concatenate([r[..., :2] // ds, -(-r[..., 2:] // ds)], axis=-1)


def claimed_fraction(labels: np.ndarray, cells: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Share of each hypothesis's raster cells that show a target other than its owner.

    Args:
        labels: (M, cells_y, cells_x) int, index of the target shown per cell, -1 for none.
        cells: (P, M, 4) int cell rectangles cx0, cy0, cx1, cy1 (exclusive ends; clipped here).
        owner: (P,) int, the target index of each hypothesis.
    Returns:
        (P, M) float64 in [0, 1]; 0 for an empty rectangle.
    """
    labels = np.asarray(labels)
    M, cy, cx = labels.shape
    owner = np.asarray(owner, np.int64)
    cells = np.asarray(cells, np.int64)
    x0 = np.clip(cells[..., 0], 0, cx)
    y0 = np.clip(cells[..., 1], 0, cy)
    x1 = np.clip(cells[..., 2], 0, cx)
    y1 = np.clip(cells[..., 3], 0, cy)
    area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
    out = np.zeros(cells.shape[:2])
    n_targets = int(max(labels.max(initial=-1), owner.max(initial=-1))) + 1
    for m in range(M):
        # summed-area tables of "shows any target" and of "shows target t", one row/column of zeros
        any_sat = _summed_area(labels[m] >= 0)
        a, b, c, d = y0[:, m], x0[:, m], y1[:, m], x1[:, m]
        shown = any_sat[c, d] - any_sat[a, d] - any_sat[c, b] + any_sat[a, b]
        if n_targets:
            own = np.stack([_summed_area(labels[m] == t) for t in range(n_targets)])
            shown = shown - (own[owner, c, d] - own[owner, a, d] - own[owner, c, b] + own[owner, a, b])
        out[:, m] = np.where(area[:, m] > 0, shown / np.maximum(area[:, m], 1), 0.0)
    return out


def _summed_area(mask: np.ndarray) -> np.ndarray:
    sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0), axis=1)
    return sat


def claimed_distance(distance: np.ndarray, claimed: np.ndarray) -> np.ndarray:
    """The fused distance d in [0, 1] with the claimed share c of the region counted as
    background: sqrt(1 - sqrt(1 - c) (1 - d^2)); c = 0 leaves d unchanged, c = 1 gives 1."""
    bc = (1.0 - np.asarray(distance, np.float64) ** 2) * np.sqrt(np.clip(1.0 - claimed, 0.0, 1.0))
    return np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
