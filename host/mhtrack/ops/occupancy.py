"""Host wrapper of ``kernels/occupancy.cl``: the integral image of the foreground masks and the
foreground fraction of axis-aligned rectangles (the detector's floor scan, thesis §3.5.3).

Device buffers (attributes of :class:`Occupancy`, ``cl.Buffer``):

- ``integral``: M planes of (H + 1) x (W + 1) int32; ``integral[c, y, x]`` counts the foreground
  (mask == 255) pixels of camera c with x' < x and y' < y (row and column 0 are zero, as
  ``cv2.integral``). Shadows (127) and background (0) are not counted.
- after :meth:`rectangles`: ``foreground`` and ``area`` (M * R int32) and ``fraction``
  (M * R float32), in the order of the rectangles.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from mhtrack.device import Device

CHUNK = 8  # columns per work-item of integral_columns (kernels/occupancy.cl)


class Occupancy:
    """Integral images and rectangle occupancy for M cameras of H x W pixels."""

    def __init__(self, device: Device, cameras: int, height: int, width: int):
        for name, value in (("cameras", cameras), ("height", height), ("width", width)):
            if int(value) < 1:
                raise ValueError(f"Occupancy: {name} must be >= 1, got {value}")
        self.device = device
        self.cameras, self.height, self.width = int(cameras), int(height), int(width)
        self._rows = device.kernel("occupancy", "integral_rows")
        self._columns = device.kernel("occupancy", "integral_columns")
        self._rects = device.kernel("occupancy", "rect_occupancy")
        self._local_rows = device.local_size_1d(self._rows, 16)
        self._local_columns = device.local_size_1d(self._columns, 8)
        self._local_rects = device.local_size_1d(self._rects, 256)
        self.integral = device.empty(4 * self.cameras * (self.height + 1) * (self.width + 1))
        self._capacity = 0
        self.count = 0
        self.rects = self.foreground = self.area = self.fraction = None

    def integrate(self, mask) -> None:
        """Queue the integral images of ``mask``: bgsub's device buffer (M*H*W uint8) or an
        (M, H, W) uint8 array (255 = foreground). Does not wait."""
        if isinstance(mask, cl.Buffer):
            if mask.size < self.cameras * self.height * self.width:
                raise ValueError(f"mask buffer holds {mask.size} bytes, needs "
                                 f"{self.cameras * self.height * self.width}")
            buffer = mask
        else:
            mask = np.asarray(mask)
            if mask.dtype != np.uint8 or mask.shape != (self.cameras, self.height, self.width):
                raise ValueError(f"mask must be uint8 of shape {(self.cameras, self.height, self.width)}, "
                                 f"got {mask.dtype} {mask.shape}")
            buffer = self.device.to_device(mask)
        q, w, h = self.device.queue, np.int32(self.width), np.int32(self.height)
        self._rows.set_args(buffer, self.integral, w, h)
        cl.enqueue_nd_range_kernel(q, self._rows, (self.device.round_up(self.height + 1, self._local_rows),
                                                   self.cameras), (self._local_rows, 1))
        self._columns.set_args(self.integral, w, h)
        column_items = -(-self.width // CHUNK)
        cl.enqueue_nd_range_kernel(q, self._columns, (self.device.round_up(column_items, self._local_columns),
                                                      self.cameras), (self._local_columns, 1))

    def read_integral(self) -> np.ndarray:
        """(M, H + 1, W + 1) int32 integral images."""
        out = np.empty((self.cameras, self.height + 1, self.width + 1), np.int32)
        cl.enqueue_copy(self.device.queue, out, self.integral)
        return out

    def _ensure(self, count: int) -> None:
        if count > self._capacity:
            self._capacity = max(count, 2 * self._capacity)
            n = self.cameras * self._capacity
            self.rects = self.device.empty(16 * n)
            self.foreground = self.device.empty(4 * n)
            self.area = self.device.empty(4 * n)
            self.fraction = self.device.empty(4 * n)

    def rectangles(self, rects, count: int | None = None, read: bool = True):
        """Foreground fraction of rectangles, from the last :meth:`integrate`.

        ``rects``: (M, R, 4) int32 ``(x0, y0, x1, y1)`` in pixels, the rectangle holding pixels
        x0 <= x < x1, y0 <= y < y1 of its camera; or a device buffer of M*R int4 in that layout
        (then give ``count`` = R). Parts outside the image are clipped; a rectangle empty after
        clipping has fraction 0 and area 0.

        Returns ``(fraction, foreground, area)`` as (M, R) float32, int32, int32 arrays when
        ``read`` (waits for the device), else None (results stay in the attributes' buffers).
        """
        if isinstance(rects, cl.Buffer):
            if count is None:
                raise ValueError("rectangles: give count (rectangles per camera) with a device buffer")
            count = int(count)
            if rects.size < 16 * self.cameras * count:
                raise ValueError(f"rects buffer holds {rects.size} bytes, needs {16 * self.cameras * count}")
            self._ensure(count)
            source = rects
        else:
            rects = np.asarray(rects)
            if rects.ndim != 3 or rects.shape[0] != self.cameras or rects.shape[2] != 4:
                raise ValueError(f"rects must have shape ({self.cameras}, R, 4), got {rects.shape}")
            if not np.issubdtype(rects.dtype, np.integer):
                raise ValueError(f"rects must be integer pixel bounds, got {rects.dtype}")
            count = rects.shape[1]
            self._ensure(count)
            if count:
                host = np.ascontiguousarray(np.clip(rects, -2**31, 2**31 - 1), dtype=np.int32)
                cl.enqueue_copy(self.device.queue, self.rects, host)
            source = self.rects
        self.count = count
        if count:
            self._rects.set_args(source, self.integral, self.foreground, self.area, self.fraction,
                                 np.int32(count), np.int32(self.width), np.int32(self.height))
            cl.enqueue_nd_range_kernel(self.device.queue, self._rects,
                                       (self.device.round_up(count, self._local_rects), self.cameras),
                                       (self._local_rects, 1))
        if not read:
            return None
        shape = (self.cameras, count)
        fraction, fg, area = np.zeros(shape, np.float32), np.zeros(shape, np.int32), np.zeros(shape, np.int32)
        if count:
            q = self.device.queue
            cl.enqueue_copy(q, fraction, self.fraction)
            cl.enqueue_copy(q, fg, self.foreground)
            cl.enqueue_copy(q, area, self.area)
        return fraction, fg, area
