"""Occlusion test of the targets in every camera (wrapper of ``kernels/occlusion.cl``, thesis §3.5.4).

The targets' boxes are projected (``kernels/project.cl``), their regions painted far-to-near into a
label raster per camera at ``downscale``, and each target's ``visible_fraction`` in each camera is
the share of its region's raster cells that show it. A target behind a camera or outside its image
has visible fraction 0. The union mask of all regions per camera is built on the device for the
background update, in the same launch as the label raster, when asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pyopencl as cl

from mhtrack.camera import Camera
from mhtrack.ops._pool import BufferPool
from mhtrack.ops.project import BoxProjector, ProjectedBoxes


def raster_cells(regions: np.ndarray, downscale: int) -> np.ndarray:
    """Cells of the occlusion raster that regions (..., 4) x0, y0, x1, y1 (pixels, exclusive ends)
    touch, as the occlusion kernel counts them: [floor(x0 / ds), ceil(x1 / ds)) x [floor(y0 / ds),
    ceil(y1 / ds))."""
    r = np.asarray(regions, np.int64)
    ds = int(downscale)
    return np.concatenate([r[..., :2] // ds, -(-r[..., 2:] // ds)], axis=-1)


@dataclass
class OcclusionResult:
    """visible_fraction: float32 (T, M) in [0, 1]; boxes: the targets' projections (device);
    labels: device int32 (M, cells_y, cells_x), index of the visible target per cell, -1 for none;
    union_mask: device uint8 (M, H, W), 255 inside any target's region (None when not asked for);
    regions: int32 (T, M, 4) and distance: float32 (T, M), the painted regions and their distances
    from the cameras (``ProjectedBoxes``), on the host (read with the visible fractions)."""

    visible_fraction: np.ndarray
    boxes: ProjectedBoxes
    labels: cl.Buffer
    union_mask: cl.Buffer | None
    regions: np.ndarray
    distance: np.ndarray


class OcclusionTest:
    """Occlusion raster for ``cameras`` (all of one image size) at ``downscale`` (config
    ``occlusion.downscale``), for target boxes of ``box_size`` metres (config ``tracker.box_size``)."""

    def __init__(self, device, cameras: Sequence[Camera], downscale: int = 4,
                 box_size: Sequence[float] = (0.2, 0.3, 1.8)):
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) > 1:
            raise ValueError(f"all cameras must have one image size, got {sorted(sizes)}")
        if int(downscale) < 1:
            raise ValueError(f"downscale must be >= 1, got {downscale}")
        self.device = device
        self.projector = BoxProjector(device, cameras, box_size)
        self.n_cameras = len(cameras)
        self.width, self.height = sizes.pop()
        self.downscale = int(downscale)
        self.cells_x = -(-self.width // self.downscale)
        self.cells_y = -(-self.height // self.downscale)
        program = device.program("occlusion")
        self._k = {n: device.kernel_from(program, n) for n in ("label_raster", "visible_fraction")}
        self._local_raster = device.local_size_2d(self._k["label_raster"], (16, 1))
        self._local_fraction = device.local_size_1d(self._k["visible_fraction"], 64)
        self._pool = BufferPool(device)

    def compute(self, positions: np.ndarray, union_mask: bool = True) -> OcclusionResult:
        """Visible fraction of the targets at ``positions`` (T, 3) metres (T may be 0); the union
        mask too if ``union_mask`` (it costs about as much as the rest)."""
        pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        T, M = len(pos), self.n_cameras
        boxes = self.projector.project(pos, prefix="occlusion")
        pool = self._pool
        labels = pool.get("labels", M * self.cells_y * self.cells_x * 4)
        mask = pool.get("union_mask", M * self.height * self.width)
        regions = boxes.regions if T else pool.get("no_regions", 16)
        distance = boxes.distance if T else pool.get("no_distance", 4)
        queue, r = self.device.queue, self.device.round_up
        k = self._k["label_raster"]
        k.set_args(regions, distance, np.int32(T), np.int32(M), np.int32(self.cells_x), np.int32(self.cells_y),
                   np.int32(self.downscale), np.int32(self.width), np.int32(self.height),
                   np.int32(bool(union_mask)), labels, mask)
        lx, ly = self._local_raster
        cl.enqueue_nd_range_kernel(queue, k, (r(self.cells_y, lx), r(M, ly)), (lx, ly))
        fraction = np.zeros((T, M), np.float32)
        painted, painted_distance = np.zeros((T, M, 4), np.int32), np.zeros((T, M), np.float32)
        if T:
            out = pool.get("fraction", T * M * 4)
            local = self._local_fraction
            k = self._k["visible_fraction"]
            k.set_args(labels, regions, np.int32(M), np.int32(self.cells_x), np.int32(self.cells_y),
                       np.int32(self.downscale), out, cl.LocalMemory(4 * local))
            cl.enqueue_nd_range_kernel(self.device.queue, k, (T * M * local,), (local,))
            cl.enqueue_copy(queue, painted, regions, is_blocking=False)
            cl.enqueue_copy(queue, painted_distance, distance, is_blocking=False)
            cl.enqueue_copy(queue, fraction, out, is_blocking=True)
        return OcclusionResult(fraction, boxes, labels, mask if union_mask else None, painted, painted_distance)

    def read_labels(self, result: OcclusionResult) -> np.ndarray:
        """(M, cells_y, cells_x) int32 label raster on the host (for tests and displays)."""
        out = np.empty((self.n_cameras, self.cells_y, self.cells_x), np.int32)
        cl.enqueue_copy(self.device.queue, out, result.labels, is_blocking=True)
        return out

    def read_union_mask(self, result: OcclusionResult) -> np.ndarray:
        """(M, H, W) uint8 union mask on the host."""
        if result.union_mask is None:
            raise ValueError("read_union_mask: the occlusion test was computed without the union mask")
        out = np.empty((self.n_cameras, self.height, self.width), np.uint8)
        cl.enqueue_copy(self.device.queue, out, result.union_mask, is_blocking=True)
        return out
