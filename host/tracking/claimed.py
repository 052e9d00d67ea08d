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


def claimed_fraction(labels: np.ndarray, cells: np.ndarray, owner: np.ndarray,
                     windows: np.ndarray | None = None) -> np.ndarray:
    """Share of each hypothesis's raster cells that show a target other than its owner.

    Args:
        labels: (M, cells_y, cells_x) int, index of the target shown per cell, -1 for none.
        cells: (P, M, 4) int cell rectangles cx0, cy0, cx1, cy1 (exclusive ends; clipped here).
        owner: (P,) int, the target index of each hypothesis; an index that no cell shows and that
            has no window (a candidate tested against the targets) counts every shown cell.
        windows: (T, M, 4) int cell rectangles (same layout) that hold every cell showing target t
            in camera m, e.g. ``raster_cells`` of the targets' painted regions; None: the whole
            raster. Only the windows are summed per target, so the cost is one pass over the
            raster per camera, the windows' area and four lookups per hypothesis and camera.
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
    n_painted = int(labels.max(initial=-1)) + 1
    if windows is None:
        windows = np.tile(np.array([0, 0, cx, cy], np.int64), (max(n_painted, int(owner.max(initial=-1)) + 1), M, 1))
    windows = np.asarray(windows, np.int64)
    if windows.shape[0] < n_painted:
        raise ValueError(f"claimed_fraction: {windows.shape[0]} windows for {n_painted} targets")
    shown = np.zeros(cells.shape[:2], np.int64)
    for m in range(M):
        # summed-area table of "shows any target", one row/column of zeros
        any_sat = _summed_area(labels[m] >= 0)
        a, b, c, d = y0[:, m], x0[:, m], y1[:, m], x1[:, m]
        shown[:, m] = any_sat[c, d] - any_sat[a, d] - any_sat[c, b] + any_sat[a, b]
    own = owner < len(windows)
    if own.any():
        shown[own] -= _owner_cells(labels, windows, owner[own], x0[own], y0[own], x1[own], y1[own])
    return np.where(area > 0, shown / np.maximum(area, 1), 0.0)


def _owner_cells(labels, windows, owner, x0, y0, x1, y1) -> np.ndarray:
    """(P, M) cells of each clipped rectangle that show its owner. Each (target, camera) window
    gets the summed-area table of "shows this target", all tables side by side in the columns of
    one array (a zero column ahead of each, rows up to the tallest window), built in one pass;
    each rectangle is clipped to its owner's window and looked up there."""
    M, cy, cx = labels.shape
    T = len(windows)
    wx0 = np.clip(windows[..., 0], 0, cx).ravel()
    wy0 = np.clip(windows[..., 1], 0, cy).ravel()
    ww = np.maximum(np.clip(windows[..., 2], 0, cx).ravel() - wx0, 0)
    wh = np.maximum(np.clip(windows[..., 3], 0, cy).ravel() - wy0, 0)
    columns = ww + 1
    col0 = np.cumsum(columns) - columns
    window_of = np.repeat(np.arange(T * M), columns)      # the window of each column
    c = np.arange(columns.sum()) - col0[window_of] - 1   # column in the window, -1 for its zero column
    r = np.arange(int(wh.max(initial=0)))[:, None]
    ys = np.minimum(wy0[window_of] + r, cy - 1)
    xs = np.clip(wx0[window_of] + c, 0, cx - 1)
    hits = (labels[window_of % M, ys, xs] == window_of // M) & (c >= 0) & (r < wh[window_of])
    table = np.zeros((len(r) + 1, len(c)), np.int64)
    table[1:] = np.cumsum(np.cumsum(hits, axis=0), axis=1)
    table[1:] -= table[1:, col0[window_of]]              # each window's sums start at its zero column
    k = owner[:, None] * M + np.arange(M)[None, :]
    ox, oy, w, h, first = wx0[k], wy0[k], ww[k], wh[k], col0[k]
    lx0, lx1 = first + np.clip(x0 - ox, 0, w), first + np.clip(x1 - ox, 0, w)
    ly0, ly1 = np.clip(y0 - oy, 0, h), np.clip(y1 - oy, 0, h)
    return table[ly1, lx1] - table[ly0, lx1] - table[ly1, lx0] + table[ly0, lx0]


def _summed_area(mask: np.ndarray) -> np.ndarray:
    sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0), axis=1)
    return sat


def claimed_distance(distance: np.ndarray, claimed: np.ndarray) -> np.ndarray:
    """The fused distance d in [0, 1] with the claimed share c of the region counted as
    background: sqrt(1 - sqrt(1 - c) (1 - d^2)); c = 0 leaves d unchanged, c = 1 gives 1."""
    bc = (1.0 - np.asarray(distance, np.float64) ** 2) * np.sqrt(np.clip(1.0 - claimed, 0.0, 1.0))
    return np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
