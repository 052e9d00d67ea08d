"""Device buffers kept between frames by the kernel wrappers: grown when a frame needs more, made
anew smaller when one needs far less."""

from __future__ import annotations

import ctypes

import numpy as np
import pyopencl as cl

# A buffer more than SHRINK_FACTOR times a request, and over SHRINK_MIN_BYTES, is made anew at the
# request's size: one grown for a large frame (a particle budget raised online, then lowered) would
# otherwise hold its memory, the device's or under PoCL the host's, for as long as the pool lives.
# Smaller ones are kept, so that names asked for at several sizes in a frame are not made anew each time.
SHRINK_FACTOR = 4
SHRINK_MIN_BYTES = 1 << 20

try:
    _malloc_trim = ctypes.CDLL(None).malloc_trim
except (AttributeError, OSError, TypeError):  # a C library other than glibc's
    _malloc_trim = None


def return_freed_memory() -> None:
    """Hand the free pages of the C heap back to the system. glibc keeps blocks freed there: once
    a large block is freed it raises its mmap threshold to that size (up to 32 MiB), so that the
    next ones of that size (a large frame's arrays, PoCL's buffers) come from the heap, which it
    shrinks only from the top. Nothing where the C library is not glibc."""
    if _malloc_trim is not None:
        _malloc_trim(0)


class BufferPool:
    """Named read-write device buffers of at least the requested size, reused between calls, and
    made anew smaller once a request needs far less (``SHRINK_FACTOR``)."""

    def __init__(self, device):
        self.device = device
        # sizes kept here: asking OpenCL for a buffer's size can wait for the kernels that use it (PoCL)
        self._buffers: dict[str, tuple[cl.Buffer, int]] = {}

    def get(self, name: str, nbytes: int) -> cl.Buffer:
        nbytes = max(4, int(nbytes))
        buf, size = self._buffers.get(name, (None, 0))
        shrink = size > SHRINK_FACTOR * nbytes and size > SHRINK_MIN_BYTES
        if buf is None or size < nbytes or shrink:
            if shrink:
                self._buffers.pop(name)
                del buf
                return_freed_memory()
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
