"""Host wrapper of ``kernels/pom.cl``: the Probabilistic Occupancy Map's mean-field iterations
(Fleuret et al., PAMI 2008) on the device. Its CPU reference is ``tests/reference/pom.py``.

The map works at a block resolution: each view's foreground is the share of foreground pixels in
block x block tiles, read from the full-resolution integral images of :class:`Occupancy`. Each
cell's box is given in every view as strips (``mhtrack.tracking.detection.silhouette_strips``)
at that resolution (:func:`block_strips`). A batch of iterations runs without a host round trip;
the host reads the occupancy between batches to test convergence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from mhtrack.device import Device

Q_MIN = 1e-6  # occupancies are kept within [Q_MIN, 1 - Q_MIN] (kernels/pom.cl): log(1 - q) stays finite
CHUNK = 8  # columns per work-item of absence_columns (kernels/pom.cl)


@dataclass(frozen=True)
class PomParams:
    """The map's model: ``prior`` ε, the occupancy of a cell before any view is seen; ``sigma``,
    the scale of the distance between a view's foreground and the synthetic image (smaller
    trusts the views more); ``damping``, the share of the old occupancy kept at each update (the
    mean-field updates run on all cells at once and oscillate undamped); ``noise``, the share of
    each view that may stay unexplained."""

    prior: float = 0.01
    sigma: float = 0.01
    damping: float = 0.8
    noise: float = 0.01

    def __post_init__(self):
        if not 0.0 < self.prior < 1.0:
            raise ValueError(f"PomParams: prior must lie in (0, 1), got {self.prior}")
        if not self.sigma > 0.0:
            raise ValueError(f"PomParams: sigma must be > 0, got {self.sigma}")
        if not 0.0 <= self.damping < 1.0:
            raise ValueError(f"PomParams: damping must lie in [0, 1), got {self.damping}")
        if not self.noise > 0.0:
            raise ValueError(f"PomParams: noise must be > 0, got {self.noise}")


def block_strips(strips: np.ndarray, block: int, height: int, width: int) -> np.ndarray:
    """Strips in full-resolution pixels (..., 4) x0, y0, x1, y1 (exclusive ends) as strips of
    block x block tiles, every tile they touch, clipped to the (height, width) tiles of the map:
    (..., 4) int32."""
    s = np.asarray(strips, np.int64)
    # x outwards (every tile touched); y rounded alike at both ends, so that the strips of one
    # silhouette, which share their row limits, stay disjoint
    rows = np.floor(s[..., [1, 3]] / block + 0.5).astype(np.int64)
    out = np.stack([s[..., 0] // block, rows[..., 0], -(-s[..., 2] // block), rows[..., 1]], -1)
    out[(s[..., 2] <= s[..., 0]) | (s[..., 3] <= s[..., 1])] = 0
    return clipped_strips(out, height, width)


def clipped_strips(strips: np.ndarray, height: int, width: int) -> np.ndarray:
    """Strips (..., 4) x0, y0, x1, y1 clipped to a map of (height, width) tiles, those left empty
    as zeros: (..., 4) int32."""
    s = np.asarray(strips, np.int64).copy()
    s[..., [0, 2]] = np.clip(s[..., [0, 2]], 0, width)
    s[..., [1, 3]] = np.clip(s[..., [1, 3]], 0, height)
    s[(s[..., 2] <= s[..., 0]) | (s[..., 3] <= s[..., 1])] = 0
    return np.ascontiguousarray(s, np.int32)


def corner_lists(strips: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The difference image of the strips (M, K, S, 4) as lists per pixel: ``start`` (M*H*W + 1,)
    int32 and ``cell`` int32, where pixel p = (c*H + y)*W + x holds the corners
    ``cell[start[p]:start[p + 1]]``, each (k + 1) for a strip's top-left or bottom-right corner and
    -(k + 1) for the other two. Corners on the right or bottom edge fall outside and are left out."""
    M, K, S, _ = strips.shape
    s = clipped_strips(strips, height, width).astype(np.int64)
    valid = (s[..., 2] > s[..., 0]) & (s[..., 3] > s[..., 1])
    cam = np.broadcast_to(np.arange(M)[:, None, None], (M, K, S))[valid]
    code = np.broadcast_to(np.arange(1, K + 1)[None, :, None], (M, K, S))[valid]
    x0, y0, x1, y1 = (s[..., i][valid] for i in range(4))
    xs = np.concatenate([x0, x1, x0, x1])
    ys = np.concatenate([y0, y0, y1, y1])
    codes = np.concatenate([code, -code, -code, code])
    cams = np.tile(cam, 4)
    keep = (xs < width) & (ys < height)
    key = ((cams * height + ys) * width + xs)[keep]
    order = np.argsort(key, kind="stable")
    start = np.searchsorted(key[order], np.arange(M * height * width + 1)).astype(np.int32)
    return start, codes[keep][order].astype(np.int32)


class OccupancyMap:
    """POM for K floor cells seen by M cameras, on maps of ``height`` x ``width`` tiles.

    ``strips``: (M, K, S, 4) int each cell's box in each view as S disjoint strips in tiles
    (:func:`block_strips`), clipped to the map here; empty strips have x1 <= x0 or y1 <= y0. The
    occupancy is in :attr:`q` ((K,) float32 after :meth:`solve`)."""

    def __init__(self, device: Device, strips: np.ndarray, height: int, width: int,
                 params: PomParams = PomParams()):
        strips = np.asarray(strips)
        if strips.ndim != 4 or strips.shape[3] != 4 or min(strips.shape[:3]) < 1:
            raise ValueError(f"strips must have shape (M, K, S, 4) with M, K, S >= 1, got {strips.shape}")
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"OccupancyMap: the map needs at least one tile, got {height} x {width}")
        self.device, self.params = device, params
        self.cameras, self.cells, self.n_strips = strips.shape[:3]
        self.height, self.width = int(height), int(width)
        program = device.program("pom")
        self._block = device.kernel_from(program, "block_foreground")
        self._total = device.kernel_from(program, "foreground_total")
        self._rows = device.kernel_from(program, "absence_rows")
        self._columns = device.kernel_from(program, "absence_columns")
        self._integral = device.kernel_from(program, "absence_integral")
        self._update = device.kernel_from(program, "update_occupancy")
        self._local_rows = device.local_size_1d(self._rows, 16)
        self._local_columns = device.local_size_1d(self._columns, 16)
        self._local_integral = device.local_size_1d(self._integral, 16)
        self._local_update = device.local_size_1d(self._update, 64)
        self._local_block = device.local_size_2d(self._block, (16, 8))
        strips = clipped_strips(strips, self.height, self.width)
        start, cell = corner_lists(strips, self.height, self.width)
        self._start = device.to_device(start)
        self._cell = device.to_device(cell if len(cell) else np.zeros(1, np.int32))
        self._strips = device.to_device(strips)
        M, h, w, K = self.cameras, self.height, self.width, self.cells
        self.foreground = device.empty(4 * M * h * w)
        self._foreground_total = device.empty(4 * M)
        self._log_row = device.empty(4 * M * h * w)
        self._col_g = device.empty(4 * M * h * w)
        self._col_bg = device.empty(4 * M * h * w)
        self._ii = device.empty(8 * M * (h + 1) * (w + 1))
        self._q = device.empty(4 * K)
        self._log_absence = device.empty(4 * K)
        self._change = device.empty(4 * K)
        self._fixed = device.empty(K)
        self._views = device.empty(M)
        self.q = np.full(K, params.prior, np.float32)
        self.iterations = 0
        # an iteration's arguments never change: set once, so that an iteration only queues
        hw = (np.int32(w), np.int32(h))
        self._rows.set_args(self._start, self._cell, self._log_absence, self._log_row, *hw)
        self._columns.set_args(self._log_row, self.foreground, self._col_g, self._col_bg, *hw)
        self._integral.set_args(self._col_g, self._col_bg, self._ii, *hw)
        self._update.set_args(self._strips, self._ii, self._foreground_total, self._views, self._fixed,
                              self._q, self._log_absence, self._change, np.int32(K), np.int32(M),
                              np.int32(self.n_strips), *hw, np.float32(np.log((1 - params.prior) / params.prior)),
                              np.float32(1.0 / params.sigma), np.float32(params.damping), np.float32(params.noise))

    def set_foreground(self, foreground: np.ndarray) -> None:
        """The views' foreground, (M, height, width) float in [0, 1]."""
        foreground = np.asarray(foreground)
        if foreground.shape != (self.cameras, self.height, self.width):
            raise ValueError(f"foreground must have shape {(self.cameras, self.height, self.width)}, "
                             f"got {foreground.shape}")
        cl.enqueue_copy(self.device.queue, self.foreground, np.ascontiguousarray(foreground, np.float32))
        self._queue_total()

    def foreground_from(self, mask_integral: cl.Buffer, image_height: int, image_width: int,
                        block: int) -> None:
        """The views' foreground as the share of foreground pixels in each block x block tile, from
        the full-resolution integral images (M x (H + 1) x (W + 1) int32, :attr:`Occupancy.integral`)
        of ``image_height`` x ``image_width`` images; the map must be ceil(H / block) x
        ceil(W / block) tiles. Does not wait."""
        h, w = -(-int(image_height) // int(block)), -(-int(image_width) // int(block))
        if (h, w) != (self.height, self.width):
            raise ValueError(f"{image_width}x{image_height} images in blocks of {block} make "
                             f"{w}x{h} tiles; the map has {self.width}x{self.height}")
        self._block.set_args(mask_integral, self.foreground, np.int32(image_width), np.int32(image_height),
                             np.int32(block), np.int32(w), np.int32(h))
        lx, ly = self._local_block
        r = self.device.round_up
        cl.enqueue_nd_range_kernel(self.device.queue, self._block, (r(w, lx), r(h, ly), self.cameras),
                                   (lx, ly, 1))
        self._queue_total()

    def read_foreground(self) -> np.ndarray:
        """(M, height, width) float32, the foreground the map explains."""
        out = np.empty((self.cameras, self.height, self.width), np.float32)
        cl.enqueue_copy(self.device.queue, out, self.foreground)
        return out

    def _queue_total(self) -> None:
        self._total.set_args(self.foreground, self._foreground_total, np.int32(self.height * self.width),
                             np.int32(self.cameras))
        cl.enqueue_nd_range_kernel(self.device.queue, self._total, (self.cameras,), None)

    def _queue_iteration(self) -> None:
        d, q, M = self.device, self.device.queue, self.cameras
        cl.enqueue_nd_range_kernel(q, self._rows, (d.round_up(self.height, self._local_rows), M),
                                   (self._local_rows, 1))
        column_items = -(-self.width // CHUNK)
        cl.enqueue_nd_range_kernel(q, self._columns, (d.round_up(column_items, self._local_columns), M),
                                   (self._local_columns, 1))
        cl.enqueue_nd_range_kernel(q, self._integral, (d.round_up(self.height + 1, self._local_integral), M),
                                   (self._local_integral, 1))
        cl.enqueue_nd_range_kernel(q, self._update, (d.round_up(self.cells, self._local_update),),
                                   (self._local_update,))

    def solve(self, max_iterations: int = 100, tolerance: float = 1e-4, batch: int = 10,
              initial: np.ndarray | None = None, fixed: np.ndarray | None = None,
              views: np.ndarray | None = None) -> np.ndarray:
        """Iterate from ``initial`` (K,) (default: the prior everywhere) until no cell's occupancy
        changes by more than ``tolerance`` in an iteration, or ``max_iterations``; the test runs
        between batches of ``batch`` iterations. ``fixed`` (K,) bool: cells that keep their
        initial occupancy (known people). ``views`` (M,) bool: the cameras whose foreground counts
        (default all). Returns (K,) float32 occupancy, also in :attr:`q`;
        :attr:`iterations` says how many ran."""
        K = self.cells
        q0 = np.full(K, self.params.prior, np.float32) if initial is None else np.asarray(initial, np.float32)
        if q0.shape != (K,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"initial must be {K} finite occupancies")
        q0 = np.clip(q0, Q_MIN, 1 - Q_MIN).astype(np.float32)
        keep = np.zeros(K, np.uint8) if fixed is None else np.asarray(fixed, bool).astype(np.uint8)
        if keep.shape != (K,):
            raise ValueError(f"fixed must have shape ({K},), got {keep.shape}")
        used = np.ones(self.cameras, np.uint8) if views is None else np.asarray(views, bool).astype(np.uint8)
        if used.shape != (self.cameras,):
            raise ValueError(f"views must have shape ({self.cameras},), got {used.shape}")
        queue = self.device.queue
        cl.enqueue_copy(queue, self._views, used)
        cl.enqueue_copy(queue, self._q, q0)
        cl.enqueue_copy(queue, self._log_absence, np.log1p(-q0.astype(np.float64)).astype(np.float32))
        cl.enqueue_copy(queue, self._fixed, keep)
        change = np.empty(K, np.float32)
        done = 0
        while done < max_iterations:
            n = min(int(batch), max_iterations - done)
            for _ in range(n):
                self._queue_iteration()
            done += n
            cl.enqueue_copy(queue, change, self._change)
            if float(change.max(initial=0.0)) <= tolerance:
                break
        cl.enqueue_copy(queue, self.q, self._q)
        self.iterations = done
        return self.q.copy()
