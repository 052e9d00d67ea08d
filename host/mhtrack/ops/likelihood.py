"""Colour and flow distances of hypothesis regions (wrapper of ``kernels/likelihood.cl``).

For P hypotheses (particles) of T targets in M cameras, given their projected regions
(:class:`mhtrack.ops.project.ProjectedBoxes`), computes

* the colour distance B (thesis Eq. 3.10, the value of ``cv2.compareHist(..., HISTCMP_BHATTACHARYYA)``)
  between the H-S histogram of the region's foreground pixels and the target's reference histogram
  for that camera, and the number of foreground pixels sampled;
* the flow distance F (Eq. 3.11): the Bhattacharyya distance between the magnitude-weighted histogram
  of the flow directions in the region (vectors shorter than ``flow_min_magnitude_px`` ignored) and
  the direction of the hypothesis' projected velocity (``ProjectedBoxes.motion_px``), soft-assigned
  linearly between the two nearest of ``flow_direction_bins`` bin centres (bin k centred on the image
  direction k * 360° / bins, u right, v down); and the number of flow vectors used.

Empty regions (no foreground pixel, no flow vector over the minimum: count 0), a missing reference
histogram and a zero reference motion give distance 1 (maximal).

Inputs on the device, all M cameras in one buffer, camera-major:
* ``bins``: (M, H, W) uint8 (or uint16) H-S bin index ``h * s_bins + s`` of each foreground pixel
  (the flattened ``cv2.calcHist`` layout), ``no_bin`` (default 255) for background;
* ``flow``: (M, H', W', 2) float32 interleaved (u, v) in pixels of the flow field per frame, computed
  at ``flow_scale`` of the image (H' x W' given explicitly).

The colour histogram samples every ``pixel_stride``-th pixel in x and y, on a grid anchored at the
image origin; the flow histogram uses every vector of the (already scaled) flow field.

Each call synchronises once: the regions (P x M x 16 bytes) are read back to plan the integral
histograms' windows; no image leaves the device.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from mhtrack.ops._pool import BufferPool
from mhtrack.ops.project import ProjectedBoxes

CHUNK = 16          # channels per work-item of the integral kernels
TILE_INTS = 9       # ints per tile record (kernels/likelihood.cl)
DEFAULT_WORKSPACE_BYTES = 256 << 20


def _padded(n: int) -> int:
    return (n + CHUNK - 1) // CHUNK * CHUNK


@dataclass
class LikelihoodResult:
    """colour, flow: float32 (P, M) distances in [0, 1]; colour_pixels: int32 (P, M) foreground
    pixels sampled; flow_vectors: int32 (P, M) flow vectors over the minimum magnitude."""

    colour: np.ndarray
    flow: np.ndarray
    colour_pixels: np.ndarray
    flow_vectors: np.ndarray


def _windows(grid: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(T, M, 4) bounding rectangles [x0, y0, x1, y1) of the non-empty grid rectangles (P, M, 4) of
    each target's consecutive hypotheses; empty windows have x0 >= x1."""
    T, M = len(counts), grid.shape[1]
    out = np.zeros((T, M, 4), np.int64)
    empty = (grid[..., 0] >= grid[..., 2]) | (grid[..., 1] >= grid[..., 3])
    big = np.int64(1) << 40
    lo = np.where(empty[..., None], big, grid[..., :2])
    hi = np.where(empty[..., None], -big, grid[..., 2:])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    used = counts > 0
    if used.any():
        out[used, :, :2] = np.minimum.reduceat(lo, starts[used], axis=0)
        out[used, :, 2:] = np.maximum.reduceat(hi, starts[used], axis=0)
    out[~used] = 0
    bad = (out[..., 0] >= out[..., 2]) | (out[..., 1] >= out[..., 3])
    out[bad] = 0
    return out


def _plan(windows: np.ndarray, channels: np.ndarray, extra: np.ndarray, itemsize: int, workspace_bytes: int):
    """Split windows into row-band tiles and the tiles into batches that fit the workspace, with at
    most one tile of a window per batch.

    Args:
        windows: (T, M, 4) grid rectangles; channels: (T*M,) values per integral cell of each window;
        extra: (T*M, 2) ints copied into the tile records' last two fields.
    Returns:
        a list of (tile records (n, 8) int32, tile_of_window (T*M,) int32, elements used, most
        channels of a tile).
    """
    T, M = windows.shape[:2]
    budget = workspace_bytes // itemsize
    channels = np.asarray(channels, np.int64)
    flat = windows.reshape(-1, 4).astype(np.int64)
    gw, gh = flat[:, 2] - flat[:, 0], flat[:, 3] - flat[:, 1]
    whole = np.flatnonzero((gw > 0) & (gh > 0))
    size = (gh[whole] + 1) * (gw[whole] + 1) * channels[whole]
    if len(whole) and size.sum() <= budget:
        # the usual case, planned without a loop: every window whole, all in one batch
        tiles = np.column_stack([whole % M, flat[whole, :2], gw[whole], gh[whole]])
        return [_batch(whole, tiles, size, channels, extra, T, M)]
    tiles = []  # (band index, window index, record)
    for w, (x0, y0, x1, y1) in enumerate(windows.reshape(-1, 4)):
        gw, gh = int(x1 - x0), int(y1 - y0)
        if gw <= 0 or gh <= 0:
            continue
        row = (gw + 1) * int(channels[w])
        rows = budget // row - 1
        if rows < 1:
            raise ValueError(f"likelihood workspace of {workspace_bytes} bytes cannot hold one row of a "
                             f"{gw}-cell window; raise workspace_bytes")
        for band, b0 in enumerate(range(0, gh, rows)):
            bh = min(rows, gh - b0)
            tiles.append((band, w, [w % M, int(x0), int(y0) + b0, gw, bh, (bh + 1) * row]))
    tiles.sort(key=lambda item: (item[0], item[1]))
    batches = []
    current, used, members = [], 0, set()
    for _, w, rec in tiles:
        size = rec[5]
        if current and (w in members or used + size > budget):
            batches.append(current)
            current, used, members = [], 0, set()
        current.append((w, rec))
        members.add(w)
        used += size
    if current:
        batches.append(current)
    return [_batch(np.array([w for w, _ in batch]), np.array([rec[:5] for _, rec in batch]),
                   np.array([rec[5] for _, rec in batch], np.int64), channels, extra, T, M)
            for batch in batches]


def _batch(window: np.ndarray, tiles: np.ndarray, size: np.ndarray, channels: np.ndarray, extra: np.ndarray,
           T: int, M: int):
    """One launch of :func:`_plan`: its tiles' windows (n,) (window w = target * M + camera), their
    (n, 5) camera, grid x0, y0, width and height, and their sizes (n,) in elements, laid out one
    after another in the workspace."""
    records = np.zeros((len(window), TILE_INTS), np.int32)
    records[:, :5] = tiles
    records[:, 5] = np.cumsum(size) - size
    records[:, 6:8] = extra[window]
    records[:, 8] = window // M  # the window's target
    tile_of_window = np.full(T * M, -1, np.int32)
    tile_of_window[window] = np.arange(len(window))
    return records, tile_of_window, int(size.sum()), int(channels[window].max())


class HypothesisLikelihood:
    """Colour and flow distances for M cameras of ``width`` x ``height`` pixels.

    Args:
        hs_bins: (H bins, S bins) of the colour histograms; bin index = h * s_bins + s.
        pixel_stride: colour histogram subsampling in x and y (1 = every pixel).
        flow_direction_bins, flow_min_magnitude_px: the flow histogram's bins and the minimum flow
            magnitude in image pixels per frame (the field's own pixels divided by ``flow_scale``).
        no_bin: the bin image's value for background pixels.
        bin_dtype: np.uint8 or np.uint16 storage of the bin image.
        flow_scale, flow_size: scale of the flow field relative to the image and its (W', H');
            default size: round(width * scale) x round(height * scale).
        workspace_bytes: bound on each integral-histogram workspace (colour and flow).
    """

    def __init__(self, device, n_cameras: int, width: int, height: int, hs_bins=(10, 10),
                 pixel_stride: int = 2, flow_direction_bins: int = 8, flow_min_magnitude_px: float = 0.3,
                 no_bin: int = 255, bin_dtype=np.uint8, flow_scale: float = 1.0, flow_size=None,
                 workspace_bytes: int = DEFAULT_WORKSPACE_BYTES):
        self.device = device
        self.n_cameras, self.width, self.height = int(n_cameras), int(width), int(height)
        if self.n_cameras < 1 or self.width < 1 or self.height < 1:
            raise ValueError(f"need at least one camera and a positive image size, got {n_cameras} "
                             f"cameras of {width}x{height}")
        self.hs_bins = tuple(int(b) for b in hs_bins)
        self.n_bins = self.hs_bins[0] * self.hs_bins[1]
        self.bin_dtype = np.dtype(bin_dtype)
        if self.bin_dtype not in (np.dtype(np.uint8), np.dtype(np.uint16)):
            raise ValueError(f"bin_dtype must be uint8 or uint16, got {self.bin_dtype}")
        if self.n_bins > np.iinfo(self.bin_dtype).max:
            raise ValueError(f"{self.n_bins} H-S bins do not fit {self.bin_dtype} bin indices")
        self.no_bin = int(no_bin)
        self.pixel_stride = int(pixel_stride)
        if self.pixel_stride < 1:
            raise ValueError(f"pixel_stride must be >= 1, got {pixel_stride}")
        self.flow_direction_bins = int(flow_direction_bins)
        if self.flow_direction_bins < 2:
            raise ValueError(f"flow_direction_bins must be >= 2, got {flow_direction_bins}")
        self.flow_min_magnitude_px = float(flow_min_magnitude_px)
        self.flow_scale = float(flow_scale)
        if not 0 < self.flow_scale <= 1:
            raise ValueError(f"flow_scale must be in (0, 1], got {flow_scale}")
        if flow_size is None:
            flow_size = (max(1, round(self.width * self.flow_scale)),
                         max(1, round(self.height * self.flow_scale)))
        self.flow_width, self.flow_height = (int(s) for s in flow_size)
        self.workspace_bytes = int(workspace_bytes)
        if not 1 << 16 <= self.workspace_bytes < 1 << 32:  # element offsets in the kernels are 32-bit
            raise ValueError(f"workspace_bytes must be in [64 KiB, 4 GiB), got {workspace_bytes}")
        self.colour_channels = _padded(self.n_bins + 1)
        self.flow_channels = _padded(self.flow_direction_bins + 1)
        base = {"NB": self.n_bins, "COLOUR_CHANNELS": self.colour_channels,
                "BIN_T": "uchar" if self.bin_dtype == np.uint8 else "ushort",
                "NBF": self.flow_direction_bins, "FLOW_CHANNELS": self.flow_channels, "CHUNK": CHUNK}
        # Two builds: 16-bit colour counts where all regions of a frame are small enough, else 32-bit.
        self._k = {}
        for wrap, ctype in ((1, "ushort"), (0, "uint")):
            program = device.program("likelihood", {**base, "COLOUR_T": ctype, "COLOUR_WRAP": wrap})
            for name in ("colour_integral", "flow_integral", "colour_distance", "flow_distance"):
                self._k[name, wrap] = device.kernel_from(program, name)
        # An integral work-item is one long sequential job (a tile's rows depend on each other): groups
        # of one let the device spread the tiles of different sizes over all its compute units.
        self._integral_local = {n: device.local_size_2d(self._k[n, 0], (1, 1))
                                for n in ("colour_integral", "flow_integral")}
        self._lookup_local = {n: device.local_size_1d(self._k[n, 0], 64)
                              for n in ("colour_distance", "flow_distance")}
        self._wrap = 0
        self._pool = BufferPool(device)

    # helpers ----------------------------------------------------------------------------------

    def _check_buffer(self, name: str, buf: cl.Buffer, nbytes: int) -> None:
        if not isinstance(buf, cl.Buffer):
            raise TypeError(f"{name} must be a pyopencl Buffer, got {type(buf).__name__}")
        if buf.size < nbytes:
            raise ValueError(f"{name} buffer holds {buf.size} bytes, needs {nbytes} for {self.n_cameras} cameras")

    def _launch_integral(self, name: str, args, n_tiles: int, channels: int) -> None:
        lx, ly = self._integral_local[name]
        global_size = (self.device.round_up(channels // CHUNK, lx), self.device.round_up(n_tiles, ly))
        k = self._k[name, self._wrap]
        k.set_args(*args)
        cl.enqueue_nd_range_kernel(self.device.queue, k, global_size, (lx, ly))

    def _launch_lookup(self, name: str, args, n: int) -> None:
        local = self._lookup_local[name]
        k = self._k[name, self._wrap]
        k.set_args(*args)
        cl.enqueue_nd_range_kernel(self.device.queue, k, (self.device.round_up(n, local),), (local,))

    # the job ----------------------------------------------------------------------------------

    def compute(self, boxes: ProjectedBoxes, particle_counts, bins: cl.Buffer, references: np.ndarray,
                flow: cl.Buffer | None = None, views: np.ndarray | None = None,
                others: tuple | None = None) -> LikelihoodResult:
        """Distances of every hypothesis in every camera.

        Args:
            boxes: the projected regions of the P hypotheses (same camera order).
            particle_counts: (T,) ints, the hypotheses of target t are the next counts[t] of the P.
            bins: device buffer (M, H, W) of ``bin_dtype``, see the module docstring.
            references: (T, M, n_bins) reference H-S histograms (any non-negative scale; all zeros =
                no reference, distance 1).
            flow: device buffer (M, H', W', 2) float32, or None (flow distances 1, counts 0).
            views: (T, M) bool, the views to evaluate (e.g. where the target is visible enough); the
                others get distance 1 and count 0 and cost nothing. None = all.
            others: (labels, downscale, masked): an occlusion raster of the T targets (device int32
                (M, ceil(H / downscale), ceil(W / downscale)), the index of the target shown per
                cell, -1 for none; :class:`mhtrack.ops.occlusion.OcclusionTest`) and (T, T) bool. The
                colour histogram of a hypothesis of target t then leaves out the pixels whose cell
                shows a target s with ``masked[t, s]``.
        Returns:
            :class:`LikelihoodResult` on the host.
        """
        P, M = boxes.n_boxes, self.n_cameras
        if boxes.n_cameras != M:
            raise ValueError(f"boxes were projected into {boxes.n_cameras} cameras, expected {M}")
        counts = np.asarray(particle_counts, dtype=np.int64).reshape(-1)
        if (counts < 0).any() or counts.sum() != P:
            raise ValueError(f"particle_counts must be non-negative and sum to the {P} hypotheses, "
                             f"got {counts.tolist()[:8]}{'...' if counts.size > 8 else ''}")
        T = counts.size
        refs = np.asarray(references, dtype=np.float64)
        if refs.shape != (T, M, self.n_bins):
            raise ValueError(f"references must be (T, M, bins) = ({T}, {M}, {self.n_bins}), got {refs.shape}")
        if not np.all(np.isfinite(refs)) or (refs < 0).any():
            raise ValueError("references must be finite and non-negative")
        if views is not None:
            views = np.asarray(views, dtype=bool)
            if views.shape != (T, M):
                raise ValueError(f"views must be (T, M) = ({T}, {M}) booleans, got shape {views.shape}")
        self._check_buffer("bins", bins, M * self.height * self.width * self.bin_dtype.itemsize)
        if flow is not None:
            self._check_buffer("flow", flow, M * self.flow_height * self.flow_width * 8)
        result = LikelihoodResult(np.ones((P, M), np.float32), np.ones((P, M), np.float32),
                                  np.zeros((P, M), np.int32), np.zeros((P, M), np.int32))
        if P == 0:
            return result
        queue, pool = self.device.queue, self._pool
        regions = np.empty((P, M, 4), np.int32)
        cl.enqueue_copy(queue, regions, boxes.regions, is_blocking=True)
        target_index = np.repeat(np.arange(T, dtype=np.int32), counts)
        target_of = pool.upload("target_of", target_index)
        if views is not None:
            # windows are planned from this copy: a skipped view gets no integral, and its regions,
            # outside every tile, count nothing
            regions[~views[target_index]] = 0

        out = {name: pool.get(name, P * M * 4) for name in ("colour", "colour_pixels", "flow", "flow_vectors")}
        self._colour(boxes, regions, counts, refs, bins, target_of, out["colour"], out["colour_pixels"],
                     others=others)

        if flow is not None:
            fs = np.float32(self.flow_scale)
            r = regions.astype(np.float32)  # float32 products, exactly as the kernel rounds them
            size = np.array([self.flow_width, self.flow_height] * 2, np.float32)
            flow_grid = np.concatenate([np.floor(r[..., :2] * fs), np.ceil(r[..., 2:] * fs)], axis=-1)
            flow_grid = np.clip(flow_grid, 0, size).astype(np.int64)
            flow_grid[(regions[..., 0] >= regions[..., 2]) | (regions[..., 1] >= regions[..., 3])] = 0
            min_mag = np.float32(self.flow_min_magnitude_px * self.flow_scale)
            centre = 2 * np.pi * np.arange(self.flow_direction_bins) / self.flow_direction_bins
            directions = pool.upload("flow_directions",
                                     np.concatenate([np.cos(centre), np.sin(centre)]).astype(np.float32))

            def flow_args(tiles, n_tiles, tile_of_window, integral, first, last, acc):
                return ((flow, np.int32(self.flow_width), np.int32(self.flow_height), min_mag, directions,
                         tiles, np.int32(n_tiles), integral),
                        (boxes.regions, np.int32(P), np.int32(M), target_of, fs, np.int32(self.flow_width),
                         np.int32(self.flow_height), tile_of_window, tiles, integral, boxes.motion_px,
                         np.int32(first), np.int32(last), acc, out["flow"], out["flow_vectors"]))

            self._run("flow", _windows(flow_grid, counts), np.full(T * M, self.flow_channels),
                      np.zeros((T * M, 2), np.int32), 8, 8, self.flow_channels, P * M, flow_args)

        cl.enqueue_copy(queue, result.colour, out["colour"], is_blocking=False)
        cl.enqueue_copy(queue, result.colour_pixels, out["colour_pixels"], is_blocking=False)
        if flow is not None:
            cl.enqueue_copy(queue, result.flow, out["flow"], is_blocking=False)
            cl.enqueue_copy(queue, result.flow_vectors, out["flow_vectors"], is_blocking=False)
        queue.finish()
        return result

    def region_histograms(self, boxes: ProjectedBoxes, particle_counts, bins: cl.Buffer, others=None) -> np.ndarray:
        """(P, M, n_bins) int32 H-S histograms of the regions' sampled foreground pixels (the counts
        that ``cv2.calcHist`` gives on the same samples), e.g. for building appearance models;
        ``others``: pixels of other targets left out, as for :meth:`compute`."""
        P, M = boxes.n_boxes, self.n_cameras
        counts = np.asarray(particle_counts, dtype=np.int64).reshape(-1)
        if boxes.n_cameras != M or (counts < 0).any() or counts.sum() != P:
            raise ValueError(f"particle_counts must be non-negative and sum to the {P} regions, and the "
                             f"boxes must be projected into {M} cameras")
        self._check_buffer("bins", bins, M * self.height * self.width * self.bin_dtype.itemsize)
        out = np.zeros((P, M, self.n_bins), np.int32)
        if P == 0:
            return out
        queue, pool = self.device.queue, self._pool
        regions = np.empty((P, M, 4), np.int32)
        cl.enqueue_copy(queue, regions, boxes.regions, is_blocking=True)
        target_of = pool.upload("target_of", np.repeat(np.arange(counts.size, dtype=np.int32), counts))
        dense = np.ones((counts.size, M, self.n_bins))  # every bin gets a channel, in bin order
        acc = self._colour(boxes, regions, counts, dense, bins, target_of, pool.get("colour", P * M * 4),
                           pool.get("colour_pixels", P * M * 4), finalise=False, others=others)
        full = np.empty((P, M, self.colour_channels), np.int32)
        cl.enqueue_copy(queue, full, acc, is_blocking=True)
        out[:] = full[..., :self.n_bins]
        return out

    def _colour(self, boxes, regions, counts, refs, bins, target_of, distance, pixels, finalise=True,
                others=None):
        """Enqueue the colour launches; with ``finalise`` False the counts of every bin stay in the
        returned accumulator (P x M x COLOUR_CHANNELS int32, the support being given by ``refs``);
        ``others``: as for :meth:`compute`."""
        P, M, T = boxes.n_boxes, self.n_cameras, len(counts)
        pool = self._pool
        if others is None:
            mask = (np.int32(0), pool.get("no_masked", 4), pool.get("no_labels", 4), np.int32(1), np.int32(1),
                    np.int32(1))
        else:
            labels, ds, masked = others
            ds = int(ds)
            if ds < 1:
                raise ValueError(f"the occlusion raster's downscale must be >= 1, got {ds}")
            masked = np.asarray(masked, bool)
            if masked.shape != (T, T):
                raise ValueError(f"masked must be (T, T) = ({T}, {T}) booleans, got shape {masked.shape}")
            cells_x, cells_y = -(-self.width // ds), -(-self.height // ds)
            self._check_buffer("labels", labels, M * cells_y * cells_x * 4)
            mask = (np.int32(T), pool.upload("masked_pairs", masked.astype(np.uint8)), labels, np.int32(cells_x),
                    np.int32(cells_y), np.int32(ds))
        mass = refs.sum(axis=2)
        valid = mass > 0
        sqrt_ref = np.sqrt(refs / np.where(valid, mass, 1.0)[..., None]).astype(np.float32)
        ref_buf = pool.upload("sqrt_reference", sqrt_ref)
        valid_buf = pool.upload("reference_valid", valid.astype(np.int32))
        # Each window's integral counts only the bins of its reference's support (plus the total).
        support = (sqrt_ref > 0).reshape(T * M, self.n_bins)
        n_support = support.sum(axis=1)
        channel_bins = pool.upload("channel_bins", np.nonzero(support)[1].astype(np.int32))
        window_channels = np.stack([np.cumsum(n_support) - n_support, n_support], axis=1).astype(np.int32)
        window_channels_buf = pool.upload("window_channels", window_channels)
        colour_channels = (n_support + CHUNK) // CHUNK * CHUNK

        s = self.pixel_stride
        colour_grid = (regions.astype(np.int64) + s - 1) // s
        cells = (colour_grid[..., 2] - colour_grid[..., 0]) * (colour_grid[..., 3] - colour_grid[..., 1])
        self._wrap = int(cells.max() < 1 << 16)

        def colour_args(tiles, n_tiles, tile_of_window, integral, first, last, acc):
            return ((bins, np.int32(self.width), np.int32(self.height), np.int32(s), np.int32(self.no_bin),
                     tiles, np.int32(n_tiles), channel_bins, integral, *mask),
                    (boxes.regions, np.int32(P), np.int32(M), target_of, np.int32(s), tile_of_window, tiles,
                     integral, ref_buf, valid_buf, window_channels_buf, channel_bins, np.int32(first),
                     np.int32(last), acc, distance, pixels))

        return self._run("colour", _windows(colour_grid, counts), colour_channels, window_channels,
                         2 if self._wrap else 4, 4, self.colour_channels, P * M, colour_args, finalise)

    def _run(self, kind: str, windows: np.ndarray, channels: np.ndarray, extra: np.ndarray, itemsize: int,
             acc_itemsize: int, acc_channels: int, n: int, kernel_args, finalise: bool = True) -> cl.Buffer:
        """Enqueue integral + lookup launches for every batch of tiles of one modality: ``channels``
        (T*M,) per window, integral values of ``itemsize`` bytes, ``acc_channels`` accumulated counts
        of ``acc_itemsize`` per region; ``kernel_args(tiles, n_tiles, tile_of_window, integral, first,
        last, accumulator)`` gives both kernels' arguments. Without ``finalise`` no launch computes
        distances: the accumulator (returned) keeps the counts."""
        plans = _plan(windows, channels, extra, itemsize, self.workspace_bytes)
        pool = self._pool
        if not plans:  # every region is empty: the lookups still write distance 1 and count 0
            plans = [(np.zeros((1, TILE_INTS), np.int32),
                      np.full(windows.shape[0] * windows.shape[1], -1, np.int32), 1, CHUNK)]
        # at least one cell, which the lookups of regions outside a launch's tiles read
        workspace = pool.get(f"{kind}_integral", max(acc_channels, max(p[2] for p in plans)) * itemsize)
        accumulate = len(plans) > 1 or not finalise
        acc = pool.get(f"{kind}_accumulator", n * acc_channels * acc_itemsize if accumulate else 8)
        for i, (records, tile_of_window, _, most_channels) in enumerate(plans):
            # In-order queue: a later upload into the same buffer runs after this batch's launches.
            tiles = pool.upload(f"{kind}_tiles", records)
            tow = pool.upload(f"{kind}_tile_of_window", tile_of_window)
            n_tiles = len(records) if tile_of_window.max(initial=-1) >= 0 else 0
            integral_args, lookup_args = kernel_args(tiles, n_tiles, tow, workspace, i == 0,
                                                     finalise and i == len(plans) - 1, acc)
            if n_tiles:
                self._launch_integral(f"{kind}_integral", integral_args, n_tiles, most_channels)
            self._launch_lookup(f"{kind}_distance", lookup_args, n)
        return acc
