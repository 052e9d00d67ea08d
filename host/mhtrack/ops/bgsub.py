"""Host wrapper of ``kernels/bgsub.cl``: background subtraction fused with HSV binning, grey image
and V histogram, for M cameras in one launch (thesis §3.5.2, Eq. 3.1-3.3).

Device buffers (attributes of :class:`BackgroundSubtractor`, ``cl.Buffer``; P = M * H * W pixels,
camera-major then row-major, so pixel (c, y, x) is at index ``(c * H + y) * W + x``):

- ``frames``: P * 3 uint8, the BGR frames of the current frame set (uploaded by :meth:`apply`, or
  written here by the caller before ``apply(None)``).
- ``mask``: P uint8, 255 foreground, 127 shadow (only with ``detect_shadows``), 0 background.
  Shadows count as background for occupancy.
- ``hs_bin``: P int16, ``h_bin * s_bins + s_bin`` of foreground (255) pixels, -1 elsewhere;
  ``h_bin = h * h_bins // 180`` and ``s_bin = s * s_bins // 256`` of the 8-bit HSV of
  ``cv2.cvtColor(BGR2HSV)`` (H in [0, 180), S in [0, 255]).
- ``grey``: P uint8, exactly ``cv2.cvtColor(BGR2GRAY)`` (the flow's input).
- ``v_hist``: M * v_bins int32, per camera the counts of ``v * v_bins // 256`` over all pixels
  (V = max(B, G, R)); small, read with :meth:`read_v_histogram`.
- ``model``: the Gaussian mixture, 5 * K planes (float32, or float16 storage): plane 5k weight,
  5k+1..5k+3 mean B, G, R, 5k+4 variance of mode k; ``modes_used``: uint8. In these two, camera c
  starts at ``c * model_camera_stride`` (H * W rounded up to 8) and a plane holds
  ``model_plane = M * model_camera_stride`` values; :meth:`read_model` gives them as arrays.

Frozen boxes: :meth:`apply` takes, per camera, a few integer rectangles (the tracked targets'
regions) inside which the model is not learned: those pixels are classified against their model
as it is and keep it exactly (see the kernel's header); the rectangles travel as one small int32
array and are painted on the device into ``frozen_mask`` (P uint8, non-zero inside a box), which
the update reads once per pixel, whatever the number of boxes.

The model stays on the device between frames. :meth:`apply` only queues work on the device's
in-order queue: kernels queued after it (occupancy, hypotheses) see its outputs without a host
round trip; call ``device.queue.finish()`` or one of the ``read_*`` methods to wait.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from mhtrack.config import BackgroundConfig
from mhtrack.device import Device

PLANES_PER_MODE = 5
FOREGROUND = 255
SHADOW = 127
NO_BIN = -1


def hsv_tables() -> np.ndarray:
    """OpenCV's fixed-point HSV divisors: 256 entries ``round((255 << 12) / v)`` then 256 entries
    ``round((180 << 12) / (6 d))``, 0 at index 0 (int32, 512). No entry lies on a rounding tie,
    so numpy's rounding gives OpenCV's values."""
    i = np.arange(1, 256, dtype=np.float64)
    table = np.zeros(512, np.int32)
    table[1:256] = np.rint((255 << 12) / i)
    table[257:] = np.rint((180 << 12) / (6.0 * i))
    return table


def learning_rate(frame_number: int, history: int, configured: float) -> float:
    """Learning rate of frame ``frame_number`` (1 for the first frame since the model was reset),
    as OpenCV's MOG2: ``configured`` when > 0 and not the first frame, else
    ``1 / min(2 * frame_number, history)``."""
    if configured > 0 and frame_number > 1:
        return float(configured)
    return 1.0 / min(2 * frame_number, history)


@dataclass(frozen=True)
class BgsubParams:
    """The per-frame scalars of the update, float32 as the kernel sees them."""

    alpha: np.float32
    prune: np.float32
    var_threshold: np.float32
    background_ratio: np.float32
    var_threshold_gen: np.float32
    var_init: np.float32
    var_min: np.float32
    var_max: np.float32
    shadow_tau: np.float32

    @classmethod
    def make(cls, cfg: BackgroundConfig, alpha: float) -> "BgsubParams":
        f = np.float32
        return cls(alpha=f(alpha), prune=f(-alpha * cfg.complexity_reduction),
                   var_threshold=f(cfg.var_threshold), background_ratio=f(cfg.background_ratio),
                   var_threshold_gen=f(cfg.var_threshold_gen), var_init=f(cfg.var_init),
                   var_min=f(min(cfg.var_min, cfg.var_max)), var_max=f(max(cfg.var_min, cfg.var_max)),
                   shadow_tau=f(cfg.shadow_threshold))


def choose_storage(storage: str) -> str:
    """``float32`` or ``float16`` for the model; ``auto`` is float32 on every device.

    On PoCL float16 storage is no faster (the kernel is bound by its arithmetic there, not by
    memory; docs/benchmarks.md#bgsub), and everywhere its 11-bit mantissa cannot hold the small
    mean steps of a slow learning rate (a mean near 200 moves in steps of 0.125, so it stays where
    the first frames put it); it is used only on request.
    """
    if storage not in ("auto", "float32", "float16"):
        raise ValueError(f"device.model_storage: must be auto, float32 or float16, got {storage!r}")
    return "float32" if storage == "auto" else storage


class BackgroundSubtractor:
    """MOG2 background subtraction, HSV bins, grey image and V histogram for M cameras of H x W.

    ``cfg`` is the config's ``background`` section (K, thresholds, learning rate, shadows, bins);
    ``v_bins`` the lighting classifier's histogram size (``lighting.bins``); ``storage`` the
    config's ``device.model_storage``. The learning rate follows OpenCV's MOG2 (see
    :func:`learning_rate`), counted from construction or :meth:`reset`.
    """

    def __init__(self, device: Device, cameras: int, height: int, width: int,
                 cfg: BackgroundConfig | None = None, v_bins: int = 32, storage: str = "auto",
                 fused_histogram: bool | None = None, pixels_per_item: int | None = None):
        for name, value in (("cameras", cameras), ("height", height), ("width", width)):
            if int(value) < 1:
                raise ValueError(f"BackgroundSubtractor: {name} must be >= 1, got {value}")
        if not 1 <= int(v_bins) <= 256:
            raise ValueError(f"lighting.bins: must be in [1, 256], got {v_bins}")
        self.device = device
        self.cfg = cfg or BackgroundConfig()
        self.cameras, self.height, self.width = int(cameras), int(height), int(width)
        self.camera_pixels = self.height * self.width
        self.pixels = self.cameras * self.camera_pixels
        if self.pixels * 3 >= 2**31:
            raise ValueError(f"BackgroundSubtractor: {cameras} x {height} x {width} pixels is too many "
                             "for 32-bit indexing")
        self.modes = self.cfg.modes
        self.h_bins, self.s_bins = self.cfg.hs_bins
        self.v_bins = int(v_bins)
        self.storage = choose_storage(storage)
        # GPUs take one pixel per work-item and count the V histogram inside bgsub_apply with
        # local atomics; CPUs take 8 pixels per work-item (float8, branches that skip unused
        # modes) and count the histogram in a separate kernel (measured faster on PoCL).
        self.pixels_per_item = (1 if device.is_gpu else 8) if pixels_per_item is None else int(pixels_per_item)
        if self.pixels_per_item not in (1, 8):
            raise ValueError(f"pixels_per_item must be 1 or 8, got {pixels_per_item}")
        self.fused_histogram = (device.is_gpu if fused_histogram is None else bool(fused_histogram))
        if self.fused_histogram and self.pixels_per_item != 1:
            raise ValueError("the fused V histogram needs pixels_per_item = 1")
        defines = {"MODES": self.modes, "DETECT_SHADOWS": self.cfg.detect_shadows,
                   "MODEL_HALF": self.storage == "float16", "H_BINS": self.h_bins,
                   "S_BINS": self.s_bins, "V_BINS": self.v_bins, "FUSED_HISTOGRAM": self.fused_histogram,
                   "CAMERA_PIXELS_ALIGNED": self.camera_pixels % 8 == 0}
        self._apply = device.kernel("bgsub", "bgsub_apply", {**defines, "TAIL": 0, "VEC": self.pixels_per_item})
        self._apply_tail = device.kernel("bgsub", "bgsub_apply", {**defines, "TAIL": 1, "VEC": 1})
        self._reinit = device.kernel("bgsub", "bgsub_reinitialise", defines)
        self._histogram = device.kernel("bgsub", "bgsub_v_histogram", defines)
        self._paint_frozen = device.kernel("bgsub", "bgsub_frozen_mask", defines)
        self._local = device.local_size_1d(self._apply, 256 if self.pixels_per_item == 1 else 64)
        self._local_tail = device.local_size_1d(self._apply_tail, 64)
        self._local_reinit = device.local_size_1d(self._reinit, 256)
        self._local_histogram = device.local_size_1d(self._histogram, 16)
        self._local_paint = device.local_size_1d(self._paint_frozen, 16)
        self._scratch = cl.LocalMemory(4 * self.v_bins)
        # Whole work-groups of each camera run without a bounds test; the rest in a tail launch.
        per_group = self._local * self.pixels_per_item
        self._full_pixels = (self.camera_pixels // per_group) * per_group
        self._tail_pixels = self.camera_pixels - self._full_pixels

        P = self.pixels
        self.value_bytes = 2 if self.storage == "float16" else 4
        # The model's planes hold each camera at a multiple of 8 pixels, so that 8-pixel work-items
        # make aligned vector accesses; pixel (c, i) of a camera is at c * model_camera_stride + i.
        self.model_camera_stride = device.round_up(self.camera_pixels, 8)
        self.model_plane = self.cameras * self.model_camera_stride
        self.frames = device.empty(3 * P)
        self.model = device.empty(PLANES_PER_MODE * self.modes * self.model_plane * self.value_bytes)
        self.modes_used = device.empty(self.model_plane)
        self.mask = device.empty(P)
        self.hs_bin = device.empty(2 * P)
        self.grey = device.empty(P)
        self.v_hist = device.empty(4 * self.cameras * self.v_bins)
        self._reinit_mask = device.empty(P)
        self.frozen_mask = device.empty(P)
        self._tables = device.to_device(hsv_tables())
        self._no_boxes = device.to_device(np.zeros(self.cameras + 1, np.int32))
        self._boxes = self._no_boxes
        self.reset()

    # -- the model ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the model (no modes anywhere); the next frame restarts the learning-rate schedule."""
        cl.enqueue_fill_buffer(self.device.queue, self.modes_used, np.uint8(0), 0, self.model_plane)
        cl.enqueue_fill_buffer(self.device.queue, self.model, np.uint8(0), 0, self.model.size)
        self.frame_number = 0

    def _upload(self, frames) -> None:
        if frames is None:  # already written into self.frames by the caller
            return
        if isinstance(frames, cl.Buffer):
            if frames.size < 3 * self.pixels:
                raise ValueError(f"frames buffer holds {frames.size} bytes, needs {3 * self.pixels}")
            cl.enqueue_copy(self.device.queue, self.frames, frames, byte_count=3 * self.pixels)
            return
        frames = np.asarray(frames)
        expected = (self.cameras, self.height, self.width, 3)
        if frames.dtype != np.uint8 or frames.shape != expected:
            raise ValueError(f"frames must be uint8 of shape {expected} (cameras, height, width, BGR), "
                             f"got {frames.dtype} {frames.shape}")
        cl.enqueue_copy(self.device.queue, self.frames, np.ascontiguousarray(frames))

    def _frozen_boxes_buffer(self, frozen_boxes) -> cl.Buffer:
        """The kernel's ``frozen_boxes`` array: M + 1 offsets, then x0, y0, x1, y1 per box; with
        boxes, ``frozen_mask`` painted from it (queued)."""
        if frozen_boxes is None:
            return self._no_boxes
        if len(frozen_boxes) != self.cameras:
            raise ValueError(f"frozen_boxes: one array of boxes per camera ({self.cameras}), "
                             f"got {len(frozen_boxes)}")
        per_camera, counts = [], np.zeros(self.cameras, np.int64)
        for c, boxes in enumerate(frozen_boxes):
            b = np.asarray(boxes)
            if b.size == 0:
                continue
            if b.ndim != 2 or b.shape[1] != 4 or not np.issubdtype(b.dtype, np.integer):
                raise ValueError(f"frozen_boxes[{c}]: must be integers of shape (N, 4) x0, y0, x1, y1, "
                                 f"got {b.dtype} {b.shape}")
            per_camera.append(b)
            counts[c] = len(b)
        if not per_camera:
            return self._no_boxes
        limit = np.iinfo(np.int32)
        boxes = np.concatenate([np.clip(b, limit.min, limit.max) for b in per_camera])
        data = np.concatenate([np.concatenate([[0], np.cumsum(counts)]), boxes.ravel()]).astype(np.int32)
        if self._boxes is self._no_boxes or self._boxes.size < data.nbytes:
            self._boxes = self.device.empty(2 * data.nbytes)  # room to grow
        # not blocking: pyopencl keeps ``data`` alive until the copy is done
        queue = self.device.queue
        cl.enqueue_copy(queue, self._boxes, data, is_blocking=False)
        cl.enqueue_fill_buffer(queue, self.frozen_mask, np.uint8(0), 0, self.pixels)
        self._paint_frozen.set_args(self._boxes, self.frozen_mask, np.int32(self.width), np.int32(self.height))
        cl.enqueue_nd_range_kernel(queue, self._paint_frozen,
                                   (self.device.round_up(self.height, self._local_paint), self.cameras),
                                   (self._local_paint, 1))
        return self._boxes

    def apply(self, frames, learning_rate_override: float | None = None, frozen_boxes=None) -> float:
        """Queue one frame set: upload ``frames`` ((M, H, W, 3) uint8 BGR, or a device buffer of
        M*H*W*3 bytes in that layout, or None when the caller has already written them into
        ``self.frames``), update the model and write ``mask``, ``hs_bin``, ``grey``
        and ``v_hist``. Returns the learning rate used. Does not wait for the device.

        ``learning_rate_override`` replaces the config's ``learning_rate`` for this frame (0 keeps
        the model as it is; the first frame after a reset always learns at 1/2, as OpenCV).

        ``frozen_boxes``: None, or one integer array (N_c, 4) per camera (N_c may be 0) of
        rectangles x0, y0, x1, y1 in pixels, exclusive ends, which may reach outside the image:
        their pixels are not learned this frame (the model stays exactly as it is there; the mask
        is computed against it as usual)."""
        boxes = self._frozen_boxes_buffer(frozen_boxes)
        self._upload(frames)
        self.frame_number += 1
        if learning_rate_override is not None and self.frame_number > 1:
            alpha = float(learning_rate_override)
        else:
            alpha = learning_rate(self.frame_number, self.cfg.history, self.cfg.learning_rate)
        prm = BgsubParams.make(self.cfg, alpha)
        queue = self.device.queue
        cl.enqueue_fill_buffer(queue, self.v_hist, np.int32(0), 0, self.v_hist.size)
        args = [self.frames, self.model, self.modes_used, self.mask, self.hs_bin, self.grey, self.v_hist,
                self._tables, boxes, self.frozen_mask, np.int32(self.width), np.int32(self.camera_pixels),
                np.int32(self.model_camera_stride), np.int32(self.model_plane), np.int32(0),
                prm.alpha, prm.prune, prm.var_threshold, prm.background_ratio, prm.var_threshold_gen,
                prm.var_init, prm.var_min, prm.var_max, prm.shadow_tau, self._scratch]
        if self._full_pixels:
            self._apply.set_args(*args)
            cl.enqueue_nd_range_kernel(queue, self._apply, (self._full_pixels // self.pixels_per_item, self.cameras),
                                       (self._local, 1))
        if self._tail_pixels:
            args[14] = np.int32(self._full_pixels)
            self._apply_tail.set_args(*args)
            cl.enqueue_nd_range_kernel(queue, self._apply_tail,
                                       (self.device.round_up(self._tail_pixels, self._local_tail), self.cameras),
                                       (self._local_tail, 1))
        if not self.fused_histogram:
            self._histogram.set_args(self.frames, self.v_hist, np.int32(self.width), np.int32(self.height))
            cl.enqueue_nd_range_kernel(queue, self._histogram,
                                       (self.device.round_up(self.height, self._local_histogram), self.cameras),
                                       (self._local_histogram, 1))
        return alpha

    def reinitialise(self, frames, reinit_mask) -> None:
        """Re-initialise the model where ``reinit_mask`` ((M, H, W), non-zero = re-initialise; a
        numpy array or a device buffer of P uint8) is set, from ``frames`` (as in :meth:`apply`):
        one mode with weight 1, mean the pixel, variance ``var_init``. Elsewhere the model is left
        exactly as it is (the background update procedure, thesis §4.5.4). Queued, not waited."""
        self._upload(frames)
        if isinstance(reinit_mask, cl.Buffer):
            if reinit_mask.size < self.pixels:
                raise ValueError(f"reinit_mask buffer holds {reinit_mask.size} bytes, needs {self.pixels}")
            mask_buffer = reinit_mask
        else:
            m = np.asarray(reinit_mask)
            if m.shape != (self.cameras, self.height, self.width):
                raise ValueError(f"reinit_mask must have shape {(self.cameras, self.height, self.width)}, "
                                 f"got {m.shape}")
            cl.enqueue_copy(self.device.queue, self._reinit_mask, np.ascontiguousarray(m != 0, dtype=np.uint8))
            mask_buffer = self._reinit_mask
        self._reinit.set_args(self.frames, self.model, self.modes_used, mask_buffer,
                              np.int32(self.camera_pixels), np.int32(self.model_camera_stride),
                              np.int32(self.model_plane), np.float32(self.cfg.var_init))
        cl.enqueue_nd_range_kernel(self.device.queue, self._reinit,
                                   (self.device.round_up(self.camera_pixels, self._local_reinit), self.cameras),
                                   (self._local_reinit, 1))

    def forget(self, mask: np.ndarray) -> None:
        """Leave no mode where ``mask`` ((M, H, W), non-zero = forget) is set: such a pixel is
        foreground while it is frozen, and the first frame that learns it makes that frame its
        background (a new mode takes all the weight). For what the model cannot know yet: what a
        person present at the start hides. One host round trip (rare: the first frame set)."""
        m = np.asarray(mask)
        if m.shape != (self.cameras, self.height, self.width):
            raise ValueError(f"mask must have shape {(self.cameras, self.height, self.width)}, got {m.shape}")
        used = self._read(self.modes_used, np.uint8, (self.cameras, self.model_camera_stride))
        pixels = used[:, :self.camera_pixels].reshape(m.shape)
        pixels[m != 0] = 0
        used[:, :self.camera_pixels] = pixels.reshape(self.cameras, -1)
        cl.enqueue_copy(self.device.queue, self.modes_used, used)

    # -- reading back (tests, tools; the pipeline keeps these on the device) --------------------

    def _read(self, buffer: cl.Buffer, dtype, shape) -> np.ndarray:
        out = np.empty(shape, dtype)
        cl.enqueue_copy(self.device.queue, out, buffer)
        return out

    def read_mask(self) -> np.ndarray:
        """(M, H, W) uint8: 255 foreground, 127 shadow, 0 background."""
        return self._read(self.mask, np.uint8, (self.cameras, self.height, self.width))

    def read_hs_bin(self) -> np.ndarray:
        """(M, H, W) int16: H-S bin of foreground pixels, -1 elsewhere."""
        return self._read(self.hs_bin, np.int16, (self.cameras, self.height, self.width))

    def read_grey(self) -> np.ndarray:
        """(M, H, W) uint8 grey levels."""
        return self._read(self.grey, np.uint8, (self.cameras, self.height, self.width))

    def read_frozen_mask(self) -> np.ndarray:
        """(M, H, W) bool: the pixels inside the frozen boxes of the last :meth:`apply` that had any
        (the raster is not cleared by an apply without boxes, which does not read it)."""
        return self._read(self.frozen_mask, np.uint8, (self.cameras, self.height, self.width)) != 0

    def read_v_histogram(self) -> np.ndarray:
        """(M, v_bins) int32: per camera, pixel counts of the V channel's bins (sum = H * W)."""
        return self._read(self.v_hist, np.int32, (self.cameras, self.v_bins))

    def read_model(self) -> dict[str, np.ndarray]:
        """The model as float32 arrays: ``weight`` and ``variance`` (M, H, W, K), ``mean``
        (M, H, W, K, 3) BGR, ``modes_used`` (M, H, W) uint8. Entries of modes >= modes_used are
        unused."""
        dtype = np.float16 if self.storage == "float16" else np.float32
        M, S, HW = self.cameras, self.model_camera_stride, self.camera_pixels
        planes = self._read(self.model, dtype, (self.modes, PLANES_PER_MODE, M, S))[..., :HW]
        planes = planes.astype(np.float32).reshape(self.modes, PLANES_PER_MODE, M * HW)
        shape = (self.cameras, self.height, self.width)
        return {"weight": np.moveaxis(planes[:, 0], 0, -1).reshape(*shape, self.modes),
                "mean": np.moveaxis(planes[:, 1:4], (0, 1), (-2, -1)).reshape(*shape, self.modes, 3),
                "variance": np.moveaxis(planes[:, 4], 0, -1).reshape(*shape, self.modes),
                "modes_used": self._read(self.modes_used, np.uint8, (M, S))[:, :HW].reshape(shape)}

    def frame_bytes(self, modes_used: np.ndarray | None = None) -> int:
        """Bytes one :meth:`apply` must move on the device (the upload not counted): frames
        read; mask, bins and grey written; mode counts read and written; and the weight, mean and
        variance of every mode in use read and written. ``modes_used`` ((M, H, W), as
        :meth:`read_model` gives) says how many modes each pixel uses; None counts all K."""
        in_use = self.pixels * self.modes if modes_used is None else int(np.asarray(modes_used, np.int64).sum())
        return self.pixels * (3 + 1 + 2 + 1 + 2) + 2 * PLANES_PER_MODE * self.value_bytes * in_use
