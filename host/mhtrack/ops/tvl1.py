"""Host wrapper of ``kernels/tvl1.cl``: TV-L1 optical flow of M cameras at once.

Frames are pushed one frame set at a time (:meth:`TVL1Flow.push`); each push builds that frame's
pyramid (levels and centred gradients) on the device, where it stays, so the next flow reuses it as
the first image. :meth:`TVL1Flow.compute` then queues the whole coarse-to-fine scheme for all
cameras without waiting for the device, except for a lagging look at the convergence flags every
few iterations (so that launches stop once every camera has converged).

Units: input grey images (M, H, W) uint8 (0..255) or float32 (0..1, as OpenCV takes float
images); the flow is (M, H', W', 2) float32, (dx, dy) in pixels per frame **at the flow's scale**
(H' = round(H * image_scale), W' likewise); :meth:`TVL1Flow.read` can return it rescaled to the
input resolution.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields

import numpy as np
import pyopencl as cl

from mhtrack.device import Device, typed_kernel

_RESET_LEVEL, _BEGIN_WARP, _AFTER_ITERATE, _AFTER_MEDIAN = 0, 1, 2, 3
_MIN_LEVEL_SIZE = 16  # OpenCV stops its pyramid before a side falls under 16 px
HALO = 2  # zero border around every level plane (kernels/tvl1.cl)
VEC = 8  # pixels of a row per work-item in the vector kernels (kernels/tvl1.cl)


@dataclass(frozen=True)
class TVL1Params:
    """The scheme's parameters (see ``[flow]`` in the configuration for their meaning)."""

    tau: float = 0.25
    lambda_: float = 0.15
    theta: float = 0.3
    scales: int = 5
    scale_step: float = 0.8
    warps: int = 5
    epsilon: float = 0.01
    inner_iterations: int = 30
    outer_iterations: int = 10
    median_filter: int = 5


# OpenCV's DualTVL1OpticalFlow defaults (gamma = 0, useInitialFlow = false): per warp, up to 10
# rounds of [5x5 median of u, up to 30 primal-dual iterations], all stopping once the summed squared
# update falls to epsilon^2 * pixels.
PRESETS: dict[str, TVL1Params] = {
    "opencv": TVL1Params(),
    # For tracking at 376x240: 4 halving levels, one warp each of 2 x [3x3 median, 6 iterations]
    # (docs/benchmarks.md#tvl1 has its speed and accuracy).
    "realtime": TVL1Params(scales=4, scale_step=0.5, warps=1, inner_iterations=6, outer_iterations=2,
                           median_filter=3),
}


def params_from_config(flow_cfg) -> TVL1Params:
    """The parameters that ``[flow]`` puts in force: its preset, or the keys as given for 'custom'."""
    if flow_cfg.preset != "custom":
        return PRESETS[flow_cfg.preset]
    return TVL1Params(**{f.name: getattr(flow_cfg, f.name) for f in fields(TVL1Params)})


def level_sizes(height: int, width: int, scales: int, scale_step: float) -> list[tuple[int, int]]:
    """(H, W) of every pyramid level, finest first (sizes rounded like OpenCV's resize)."""
    sizes = [(height, width)]
    for _ in range(1, scales):
        h, w = sizes[-1]
        nh, nw = int(np.rint(h * scale_step)), int(np.rint(w * scale_step))
        if nh < _MIN_LEVEL_SIZE or nw < _MIN_LEVEL_SIZE:
            break
        sizes.append((nh, nw))
    return sizes


def _zeros(device: Device, nbytes: int) -> cl.Buffer:
    buf = device.empty(nbytes)
    cl.enqueue_fill_buffer(device.queue, buf, np.float32(0), 0, nbytes)
    return buf


def level_pitch(w: int) -> int:
    """Floats per padded row: the row rounded up to VEC pixels, plus the halo on both sides."""
    return -(-w // VEC) * VEC + 2 * HALO


def padded_plane_bytes(h: int, w: int) -> int:
    """Bytes of one float32 level plane with its halo: (H + 2 HALO) rows of :func:`level_pitch`."""
    return (h + 2 * HALO) * level_pitch(w) * 4


class _Pyramid:
    """One frame set's levels: images (M, H_s, W_s) as padded planes, and what the warp samples,
    (M, H_s, W_s, 4) float32 = (image, d/dx, d/dy, 0) with centred differences."""

    def __init__(self, device: Device, cameras: int, sizes):
        self.images = [_zeros(device, cameras * padded_plane_bytes(h, w)) for h, w in sizes]
        self.taps = [_zeros(device, cameras * h * w * 16) for h, w in sizes]


class _Level:
    """Solver buffers of one level (padded planes): u copies a/b (M, 2, H, W), p copies a/b
    (M, 4, H, W), the warped data (M, 3, H, W) and the per-work-group squared updates."""

    def __init__(self, device: Device, cameras: int, h: int, w: int, groups: int):
        n = cameras * padded_plane_bytes(h, w)
        self.h, self.w, self.groups = h, w, groups
        self.pitch = level_pitch(w)
        self.u_a, self.u_b = _zeros(device, 2 * n), _zeros(device, 2 * n)
        self.p_a, self.p_b = _zeros(device, 4 * n), _zeros(device, 4 * n)
        self.data = _zeros(device, 3 * n)
        self.partial = _zeros(device, cameras * groups * 4)


class TVL1Flow:
    """TV-L1 flow for ``cameras`` views of ``height`` x ``width`` grey images.

    ``input_dtype`` is np.uint8 or np.float32; ``image_scale`` (0, 1] resamples the input
    bilinearly before the pyramid; ``check_every`` is how many iterations pass between two looks at
    the convergence flags (the host stays ``check_lag`` looks behind the device, so it never drains
    the queue).
    """

    def __init__(self, device: Device, cameras: int, height: int, width: int,
                 params: TVL1Params = PRESETS["opencv"], image_scale: float = 1.0,
                 input_dtype=np.uint8, check_every: int = 4, check_lag: int = 2):
        if cameras < 1 or height < 1 or width < 1:
            raise ValueError(f"need at least one camera and a non-empty image, got {cameras} x {height} x {width}")
        if params.median_filter not in (1, 3, 5):
            raise ValueError(f"median_filter must be 1, 3 or 5, got {params.median_filter}")
        if not 0 < image_scale <= 1:
            raise ValueError(f"image_scale must be in (0, 1], got {image_scale}")
        self.input_dtype = np.dtype(input_dtype)
        if self.input_dtype not in (np.uint8, np.float32):
            raise ValueError(f"input images must be uint8 or float32, got {self.input_dtype}")
        self.device, self.params = device, params
        self.cameras, self.height, self.width = cameras, height, width
        self.image_scale = image_scale
        fh, fw = int(np.rint(height * image_scale)), int(np.rint(width * image_scale))
        if fh < 3 or fw < 3:
            raise ValueError(f"flow images of {fw} x {fh} px are too small (need at least 3 x 3)")
        self.sizes = level_sizes(fh, fw, params.scales, params.scale_step)
        self.check_every, self.check_lag = max(1, check_every), max(1, check_lag)

        src_t = "uchar" if self.input_dtype == np.uint8 else "float"
        median = max(3, params.median_filter)
        prog = device.program("tvl1", {"SRC_T": "float", "MEDIAN": median})
        prog_in = device.program("tvl1", {"SRC_T": src_t, "MEDIAN": median})
        k = lambda name: typed_kernel(prog, name)  # noqa: E731 - own instances: arguments stay set
        self._k_input = typed_kernel(prog_in, "tvl1_resize")
        self._k_resize, self._k_gradient = k("tvl1_resize"), k("tvl1_gradient")
        self._k_warp, self._k_iterate, self._k_median = k("tvl1_warp"), k("tvl1_iterate"), k("tvl1_median")
        self._k_control, self._k_after_iterate = k("tvl1_control"), k("tvl1_control")
        self._k_upsample, self._k_output = k("tvl1_upsample"), k("tvl1_output")
        self._l2 = device.local_size_2d(self._k_iterate, (16, 8))
        self._l_other = device.local_size_2d(self._k_warp, (32, 8))
        self._l_control = device.local_size_1d(self._k_control, 64)

        self._input = device.empty(cameras * height * width * self.input_dtype.itemsize)
        self._pyramids = [_Pyramid(device, cameras, self.sizes), _Pyramid(device, cameras, self.sizes)]
        self._current = 1  # index of the newest pushed frame; the previous one is the other
        self._pushed = 0
        lx, ly = self._l2
        self._levels = [_Level(device, cameras, h, w, -(-w // (VEC * lx)) * -(-h // ly)) for h, w in self.sizes]
        self._state = device.empty(cameras * 4 * 4)
        self.flow = device.empty(cameras * fh * fw * 2 * 4)
        """Device buffer of the last flow: (M, H', W', 2) float32, pixels per frame at the flow's scale."""

    @property
    def flow_shape(self) -> tuple[int, int, int, int]:
        return (self.cameras, *self.sizes[0], 2)

    # -- launches -------------------------------------------------------------------------------

    def _grid(self, w: int, h: int, planes: int, local=None):
        lx, ly = local or self._l_other
        return (self.device.round_up(w, lx), self.device.round_up(h, ly), planes), (lx, ly, 1)

    def _run(self, kernel, w, h, planes, *args, local=None):
        kernel.set_args(*args)
        g, l = self._grid(w, h, planes, local)
        cl.enqueue_nd_range_kernel(self.device.queue, kernel, g, l)

    def _run_vec(self, kernel, w, h, *args):
        """A vector kernel: one work-item per VEC pixels of a row."""
        self._run(kernel, -(-w // VEC), h, self.cameras, *args, local=self._l2)

    def _control(self, mode: int, level: _Level | None = None, stop: float = 0.0):
        kernel = self._k_after_iterate if mode == _AFTER_ITERATE else self._k_control
        partial = level.partial if level is not None else self._levels[0].partial
        groups = level.groups if level is not None else 0
        kernel.set_args(self._state, partial, np.int32(groups), np.int32(mode), np.float32(stop),
                        cl.LocalMemory(4 * self._l_control))
        cl.enqueue_nd_range_kernel(self.device.queue, kernel, (self._l_control, self.cameras),
                                   (self._l_control, 1))

    # -- public API -----------------------------------------------------------------------------

    def push(self, grey) -> None:
        """Take the next frame set: a host array (M, H, W) of ``input_dtype``, or a device buffer
        holding one, and build its pyramid on the device."""
        if isinstance(grey, cl.Buffer):
            needed = self.cameras * self.height * self.width * self.input_dtype.itemsize
            if grey.size < needed:
                raise ValueError(f"the device buffer holds {grey.size} bytes, expected {needed} for "
                                 f"{self.cameras} x {self.height} x {self.width} {self.input_dtype}")
            src = grey
        else:
            grey = np.asarray(grey)
            expected = (self.cameras, self.height, self.width)
            if grey.shape != expected or grey.dtype != self.input_dtype:
                raise ValueError(f"expected grey images of shape {expected} and dtype {self.input_dtype}, "
                                 f"got {grey.shape} {grey.dtype}")
            cl.enqueue_copy(self.device.queue, self._input, np.ascontiguousarray(grey))
            src = self._input
        self._current ^= 1
        self._pushed += 1
        pyr = self._pyramids[self._current]
        (h0, w0) = self.sizes[0]
        gain = 1.0 if self.input_dtype == np.uint8 else 255.0
        i32 = np.int32
        self._run(self._k_input, w0, h0, self.cameras, src, i32(self.width), i32(self.height), i32(self.width),
                  i32(self.width * self.height), i32(0), pyr.images[0], i32(w0), i32(h0), i32(level_pitch(w0)),
                  np.float32(self.width / w0), np.float32(self.height / h0), np.float32(gain))
        inv = np.float32(1.0 / self.params.scale_step)
        for s in range(1, len(self.sizes)):
            (ph, pw), (h, w) = self.sizes[s - 1], self.sizes[s]
            pp = level_pitch(pw)
            self._run(self._k_resize, w, h, self.cameras, pyr.images[s - 1], i32(pw), i32(ph), i32(pp),
                      i32(pp * (ph + 2 * HALO)), i32(HALO * pp + HALO), pyr.images[s], i32(w), i32(h),
                      i32(level_pitch(w)), inv, inv, np.float32(1.0))
        for s, (h, w) in enumerate(self.sizes):
            self._run_vec(self._k_gradient, w, h, pyr.images[s], pyr.taps[s], i32(w), i32(h),
                          i32(level_pitch(w)))

    def compute(self) -> cl.Buffer:
        """Queue the flow from the previous pushed frame set to the last one; returns :attr:`flow`
        (the device may still be working: read it through the queue)."""
        if self._pushed < 2:
            raise RuntimeError("push two frame sets before computing their flow")
        prm, q = self.params, self.device.queue
        i0, i1 = self._pyramids[self._current ^ 1], self._pyramids[self._current]
        cl.enqueue_fill_buffer(q, self._state, np.int32(0), 0, self.cameras * 16)
        lt, taut, theta = np.float32(prm.lambda_ * prm.theta), np.float32(prm.tau / prm.theta), np.float32(prm.theta)
        top = self._levels[-1]
        cl.enqueue_fill_buffer(q, top.u_a, np.float32(0), 0, self.cameras * 2 * padded_plane_bytes(top.h, top.w))
        for s in range(len(self.sizes) - 1, -1, -1):
            lv = self._levels[s]
            h, w = lv.h, lv.w
            ih, iw, ip = np.int32(h), np.int32(w), np.int32(lv.pitch)
            cl.enqueue_fill_buffer(q, lv.p_a, np.float32(0), 0, self.cameras * 4 * padded_plane_bytes(h, w))
            self._control(_RESET_LEVEL)
            stop = float(prm.epsilon) ** 2 * h * w
            self._k_after_iterate.set_args(self._state, lv.partial, np.int32(lv.groups), np.int32(_AFTER_ITERATE),
                                           np.float32(stop), cl.LocalMemory(4 * self._l_control))
            lx, ly = self._l2
            self._k_iterate.set_args(lv.u_a, lv.u_b, lv.p_a, lv.p_b, lv.data, self._state, lv.partial,
                                     cl.LocalMemory(4 * 2 * (ly + 1) * (lx + 1) * VEC),
                                     cl.LocalMemory(4 * lx * ly), iw, ih, ip, lt, theta, taut)
            g_it, l_it = self._grid(-(-w // VEC), h, self.cameras, self._l2)
            g_ctl, l_ctl = (self._l_control, self.cameras), (self._l_control, 1)
            for _ in range(prm.warps):
                self._run(self._k_warp, w, h, self.cameras, i0.images[s], i1.taps[s],
                          lv.u_a, lv.u_b, self._state, lv.data, iw, ih, ip)
                self._control(_BEGIN_WARP)
                pending: deque = deque()
                count = 0
                converged = False
                for _ in range(prm.outer_iterations):
                    if prm.median_filter > 1:
                        self._run_vec(self._k_median, w, h, lv.u_a, lv.u_b, self._state, iw, ih, ip)
                        self._control(_AFTER_MEDIAN)
                    for _ in range(prm.inner_iterations):
                        cl.enqueue_nd_range_kernel(q, self._k_iterate, g_it, l_it)
                        cl.enqueue_nd_range_kernel(q, self._k_after_iterate, g_ctl, l_ctl)
                        count += 1
                        if count % self.check_every == 0:
                            converged = self._look(pending)
                            if converged:
                                break
                    if converged:
                        break
            if s > 0:
                fine = self._levels[s - 1]
                self._run(self._k_upsample, fine.w, fine.h, self.cameras, lv.u_a, lv.u_b, self._state,
                          iw, ih, ip, fine.u_a, np.int32(fine.w), np.int32(fine.h), np.int32(fine.pitch),
                          np.float32(1.0 / prm.scale_step))
        lv = self._levels[0]
        self._run(self._k_output, lv.w, lv.h, self.cameras, lv.u_a, lv.u_b, self._state, self.flow,
                  np.int32(lv.w), np.int32(lv.h), np.int32(lv.pitch))
        return self.flow

    def _look(self, pending: deque) -> bool:
        """Queue a read of the flags; True once an earlier read shows every camera converged."""
        flags = np.empty((self.cameras, 4), np.int32)
        pending.append((cl.enqueue_copy(self.device.queue, flags, self._state, is_blocking=False), flags))
        if len(pending) <= self.check_lag:
            return False
        event, old = pending.popleft()
        event.wait()
        return bool(old[:, 2].all())

    def iterations(self) -> np.ndarray:
        """Primal-dual iterations each camera ran in the last :meth:`compute` (waits for it)."""
        flags = np.empty((self.cameras, 4), np.int32)
        cl.enqueue_copy(self.device.queue, flags, self._state)
        return flags[:, 3].copy()

    def read(self, full_resolution: bool = False) -> np.ndarray:
        """The last flow as (M, H', W', 2) float32 (waits for the device). With
        ``full_resolution`` it is resampled to the input size and its vectors scaled to input pixels."""
        out = np.empty(self.flow_shape, np.float32)
        cl.enqueue_copy(self.device.queue, out, self.flow)
        if not full_resolution or self.sizes[0] == (self.height, self.width):
            return out
        import cv2
        h, w = self.sizes[0]
        sx, sy = self.width / w, self.height / h
        return np.stack([cv2.resize(f, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
                         * np.float32([sx, sy]) for f in out])

    def compute_pair(self, frame0, frame1) -> np.ndarray:
        """Flow (M, H', W', 2) from ``frame0`` to ``frame1`` (host arrays (M, H, W)), read back."""
        self.push(frame0)
        self.push(frame1)
        self.compute()
        return self.read()

