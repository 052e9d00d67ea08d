"""Pixels claimed by other targets, on the device (wrapper of ``kernels/claimed.cl``).

The counts of :func:`mhtrack.tracking.claimed.claimed_fraction` (its CPU reference) for regions
projected on the device, looked up in an occlusion raster still on the device: no raster leaves
it. The tables of one raster are built once (:meth:`ClaimedCounts.tables`) and answer every
question about it (the particles, the references waiting for a clean view, the candidates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from mhtrack.ops._pool import BufferPool
from mhtrack.ops.occlusion import OcclusionResult, OcclusionTest, raster_cells
from mhtrack.ops.project import ProjectedBoxes


@dataclass
class ClaimedTables:
    """The summed-area tables of one label raster, one per (target, camera) window, on the device.

    windows: int32 (T, M, 4) clipped cell rectangles cx0, cy0, cx1, cy1 of the targets' painted
    regions; target_depth: float32 (T, M) their distances from the cameras, m."""

    windows: np.ndarray
    target_depth: np.ndarray
    windows_buffer: cl.Buffer
    offsets_buffer: cl.Buffer
    depth_buffer: cl.Buffer
    tables_buffer: cl.Buffer

    @property
    def n_targets(self) -> int:
        return len(self.windows)


class ClaimedCounts:
    """Claimed-cell counts over the label rasters of ``occlusion`` (an :class:`OcclusionTest`)."""

    def __init__(self, device, occlusion: OcclusionTest):
        self.device = device
        self.occlusion = occlusion
        program = device.program("claimed")
        self._tables = device.kernel_from(program, "claimed_tables")
        self._counts = device.kernel_from(program, "claimed_counts")
        self._local_tables = device.local_size_1d(self._tables, 64)
        self._local_counts = device.local_size_1d(self._counts, 256)
        self._pool = BufferPool(device)

    def tables(self, test: OcclusionResult) -> ClaimedTables:
        """The tables of the raster of ``test``, which must still be the one in the occlusion
        test's device buffers (the last one computed); the windows are sized from its painted
        regions, already on the host."""
        occ = self.occlusion
        T, M = test.regions.shape[:2]
        limits = np.array([occ.cells_x, occ.cells_y] * 2)
        windows = np.clip(raster_cells(test.regions, occ.downscale), 0, limits).astype(np.int32)
        extent = np.maximum(windows[..., 2:] - windows[..., :2], 0) + 1
        size = (extent[..., 0] * extent[..., 1]).ravel()
        offsets = (np.cumsum(size) - size).astype(np.int32)
        depth = np.ascontiguousarray(test.distance, np.float32)
        dev = self.device
        tables = ClaimedTables(windows, depth, dev.to_device(windows if T else np.zeros(4, np.int32)),
                               dev.to_device(offsets if T else np.zeros(1, np.int32)),
                               dev.to_device(depth if T else np.zeros(1, np.float32)),
                               dev.empty(4 * max(int(size.sum()), 1)))
        if T:
            k, local = self._tables, self._local_tables
            k.set_args(test.labels, tables.windows_buffer, tables.offsets_buffer, np.int32(M),
                       np.int32(occ.cells_x), np.int32(occ.cells_y), tables.tables_buffer)
            cl.enqueue_nd_range_kernel(dev.queue, k, (T * M * local,), (local,))
        return tables

    def counts(self, tables: ClaimedTables, boxes: ProjectedBoxes, owner: np.ndarray,
               counted: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each region of ``boxes`` (P hypotheses x M cameras, projected on the device), int32
        (P, M) each: the cells that show a counted target, those of them that show a target nearer
        to the camera than the hypothesis, and the cells the region touches (clipped to the
        raster).

        Args:
            owner: (P,) int, each hypothesis's owner row of ``counted``.
            counted: (A, T) bool, whether target t's cells count for owner a (an owner at A or
                beyond counts nothing); its own cells should not be marked.
        """
        occ = self.occlusion
        P, M = boxes.n_boxes, boxes.n_cameras
        owner = np.ascontiguousarray(owner, np.int32)
        counted = np.ascontiguousarray(counted, np.uint8)
        if owner.shape != (P,):
            raise ValueError(f"owner must have shape ({P},), got {owner.shape}")
        if counted.ndim != 2 or counted.shape[1] != tables.n_targets:
            raise ValueError(f"counted must be (owners, {tables.n_targets}), got {counted.shape}")
        out = np.zeros((3, P, M), np.int32)
        if P == 0:
            return out[0], out[1], out[2]
        dev, pool = self.device, self._pool
        owner_buffer = pool.upload("owner", owner)
        counted_buffer = pool.upload("counted", counted)
        result = pool.get("result", out.nbytes)
        k, local = self._counts, self._local_counts
        k.set_args(boxes.regions, boxes.distance, owner_buffer, counted_buffer, tables.windows_buffer,
                   tables.offsets_buffer, tables.depth_buffer, tables.tables_buffer, np.int32(P), np.int32(M),
                   np.int32(tables.n_targets), np.int32(len(counted)), np.int32(occ.cells_x), np.int32(occ.cells_y),
                   np.int32(occ.downscale), result)
        cl.enqueue_nd_range_kernel(dev.queue, k, (dev.round_up(P * M, local),), (local,))
        cl.enqueue_copy(dev.queue, out, result, is_blocking=True)
        return out[0], out[1], out[2]
