"""Pixels claimed by other targets (an addition to the thesis's occlusion test, §3.5.4).

The occlusion test paints the targets' boxes at their predicted positions far-to-near into a label
raster per camera: each cell shows the nearest target whose region covers it. A hypothesis of
target A whose region reaches into cells that show another target B would be fed by B's pixels:

- B's pixels are left out of A's colour histogram (``kernels/likelihood.cl``, ``masked`` pairs);
- where B is nearer to the camera than the hypothesis, B hides whoever stands there, so those
  cells say nothing of A and leave its region (:func:`unhidden_distance`); where B is behind, A
  standing there would hide B, so they count as background;
- if A and B look alike (:func:`mhtrack.tracking.tracker.lookalikes`), B's pixels stay in the
  histogram, where they match A as well as A's own, and count as background in front and behind
  alike (:func:`claimed_distance`): the share ``c`` of the region they take scales the foreground
  share of the region, so the Bhattacharyya coefficient over the region's pixels,
  sqrt(n_fg / n) BC_fg, becomes sqrt(1 - c) times itself (see
  :func:`mhtrack.pipeline.full_region_distance`). This keeps A's filter from sliding onto its twin.

Counting every claimed cell as background, for everyone, pushed a hypothesis away from any person
in front of it (§5.2.1: one target's error std 6.1 cm, 3.3 cm with the rules above).

The tracker's counts come from the device (:mod:`mhtrack.ops.claimed`, ``kernels/claimed.cl``);
:func:`claimed_fraction` here is their CPU reference.
"""

from __future__ import annotations

import numpy as np


def counted_targets(owner: np.ndarray, pairs: np.ndarray | None, n_targets: int) -> np.ndarray:
    """(A, T) bool, A = the largest owner + 1: whether the cells of target b count for a hypothesis
    of owner a: every target but the owner, of those ``pairs`` (T', T') marks where it has a row
    (an owner beyond its rows, a candidate tested against the targets, counts every target)."""
    owner = np.asarray(owner, np.int64)
    A = int(owner.max(initial=-1)) + 1
    counted = np.ones((A, n_targets), bool)
    n = min(A, n_targets)
    counted[np.arange(n), np.arange(n)] = False
    if pairs is not None:
        pairs = np.asarray(pairs, bool)
        n = min(A, len(pairs))
        counted[:n] &= pairs[:n, :n_targets]
    return counted


def claimed_fraction(labels: np.ndarray, cells: np.ndarray, owner: np.ndarray,
                     windows: np.ndarray | None = None, depth: np.ndarray | None = None,
                     target_depth: np.ndarray | None = None, pairs: np.ndarray | None = None) -> np.ndarray:
    """Share of each hypothesis's raster cells that show a target other than its owner.

    Args:
        labels: (M, cells_y, cells_x) int, index of the target shown per cell, -1 for none.
        cells: (P, M, 4) int cell rectangles cx0, cy0, cx1, cy1 (exclusive ends; clipped here).
        owner: (P,) int, the target index of each hypothesis; an index that no cell shows and that
            has no window (a candidate tested against the targets) counts every shown cell.
        windows: (T, M, 4) int cell rectangles (same layout) that hold every cell showing target t
            in camera m, e.g. :func:`mhtrack.ops.occlusion.raster_cells` of the targets' painted regions; None: the whole
            raster. Only the windows are summed per target, so the cost is one pass over the
            raster per camera, the windows' area and four lookups per hypothesis and camera.
        depth: (P, M) distances of the hypotheses from each camera, and target_depth: (T, M) those
            of the painted targets, m: with both, only the cells of targets nearer to the camera
            than the hypothesis count (those that would hide whoever stands there).
        pairs: (T, T) bool: only targets b with ``pairs[owner, b]`` count (an owner with no row:
            every target); None: all but the owner.
    Returns:
        (P, M) float64 in [0, 1]; 0 for an empty rectangle.
    """
    cells_of = ClaimedCells(labels, windows, int(np.max(owner, initial=-1)) + 1, target_depth)
    return cells_of.fraction(cells, owner, depth, pairs)


class ClaimedCells:
    """The summed-area tables of one label raster that :func:`claimed_fraction` looks rectangles up
    in, four lookups per rectangle and camera (the layout the device tables follow).

    Args:
        labels, windows, target_depth: as for :func:`claimed_fraction`.
        min_targets: with no windows, at least this many whole-raster windows.
    """

    def __init__(self, labels: np.ndarray, windows: np.ndarray | None = None, min_targets: int = 0,
                 target_depth: np.ndarray | None = None):
        labels = np.asarray(labels)
        M, cy, cx = labels.shape
        self.shape = (M, cy, cx)
        n_painted = int(labels.max(initial=-1)) + 1
        if windows is None:
            windows = np.tile(np.array([0, 0, cx, cy], np.int64), (max(n_painted, min_targets), M, 1))
        windows = np.asarray(windows, np.int64).reshape(-1, M, 4)
        if windows.shape[0] < n_painted:
            raise ValueError(f"claimed_fraction: {windows.shape[0]} windows for {n_painted} targets")
        self.n_windows = len(windows)
        self.n_painted = n_painted
        self.target_depth = None if target_depth is None else np.asarray(target_depth, np.float64).reshape(-1, M)
        if self.target_depth is not None and len(self.target_depth) < n_painted:
            raise ValueError(f"claimed_fraction: {len(self.target_depth)} target depths for {n_painted} targets")
        self._labels = labels
        self._any_sat = None
        self._owner_tables(labels, windows)

    @property
    def any_sat(self) -> np.ndarray:
        """(M, cy + 1, cx + 1) summed-area table of "shows any target", a row and a column of zeros
        ahead; built when first asked for (the questions by pairs or depth do not need it)."""
        if self._any_sat is None:
            M, cy, cx = self.shape
            self._any_sat = np.zeros((M, cy + 1, cx + 1), np.int64)
            self._any_sat[:, 1:, 1:] = np.cumsum(np.cumsum(self._labels >= 0, axis=1), axis=2)
        return self._any_sat

    def _owner_tables(self, labels, windows) -> None:
        """Each (target, camera) window's summed-area table of "shows this target", all tables side
        by side in the columns of one array (a zero column ahead of each, rows up to the tallest
        window), built in one pass."""
        M, cy, cx = self.shape
        T = len(windows)
        self.wx0 = np.clip(windows[..., 0], 0, cx).ravel()
        self.wy0 = np.clip(windows[..., 1], 0, cy).ravel()
        self.ww = np.maximum(np.clip(windows[..., 2], 0, cx).ravel() - self.wx0, 0)
        self.wh = np.maximum(np.clip(windows[..., 3], 0, cy).ravel() - self.wy0, 0)
        columns = self.ww + 1
        self.col0 = np.cumsum(columns) - columns
        window_of = np.repeat(np.arange(T * M), columns)          # the window of each column
        c = np.arange(columns.sum()) - self.col0[window_of] - 1   # column in the window, -1: its zero column
        r = np.arange(int(self.wh.max(initial=0)))[:, None]
        ys = np.minimum(self.wy0[window_of] + r, cy - 1)
        xs = np.clip(self.wx0[window_of] + c, 0, cx - 1)
        hits = (labels[window_of % M, ys, xs] == window_of // M) & (c >= 0) & (r < self.wh[window_of])
        self.table = np.zeros((len(r) + 1, len(c)), np.int64)
        self.table[1:] = np.cumsum(np.cumsum(hits, axis=0), axis=1)
        self.table[1:] -= self.table[1:, self.col0[window_of]]  # each window's sums start at its zero column

    def fraction(self, cells: np.ndarray, owner: np.ndarray, depth: np.ndarray | None = None,
                 pairs: np.ndarray | None = None) -> np.ndarray:
        """(P, M) share of the rectangles ``cells`` (P, M, 4) that show a target other than
        ``owner`` (P,): of those ``pairs`` marks, and with ``depth`` (P, M) and the targets' depths
        only nearer to the camera than the hypothesis; see :func:`claimed_fraction`."""
        M, cy, cx = self.shape
        owner = np.asarray(owner, np.int64)
        cells = np.asarray(cells, np.int64).reshape(-1, M, 4)
        x0 = np.clip(cells[..., 0], 0, cx)
        y0 = np.clip(cells[..., 1], 0, cy)
        x1 = np.clip(cells[..., 2], 0, cx)
        y1 = np.clip(cells[..., 3], 0, cy)
        area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
        if depth is not None and self.target_depth is None:
            raise ValueError("claimed_fraction: hypothesis depths given, but no target depths")
        if depth is not None or pairs is not None:
            if depth is not None:
                depth = np.asarray(depth, np.float64).reshape(-1, M)
            shown = self._pair_cells(owner, pairs, depth, x0, y0, x1, y1)
        else:
            m = np.arange(M)[None, :]
            sat = self.any_sat
            shown = sat[m, y1, x1] - sat[m, y0, x1] - sat[m, y1, x0] + sat[m, y0, x0]
            own = owner < self.n_windows
            if own.any():
                shown[own] -= self._owner_cells(owner[own], x0[own], y0[own], x1[own], y1[own])
        return np.where(area > 0, shown / np.maximum(area, 1), 0.0)

    def _pair_cells(self, owner, pairs, depth, x0, y0, x1, y1) -> np.ndarray:
        """(P, M) cells of each clipped rectangle that show a target other than its owner, of
        those ``pairs`` marks (or any), and nearer to the camera than its ``depth`` (P, M; None:
        at any depth). Only the (owner, target) pairs where the bounding rectangle of the owner's
        rectangles meets the target's window in some camera (behind the target, with depths) are
        looked up: a few in a crowd."""
        M, P = self.shape[0], len(owner)
        T = self.n_painted
        out = np.zeros((P, M), np.int64)
        if P == 0 or T == 0:
            return out
        A = int(owner.max()) + 1
        counted = counted_targets(owner, pairs, T)
        # each owner's rectangles: bounding cells and the farthest depth per camera
        order = np.argsort(owner, kind="stable")
        first = np.searchsorted(owner[order], np.arange(A))
        last = np.searchsorted(owner[order], np.arange(A), side="right")
        has = last > first
        used = ((x1 > x0) & (y1 > y0))[order]
        big = np.int64(1) << 40
        bounds = np.stack([np.where(used, x0[order], big), np.where(used, y0[order], big),
                           np.where(used, -x1[order], big), np.where(used, -y1[order], big)])
        lo = np.full((4, A, M), big)
        lo[:, has] = np.minimum.reduceat(bounds, first[has], axis=1)
        far = np.full((A, M), np.inf)
        if depth is not None:
            far[:] = -np.inf
            far[has] = np.maximum.reduceat(np.where(used, depth[order], -np.inf), first[has], axis=0)
        lo_x, lo_y, hi_x, hi_y = lo[0], lo[1], -lo[2], -lo[3]
        wx0, wy0 = self.wx0.reshape(-1, M)[:T], self.wy0.reshape(-1, M)[:T]
        wx1, wy1 = wx0 + self.ww.reshape(-1, M)[:T], wy0 + self.wh.reshape(-1, M)[:T]
        meets = ((lo_x[:, None] < wx1[None]) & (hi_x[:, None] > wx0[None]) & (lo_y[:, None] < wy1[None])
                 & (hi_y[:, None] > wy0[None]))  # (A, T, M)
        if depth is not None:
            meets &= far[:, None] > self.target_depth[:T][None]
        counted &= meets.any(axis=2)
        if not counted.any():
            return out
        a, b = np.nonzero(counted)
        rows = np.concatenate([order[first[i]:last[i]] for i in a])
        target = np.repeat(b, last[a] - first[a])
        cells = self._owner_cells(target, x0[rows], y0[rows], x1[rows], y1[rows])
        if depth is not None:
            cells = np.where(self.target_depth[target] < depth[rows], cells, 0)
        for m in range(M):  # a row appears once per pair it is in
            out[:, m] = np.bincount(rows, weights=cells[:, m], minlength=P)
        return out

    def _owner_cells(self, owner, x0, y0, x1, y1) -> np.ndarray:
        """(P, M) cells of each clipped rectangle that show its owner: the rectangle clipped to its
        owner's window and looked up in that window's table."""
        M = self.shape[0]
        k = owner[:, None] * M + np.arange(M)[None, :]
        ox, oy, w, h, first = self.wx0[k], self.wy0[k], self.ww[k], self.wh[k], self.col0[k]
        lx0, lx1 = first + np.clip(x0 - ox, 0, w), first + np.clip(x1 - ox, 0, w)
        ncols = self.table.shape[1]
        r0, r1 = np.clip(y0 - oy, 0, h) * ncols, np.clip(y1 - oy, 0, h) * ncols
        t = self.table.ravel()  # flat lookups: a fifth of the time of 2-d fancy indexing
        return t.take(r1 + lx1) - t.take(r0 + lx1) - t.take(r1 + lx0) + t.take(r0 + lx0)


def claimed_distance(distance: np.ndarray, claimed: np.ndarray) -> np.ndarray:
    """The fused distance d in [0, 1] with the claimed share c of the region counted as
    background: sqrt(1 - sqrt(1 - c) (1 - d^2)); c = 0 leaves d unchanged, c = 1 gives 1."""
    bc = (1.0 - np.asarray(distance, np.float64) ** 2) * np.sqrt(np.clip(1.0 - claimed, 0.0, 1.0))
    return np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))


def unhidden_distance(distance: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    """The colour distance d in [0, 1] of a region, over all its pixels (background in its own bin),
    taken instead over the part that is not hidden, share ``hidden`` h of the region: the foreground
    share grows by 1 / (1 - h), so the Bhattacharyya coefficient 1 - d^2 by 1 / sqrt(1 - h), up to
    1. A region hidden entirely gives 1 (no evidence)."""
    visible = np.clip(1.0 - np.asarray(hidden, np.float64), 0.0, 1.0)
    bc = (1.0 - np.asarray(distance, np.float64) ** 2) / np.sqrt(np.maximum(visible, 1e-12))
    return np.where(visible > 0, np.sqrt(np.clip(1.0 - bc, 0.0, 1.0)), 1.0)
