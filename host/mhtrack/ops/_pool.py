"""Device buffers kept between frames by the kernel wrappers, grown when a frame needs more."""

from __future__ import annotations

import numpy as np
import pyopencl as cl


class BufferPool:
    """Named read-write device buffers of at least the requested size, reused between calls."""

    def __init__(self, device):
        self.device = device
        # sizes kept here: asking OpenCL for a buffer's size can wait for the kernels that use it (PoCL)
        self._buffers: dict[str, tuple[cl.Buffer, int]] = {}

    def get(self, name: str, nbytes: int) -> cl.Buffer:
        nbytes = max(4, int(nbytes))
        buf, size = self._buffers.get(name, (None, 0))
        if buf is None or size < nbytes:
            buf = self.device.empty(nbytes)
            self._buffers[name] = (buf, nbytes)
        return buf

    def upload(self, name: str, array: np.ndarray) -> cl.Buffer:
        """Copy ``array`` (C-contiguous) into the pool buffer ``name`` (non-blocking)."""
        array = np.ascontiguousarray(array)
        buf = self.get(name, array.nbytes)
        if array.nbytes:
            cl.enqueue_copy(self.device.queue, buf, array, is_blocking=False)
        return buf
