"""Batched projection of target boxes into every camera (wrapper of ``kernels/project.cl``).

One launch projects the 8 corners of P boxes into M cameras with OpenCV's full distortion model and
returns, per (box, camera), the integer pixel region ``[x0, x1) x [y0, y1)`` (bounding rectangle of
the projected corners, clipped to the image), a flag, the distance from the camera to the box centre
and the image motion of the box centre over one frame. See the kernel's header for the rounding and
the rule for boxes behind a camera (any corner nearer than 1 cm to the image plane: no region).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pyopencl as cl

from mhtrack.camera import Camera
from mhtrack.ops._pool import BufferPool

REGION_BEHIND = 1   # some corner of the box is behind the camera (kernels/mhtrack.h)
REGION_OUTSIDE = 2  # the projected rectangle misses the image
NEAR_M = 0.01       # MHT_NEAR_M: corners nearer than this to the image plane count as behind


def box_corners(positions: np.ndarray, box_size: Sequence[float]) -> np.ndarray:
    """(P, 8, 3) float64 corners of the boxes at ``positions`` (P, 3) (centre of the footprint on
    the floor), in the kernel's order: corner j takes +w/2 if j & 1, +d/2 if j & 2, +h if j & 4."""
    w, d, h = (float(s) for s in box_size)
    j = np.arange(8)
    offsets = np.stack([np.where(j & 1, w / 2, -w / 2), np.where(j & 2, d / 2, -d / 2),
                        np.where(j & 4, h, 0.0)], axis=1)
    return np.asarray(positions, dtype=np.float64)[:, None, :] + offsets[None]


@dataclass
class ProjectedBoxes:
    """Device results of one projection. Element (p, m) is at index ``p * n_cameras + m``.

    regions: int32 (P, M, 4) x0, y0, x1, y1 (pixels, exclusive ends; zeros where flagged);
    flags: int32 (P, M) 0, REGION_BEHIND or REGION_OUTSIDE; distance: float32 (P, M) metres from the
    camera centre to the box centre; motion_px: float32 (P, M, 2) image motion (du, dv) of the box
    centre over one frame, pixels ((0, 0) where undefined).
    """

    regions: cl.Buffer
    flags: cl.Buffer
    distance: cl.Buffer
    motion_px: cl.Buffer
    n_boxes: int
    n_cameras: int

    def read(self, queue: cl.CommandQueue,
             fields=("regions", "flags", "distance", "motion_px")) -> dict[str, np.ndarray]:
        """Copy the results to the host: those of ``fields`` among ``regions``, ``flags``,
        ``distance``, ``motion_px``."""
        P, M = self.n_boxes, self.n_cameras
        shapes = {"regions": ((P, M, 4), np.int32), "flags": ((P, M), np.int32),
                  "distance": ((P, M), np.float32), "motion_px": ((P, M, 2), np.float32)}
        out = {key: np.empty(*shapes[key]) for key in fields}
        if P * M:
            for key, arr in out.items():
                cl.enqueue_copy(queue, arr, getattr(self, key), is_blocking=False)
            queue.finish()
        return out


@dataclass
class ProjectedBounds:
    """Device results of :meth:`BoxProjector.bounds`, camera-major. rects: int32 (M, P, 4) x0, y0,
    x1, y1 (pixels, exclusive ends, clipped; zeros where a corner is behind the camera); in_view:
    uint8 (M, P), every corner in front and inside the image."""

    rects: cl.Buffer
    in_view: cl.Buffer
    n_boxes: int
    n_cameras: int

    def read(self, queue: cl.CommandQueue) -> dict[str, np.ndarray]:
        """Copy the results to the host: ``rects`` (M, P, 4) int32, ``in_view`` (M, P) bool."""
        M, P = self.n_cameras, self.n_boxes
        rects, in_view = np.zeros((M, P, 4), np.int32), np.zeros((M, P), np.uint8)
        if P * M:
            cl.enqueue_copy(queue, rects, self.rects, is_blocking=False)
            cl.enqueue_copy(queue, in_view, self.in_view, is_blocking=True)
        return {"rects": rects, "in_view": in_view.astype(bool)}


class BoxProjector:
    """Projects target boxes of size ``box_size`` (width along x, depth along y, height along z,
    metres) into ``cameras`` (all the same image size is not required here)."""

    def __init__(self, device, cameras: Sequence[Camera], box_size: Sequence[float] = (0.2, 0.3, 1.8)):
        if len(cameras) == 0:
            raise ValueError("BoxProjector needs at least one camera")
        box = tuple(float(s) for s in box_size)
        if len(box) != 3 or not all(np.isfinite(box)) or min(box) <= 0:
            raise ValueError(f"box_size must be three positive lengths (m), got {box_size!r}")
        self.device = device
        self.cameras = list(cameras)
        self.box_size = box
        self.cameras_buffer = device.to_device(np.stack([c.packed() for c in self.cameras]))
        self.kernel = device.kernel("project", "project_boxes")
        self.local = device.local_size_1d(self.kernel, 256)
        self.bounds_kernel = device.kernel("project", "project_box_bounds")
        self.bounds_local = device.local_size_1d(self.bounds_kernel, 256)
        self._pool = BufferPool(device)
        self._zero_velocities = 0  # bytes of the zero-velocity buffer already cleared

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    def project(self, positions: np.ndarray, velocities: np.ndarray | None = None, dt: float = 0.0,
                prefix: str = "") -> ProjectedBoxes:
        """Enqueue the projection of boxes at ``positions`` (P, 3) metres, moving with ``velocities``
        (P, 3) m/s (zeros if None) over ``dt`` seconds. Does not wait; the buffers are reused by the
        next call with the same ``prefix``."""
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"positions must be (P, 3), got shape {pos.shape}")
        P, M = pos.shape[0], self.n_cameras
        if velocities is None:
            vel = None
        else:
            vel = np.ascontiguousarray(velocities, dtype=np.float32)
            if vel.shape != pos.shape:
                raise ValueError(f"velocities must have the shape of positions {pos.shape}, got {vel.shape}")
        if not (np.all(np.isfinite(pos)) and (vel is None or np.all(np.isfinite(vel))) and np.isfinite(dt)):
            raise ValueError("positions, velocities and dt must be finite")
        pool = self._pool
        result = ProjectedBoxes(pool.get(prefix + "regions", P * M * 16), pool.get(prefix + "flags", P * M * 4),
                                pool.get(prefix + "distance", P * M * 4), pool.get(prefix + "motion", P * M * 8),
                                P, M)
        if P == 0:
            return result
        pos_buf = pool.upload(prefix + "positions", pos)
        if vel is None:  # zeros kept on the device: one transfer less per call
            if self._zero_velocities < pos.nbytes:
                cl.enqueue_fill_buffer(self.device.queue, pool.get("zero_velocities", pos.nbytes), np.float32(0),
                                       0, pos.nbytes)
                self._zero_velocities = pos.nbytes
            vel_buf = pool.get("zero_velocities", pos.nbytes)
        else:
            vel_buf = pool.upload(prefix + "velocities", vel)
        w, d, h = self.box_size
        k = self.kernel
        k.set_args(pos_buf, vel_buf, self.cameras_buffer, np.int32(P), np.int32(M),
                   np.float32(w / 2), np.float32(d / 2), np.float32(h), np.float32(dt),
                   result.regions, result.flags, result.distance, result.motion_px)
        cl.enqueue_nd_range_kernel(self.device.queue, k, (self.device.round_up(P * M, self.local),),
                                   (self.local,))
        return result

    def bounds(self, positions: np.ndarray, z_offset: float = 0.0) -> ProjectedBounds:
        """Enqueue the bounding rectangles of the boxes standing on ``positions`` (P, 3) metres
        raised by ``z_offset`` metres (``kernels/project.cl``, ``project_box_bounds``), camera-major
        for the integral images. Does not wait; the buffers are reused by the next call."""
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"positions must be (P, 3), got shape {pos.shape}")
        if not (np.all(np.isfinite(pos)) and np.isfinite(z_offset)):
            raise ValueError("positions and z_offset must be finite")
        P, M = pos.shape[0], self.n_cameras
        pool = self._pool
        result = ProjectedBounds(pool.get("bounds_rects", P * M * 16), pool.get("bounds_in_view", P * M), P, M)
        if P == 0:
            return result
        w, d, h = self.box_size
        k = self.bounds_kernel
        k.set_args(pool.upload("bounds_positions", pos), self.cameras_buffer, np.int32(P), np.int32(M),
                   np.float32(w / 2), np.float32(d / 2), np.float32(h), np.float32(z_offset),
                   result.rects, result.in_view)
        cl.enqueue_nd_range_kernel(self.device.queue, k, (self.device.round_up(P * M, self.bounds_local),),
                                   (self.bounds_local,))
        return result
