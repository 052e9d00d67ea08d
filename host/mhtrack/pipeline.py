"""One frame set through the system (DESIGN.md "One frame, as data"; thesis Fig. 3.5).

:class:`FrameProcessor` owns the kernels of a camera set and keeps their buffers on the device:
upload and pre-processing (``bgsub``), flow (``tvl1``), integral images (``occupancy``), and, on
the tracker's demand, the occlusion test (``occlusion``) and the hypotheses (``project`` +
``likelihood``). :class:`DeviceObserver` is the tracker's view of one processed frame set;
:class:`TrackerEngine` runs source -> processor -> tracker -> snapshot for ``mhtrack track`` and
the live service.

The colour distance the filters use is the Bhattacharyya distance between the region's histogram
over all its pixels, background pixels in a bin of their own, and the target's foreground-only
reference. The likelihood kernel gives the foreground-only coefficient BC_fg and the foreground
pixel count n_fg of each region; with the region's sampled pixel count n, the coefficient over all
pixels is sqrt(n_fg / n) * BC_fg. A region that holds less of the person then scores worse even
where its colours match: that is what localises a target (the thesis's background-segmented
image has its background black, which lands in one bin in the same way).
"""

from __future__ import annotations

import collections
import dataclasses
import time

import numpy as np

from mhtrack.config import Config, ConfigError
from mhtrack.health import engine_health
from mhtrack.ops.bgsub import BackgroundSubtractor
from mhtrack.ops.claimed import ClaimedCounts, ClaimedTables
from mhtrack.ops.hypotheses import HypothesisKernels
from mhtrack.ops.occlusion import OcclusionTest
from mhtrack.ops.occupancy import Occupancy
from mhtrack.ops.pom import OccupancyMap, PomParams, block_strips
from mhtrack.ops.project import REGION_BEHIND, REGION_OUTSIDE, BoxProjector, ProjectedBounds
from mhtrack.rig import (Areas, RigError, check_views, coverage_warning, crossing_warning, resolve_areas, room_size,
                         room_tracking_area)
from mhtrack.robustness.background_update import BackgroundUpdate, region_mask
from mhtrack.robustness.empty_room import SurfaceMaps, first_background
from mhtrack.robustness.lighting import (LightChangeDetector, LightingModelError, StableClasses, configured_model,
                                         median_brightness, normalise_counts)
from mhtrack.snapshot import OnlineParams, Snapshot, TargetState
from mhtrack.sources import FolderSource, stack_frames
from mhtrack.tracking.claimed import counted_targets
from mhtrack.tracking.detection import floor_grid, grid_shape, scan_area, silhouette_strips, split_by_cover
from mhtrack.tracking.ghosts import MOTION_FRAMES, MOVING_SHARE, moving_share, surroundings_distance
from mhtrack.tracking.tracker import Tracker

NO_BIN_U16 = 0xFFFF  # bgsub's int16 "no bin" (-1) read as the likelihood kernel's uint16
DETECTION_STRIPS = 6
# the occupancy map's person: a box as wide as the target box is deep, so that its silhouette
# holds a body with arms in every view (the target box is the torso's), in strips as the scan's
MAP_STRIPS = 4
# the map reads the foreground in square tiles, about this many across a view: finer costs time,
# coarser pulls people standing close towards each other (200 x 150 views in tiles of 4 placed
# two box people 0.6 m apart 0.3 m apart; in tiles of 2, 0.5 m)
MAP_TILES_ACROSS = 160
# each frame set's map starts from the last one's: a few iterations follow people who moved
MAP_ITERATIONS, MAP_TOLERANCE = 10, 1e-3
# the map's prior is the chance that a cell holds a person: this many people per square metre
# of floor, whatever the cells' size (at 10 cm cells 0.003; 0.01, the paper's, was worse on the
# dev scenes); its sigma (the paper's scale of the distance between a view and the map); and the
# share of a view that may stay unexplained: with the paper's 0.01 a phantom explained floor
# shadows in a scene under one lamp, 0.03 drops it and costs 0.03-0.05 of detection MODA on dev
# scenes, 0.2 costs 0.37 (journal 2026-12-22)
MAP_PEOPLE_PER_M2 = 0.3
MAP_SIGMA = 0.005
MAP_NOISE = 0.03
# A view more than this share foreground has lost its background model (a light change not yet
# confirmed, a camera knocked): it leaves detection rather than register what the mask makes up.
FOREGROUND_FLOOD = 0.35
# A view whose background model is being rebuilt leaves detection for this long (s); the rest of the
# rebuild (the pixels the targets still hide) goes on while it detects again.
REBUILD_S = 1.0
# The regions of the people found in the first frame set keep the empty room's background so long
# (unlearned), time enough for the tracker to register them and freeze their regions itself; one
# is let go as soon as a target stands within detector.exclusion_radius of it (the spot it leaves,
# if restored imperfectly, is learned then)
START_HOLD_S = 4.0
SILHOUETTE_CACHE_MIN = 500  # position sets this large (floor grids) keep their silhouettes


def sampled_pixels(regions: np.ndarray, stride: int) -> np.ndarray:
    """Pixels the likelihood kernel samples in regions (..., 4) x0, y0, x1, y1 on its stride grid
    (anchored at the image origin)."""
    r = regions.astype(np.int64)
    c = -(-r // stride)  # ceil division
    return np.maximum(c[..., 2] - c[..., 0], 0) * np.maximum(c[..., 3] - c[..., 1], 0)


def flow_pixels(regions: np.ndarray, likelihood) -> np.ndarray:
    """Flow-field pixels under regions (..., 4) of the image, on the likelihood kernel's grid
    (the region scaled by the flow's scale, floor of the start, ceiling of the end, clipped)."""
    s = np.float32(likelihood.flow_scale)
    r = regions.astype(np.float32)  # float32 products, as the kernel's grid rounds them
    size = np.array([likelihood.flow_width, likelihood.flow_height] * 2)
    grid = np.concatenate([np.floor(r[..., :2] * s), np.ceil(r[..., 2:] * s)], axis=-1)
    grid = np.clip(grid, 0, size).astype(np.int64)
    return np.maximum(grid[..., 2] - grid[..., 0], 0) * np.maximum(grid[..., 3] - grid[..., 1], 0)


def full_region_distance(colour_fg: np.ndarray, fg_pixels: np.ndarray, sampled: np.ndarray) -> np.ndarray:
    """Bhattacharyya distance over all the region's pixels (background in its own bin) from the
    kernel's foreground-only distance ``colour_fg``, its foreground count and the sampled count."""
    fill = np.where(sampled > 0, fg_pixels / np.maximum(sampled, 1), 0.0)
    bc = np.sqrt(np.clip(fill, 0.0, 1.0)) * (1.0 - colour_fg.astype(np.float64) ** 2)
    return np.where(fg_pixels > 0, np.sqrt(np.clip(1.0 - bc, 0.0, 1.0)), 1.0)


def map_block(width: int) -> int:
    """The side in pixels of the occupancy map's tiles for views ``width`` pixels wide."""
    return max(1, int(width) // MAP_TILES_ACROSS)


def tile_shares(masks: np.ndarray, block: int) -> np.ndarray:
    """(M, ceil(H / block), ceil(W / block)) float32: the share of set pixels of the masks (M, H, W)
    in each block x block tile (tiles at the edges hold fewer pixels)."""
    m, h, w = masks.shape
    th, tw = -(-h // block), -(-w // block)
    padded = np.zeros((m, th * block, tw * block), np.float32)
    padded[:, :h, :w] = masks
    inside = np.zeros((th * block, tw * block), np.float32)
    inside[:h, :w] = 1
    tiles = (m, th, block, tw, block)
    return (padded.reshape(tiles).sum(axis=(2, 4)) / inside.reshape(tiles[1:]).sum(axis=(1, 3))).astype(np.float32)


def map_model(box_size, grid_step: float) -> tuple[tuple[float, float, float], PomParams]:
    """The occupancy map's person box (``box_size``, the target box, made square) and its model
    for cells ``grid_step`` m apart."""
    width, depth, height = box_size
    side = max(width, depth)
    prior = min(0.5, MAP_PEOPLE_PER_M2 * grid_step * grid_step)
    return (side, side, height), PomParams(prior=prior, sigma=MAP_SIGMA, noise=MAP_NOISE)


class FrameProcessor:
    """The kernels of M cameras of one image size, for one config."""

    def __init__(self, device, cameras, cfg: Config):
        self.recent_frames: collections.deque = collections.deque(maxlen=MOTION_FRAMES + 1)
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) != 1:
            raise ValueError(f"all cameras must have one image size; got {sorted(sizes)}")
        self.device, self.cameras, self.cfg = device, list(cameras), cfg
        self.width, self.height = sizes.pop()
        m = len(cameras)
        self.bgsub = BackgroundSubtractor(device, m, self.height, self.width, cfg.background,
                                          v_bins=cfg.lighting.bins, storage=cfg.device.model_storage)
        self.occupancy = Occupancy(device, m, self.height, self.width)
        self.occlusion = OcclusionTest(device, cameras, cfg.occlusion.downscale, cfg.tracker.box_size)
        self.claimed = ClaimedCounts(device, self.occlusion)
        self.head_projector = BoxProjector(device, cameras, cfg.tracker.head_box)
        self.flow = None
        if cfg.flow.enabled:
            from mhtrack.ops.tvl1 import TVL1Flow, params_from_config
            self.flow = TVL1Flow(device, m, self.height, self.width, params_from_config(cfg.flow),
                                 image_scale=cfg.flow.image_scale)
        flow_size = None if self.flow is None else (self.flow.flow_shape[2], self.flow.flow_shape[1])
        self.hypotheses = HypothesisKernels(device, cameras, cfg, flow_size=flow_size, no_bin=NO_BIN_U16,
                                            bin_dtype=np.uint16)
        self.frames_seen = 0
        self._silhouettes: dict[tuple, tuple] = {}
        self._map: OccupancyMap | None = None
        self._map_cells, self._map_held = b"", None

    def process(self, frames: np.ndarray, timings: dict, frozen_boxes=None) -> None:
        """Queue one frame set ((M, H, W, 3) uint8 BGR) through pre-processing, flow and the
        integral images, timing each stage. ``frozen_boxes``: None or per camera (N_c, 4) int
        rectangles where the background model is not learned (``BackgroundSubtractor.apply``)."""
        q = self.device.queue
        t0 = time.perf_counter()
        # the host's copies of the last frame sets, for the rare questions about colours and
        # motion (ghosts): [-1] is this frame set
        self.recent_frames.append(frames)
        self.bgsub.apply(frames, frozen_boxes=frozen_boxes)
        q.finish()
        t1 = time.perf_counter()
        timings["preprocess"] = 1e3 * (t1 - t0)
        if self.flow is not None:
            self.flow.push(self.bgsub.grey)
            if self.frames_seen >= 1:
                self.flow.compute()
            q.finish()
            t2 = time.perf_counter()
            timings["flow"] = 1e3 * (t2 - t1)
            t1 = t2
        self.occupancy.integrate(self.bgsub.mask)
        self.frames_seen += 1
        timings["integral"] = 1e3 * (time.perf_counter() - t1)

    @property
    def flow_ready(self) -> bool:
        return self.flow is not None and self.frames_seen >= 2

    def silhouettes(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The boxes' silhouette strips in every camera, (M, N * S, 4) int32, and (M, N) whole in
        view. The floor scan asks for the same grid every frame: the answers for the largest
        sets of positions asked for (the grid) are kept, not those for a few probes."""
        key = positions.tobytes()
        hit = self._silhouettes.get(key)
        if hit is not None:
            return hit
        rects, in_view = [], []
        for cam in self.cameras:
            r, v = silhouette_strips(cam, positions, self.cfg.tracker.box_size, DETECTION_STRIPS)
            rects.append(r.reshape(-1, 4))
            in_view.append(v)
        answer = (np.array(rects, np.int32), np.array(in_view))
        if len(positions) >= SILHOUETTE_CACHE_MIN:
            self._silhouettes[key] = answer
        return answer

    def occupancy_map(self, cells: np.ndarray, views: np.ndarray, occupied: np.ndarray | None = None,
                      foreground: np.ndarray | None = None, iterations: int = MAP_ITERATIONS) -> np.ndarray:
        """(C,) the occupancy of the floor cells (C, 3) in the map of this frame set's foreground
        in ``views`` (M,) bool, from the last frame set's map of the same cells; the cells
        ``occupied`` (C,) bool are held occupied (tracked people), and those held last time start
        again from the prior. ``foreground`` (M, H, W) bool, where given, is explained instead of
        the background model's mask, from the prior, and the frame sets' map is left as it was;
        ``iterations``: at most so many (a map from the prior needs more than one warm-started
        from the last frame set's)."""
        block = map_block(self.width)
        key = cells.tobytes()
        box, params = map_model(self.cfg.tracker.box_size, self.cfg.detector.grid_step)
        if self._map is None or key != self._map_cells:
            h, w = -(-self.height // block), -(-self.width // block)
            strips = np.stack([silhouette_strips(cam, cells, box, MAP_STRIPS)[0] for cam in self.cameras])
            self._map = OccupancyMap(self.device, block_strips(strips, block, h, w), h, w, params)
            self._map_cells, self._map_held = key, None
            initial = np.full(len(cells), params.prior)
        else:
            initial = self._map.q.copy()
        held = np.zeros(len(cells), bool) if occupied is None else np.asarray(occupied, bool)
        if foreground is not None:
            last = initial
            initial = np.full(len(cells), params.prior)
            initial[held] = 1.0
            self._map.set_foreground(tile_shares(foreground, block))
            q = self._map.solve(iterations, MAP_TOLERANCE, initial=initial, fixed=held, views=views)
            self._map.q[:] = last
            return q.astype(np.float64)
        if self._map_held is not None:
            initial[self._map_held] = params.prior
        initial[held] = 1.0
        self._map_held = held
        self._map.foreground_from(self.occupancy.integral, self.height, self.width, block)
        q = self._map.solve(iterations, MAP_TOLERANCE, initial=initial, fixed=held, views=views)
        return q.astype(np.float64)

    def head_boxes(self, positions: np.ndarray) -> ProjectedBounds:
        """The head boxes (``tracker.head_box`` from ``tracker.head_bottom`` up) above ``positions``
        (N, 3), projected on the device: their bounding rectangles are their silhouettes (they
        are small), camera-major for the integral images."""
        return self.head_projector.bounds(positions, self.cfg.tracker.head_bottom)

    def foreground_fractions(self) -> np.ndarray:
        """(M,) share of each view's pixels that are foreground (from the integral images)."""
        whole = np.tile(np.array([[[0, 0, self.width, self.height]]], np.int32), (len(self.cameras), 1, 1))
        fraction, _, _ = self.occupancy.rectangles(whole)
        return fraction[:, 0].astype(np.float64)

    def v_histograms(self) -> np.ndarray:
        """(M, bins) normalised V histograms of the last frame set (small: read back)."""
        return normalise_counts(self.bgsub.read_v_histogram())


class DeviceObserver:
    """The tracker's observer (see :mod:`mhtrack.tracking.tracker`) over the processor's buffers
    for the current frame set. ``usable``: (M,) bool, the cameras that delivered this frame."""

    def __init__(self, processor: FrameProcessor, dt: float, usable: np.ndarray):
        self.p, self.dt, self.usable = processor, dt, np.asarray(usable, bool)
        self.box = processor.cfg.tracker.box_size
        # the frame's occlusion tests by positions, each with the claimed-cell tables of its
        # raster once asked for (the update, the references waiting for a clean view and every
        # registration test ask about the same few rasters); the device buffers hold the raster
        # of the last test computed only (the wrapper reuses them)
        self._occlusion: dict[bytes, list] = {}
        self._on_device: bytes | None = None
        # the particles of the last ``distances`` and their projection, kept on the device
        self._particles: tuple = (None, None)
        self._claimed: tuple = (None, None)  # (question, counts) of the last _claimed_counts
        self._mask = None  # the foreground masks on the host, read once asked for

    def background_match(self, positions, others=None):
        """(N, M) :func:`~mhtrack.tracking.ghosts.surroundings_distance` of the boxes at
        ``positions`` (N, 3) in every usable view that sees them and where their foreground has
        not moved over the last ``MOTION_FRAMES`` frames (1 elsewhere), the regions of the boxes
        at ``others`` (K, 3) left out; asked at registration and twice a second about targets
        standing still, so the masks are read back and the colours compared on the host."""
        p = self.p
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        others = np.zeros((0, 3)) if others is None else np.asarray(others, np.float64).reshape(-1, 3)
        out = np.ones((len(pos), len(p.cameras)))
        if self._mask is None:
            self._mask = p.bgsub.read_mask()
        boxes = p.hypotheses.projector.project(np.concatenate([pos, others]), None, 0.0,
                                               prefix="ghosts").read(p.device.queue)
        flags, rects = boxes["flags"], boxes["regions"]
        now, before = p.recent_frames[-1], p.recent_frames[0]
        # the others' pixels are those the background model does not learn under them
        grow = np.array([-1, -1, 1, 1]) * p.cfg.background.freeze_margin_px
        for i in range(len(pos)):
            for m in np.flatnonzero(self.usable & (flags[i] == 0)):
                near = rects[len(pos):, m][flags[len(pos):, m] == 0].astype(np.int64) + grow
                if moving_share(before[m], now[m], self._mask[m], rects[i, m], near) > MOVING_SHARE:
                    continue  # a person moves there
                out[i, m] = surroundings_distance(now[m], self._mask[m], rects[i, m], near)
        return out

    def visible_fraction(self, positions):
        pos = np.asarray(positions, np.float64)
        return self._occlusion_test(pos)[0].visible_fraction.astype(np.float64) * self.usable[None, :]

    def _occlusion_test(self, pos: np.ndarray, on_device: bool = False) -> list:
        """[occlusion result, ClaimedTables or None] of the boxes at ``pos`` (T, 3), computed once
        per frame set, or again if ``on_device`` and another test has taken the buffers since."""
        key = pos.tobytes()
        test = self._occlusion.get(key)
        if test is None or (on_device and self._on_device != key):
            result = self.p.occlusion.compute(pos, union_mask=False)
            test = self._occlusion[key] = [result, None if test is None else test[1]]
            self._on_device = key
        return test

    def distances(self, particles, owner, velocities, references, views, others=None, masked=None):
        p = self.p
        counts = np.bincount(owner, minlength=len(references))
        views = views & self.usable[None, :]
        hk = p.hypotheses
        parts = np.asarray(particles, np.float64)
        boxes = hk.projector.project(parts, np.asarray(velocities, np.float64), self.dt, prefix="particles")
        self._particles = (parts.tobytes(), boxes)
        flow = p.flow.flow if p.flow_ready else None
        raster = None
        if others is not None:
            T = len(references)
            masked = ~np.eye(T, dtype=bool) if masked is None else masked
            raster = (self._occlusion_test(np.asarray(others, np.float64), on_device=True)[0].labels,
                      p.occlusion.downscale, masked)
        res = hk.likelihood.compute(boxes, counts, p.bgsub.hs_bin, references[..., :-1], flow, views=views,
                                    others=raster)
        regions = boxes.read(p.device.queue, ("regions",))["regions"]
        colour = full_region_distance(res.colour, res.colour_pixels,
                                      sampled_pixels(regions, p.cfg.tracker.pixel_stride))
        if flow is None:
            return colour, res.flow.astype(np.float64)
        # the flow histogram is likewise taken over all the region's flow pixels: a region that
        # holds less of the moving person scores worse
        return colour, full_region_distance(res.flow, res.flow_vectors, flow_pixels(regions, hk.likelihood))

    def claimed_fraction(self, particles, owner, positions, pairs=None, nearer_only: bool = False):
        """The raster of this frame set's occlusion test at ``positions`` and the projection of
        the last ``distances(particles, ...)`` are reused rather than computed again.
        ``pairs`` (T, T) bool: count only the targets b with ``pairs[owner, b]``; ``nearer_only``:
        only those nearer to the camera than the hypothesis."""
        claimed, nearer, cells = self._claimed_counts(particles, owner, positions, pairs)
        shown = nearer if nearer_only else claimed
        return np.where(cells > 0, shown / np.maximum(cells, 1), 0.0) * self.usable[None, :]

    def visible_beside(self, positions, others):
        """(N, M) visible fraction of a box at each of ``positions`` in an occlusion test with the
        boxes at ``others`` (K, 3) (``visible_fraction`` of the K + 1 boxes, the last row), each
        on its own: the share of its cells that no nearer one of them covers, from the raster of
        ``others`` alone."""
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        others = np.asarray(others, np.float64).reshape(-1, 3)
        _, nearer, cells = self._claimed_counts(pos, np.full(len(pos), len(others)), others, None)
        return np.where(cells > 0, 1.0 - nearer / np.maximum(cells, 1), 0.0) * self.usable[None, :]

    def _claimed_counts(self, particles, owner, positions, pairs) -> tuple:
        """The claimed-cell counts (``ClaimedCounts.counts``) of the boxes at ``particles`` in the
        raster of ``positions``; the last question is kept, since the tracker asks for both depths
        of one (the colour and the flow of the particles, the visibility and the coverage of a
        candidate)."""
        p = self.p
        parts = np.asarray(particles, np.float64)
        owner = np.asarray(owner, np.int64)
        pos = np.asarray(positions, np.float64)
        key = (parts.tobytes(), owner.tobytes(), pos.tobytes(),
               None if pairs is None else np.asarray(pairs, bool).tobytes())
        if self._claimed[0] == key:
            return self._claimed[1]
        tables = self._claimed_tables(pos)
        particles_key, boxes = self._particles
        if particles_key != key[0]:
            boxes = p.hypotheses.projector.project(parts, prefix="claimed")
        counts = p.claimed.counts(tables, boxes, owner, counted_targets(owner, pairs, tables.n_targets))
        self._claimed = (key, counts)
        return counts

    def head_claimed(self, positions, others):
        """(N, M) share of the head boxes' rectangles above ``positions`` that the silhouettes of
        the targets' boxes at ``others`` (K, 3) cover (their strips, as the floor scan's), and
        (N, M) the foreground fraction of the part they leave uncovered (0 where none is left).
        The bounding rectangles the occlusion raster paints would be too coarse: seen obliquely a
        box's rectangle is up to half empty, and from the corner cameras it holds the head of a
        person standing beside it in most views."""
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        heads = self.p.head_boxes(pos).read(self.p.device.queue)["rects"]
        bodies, _ = self.p.silhouettes(np.asarray(others, np.float64).reshape(-1, 3))
        M, N = heads.shape[:2]
        pieces = [[split_by_cover(heads[m, i], bodies[m]) for i in range(N)] for m in range(M)]
        n = max([len(cells) for row in pieces for cells, _ in row] + [1])
        rects, covered = np.zeros((M, N, n, 4), np.int32), np.zeros((M, N, n), bool)
        for m, row in enumerate(pieces):
            for i, (cells, inside) in enumerate(row):
                rects[m, i, :len(cells)], covered[m, i, :len(cells)] = cells, inside
        _, fg, area = self.p.occupancy.rectangles(rects.reshape(M, N * n, 4))
        fg, area = fg.reshape(M, N, n).astype(np.float64), area.reshape(M, N, n).astype(np.float64)
        total, free = area.sum(axis=2), np.where(covered, 0.0, area).sum(axis=2)
        claimed = np.where(total > 0, (total - free) / np.maximum(total, 1), 0.0)
        free_fill = np.where(free > 0, np.where(covered, 0.0, fg).sum(axis=2) / np.maximum(free, 1), 0.0)
        return claimed.T * self.usable[None, :], free_fill.T * self.usable[None, :]

    def _claimed_tables(self, positions) -> ClaimedTables:
        """The claimed-cell tables of the occlusion raster of the boxes at ``positions``."""
        pos = np.asarray(positions, np.float64)
        test = self._occlusion_test(pos)
        if test[1] is None:
            test = self._occlusion_test(pos, on_device=True)
            test[1] = self.p.claimed.tables(test[0])
        return test[1]

    def head_fill(self, positions):
        """The head boxes' foreground fraction, from the integral images of the frame set. The
        boxes are projected and looked up on the device (2000 particles' head boxes in four views
        took 7 ms projected on the host)."""
        p = self.p
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        if not len(pos):
            return np.zeros((0, len(p.cameras))), np.zeros((0, len(p.cameras)), bool)
        heads = p.head_boxes(pos)
        fraction = p.occupancy.rectangles(heads.rects, count=len(pos))[0].T.astype(np.float64)
        return fraction, heads.read(p.device.queue)["in_view"].T & self.usable[None, :]

    def occupancy_map(self, cells, views, occupied=None):
        return self.p.occupancy_map(np.asarray(cells, np.float64), np.asarray(views, bool) & self.usable, occupied)

    def occupancy(self, positions):
        p = self.p
        pos = np.asarray(positions, np.float64)
        rects, in_view = p.silhouettes(pos)
        _, fg, area = p.occupancy.rectangles(rects)
        fg = fg.reshape(len(p.cameras), len(pos), DETECTION_STRIPS).sum(axis=2)
        area = area.reshape(len(p.cameras), len(pos), DETECTION_STRIPS).sum(axis=2)
        fraction = np.where(area > 0, fg / np.maximum(area, 1), 0.0).T
        return fraction, in_view.T & self.usable[None, :]

    def histograms(self, positions, others=None):
        """Foreground H-S histograms (background bin 0) of the boxes at ``positions``, for new
        appearance models; with ``others`` (K, 3), the pixels that their occlusion raster gives to
        one of them are left out."""
        p = self.p
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        hk = p.hypotheses
        boxes = hk.projector.project(pos, prefix="histograms")
        counts, raster = [len(pos)], None
        if others is not None and len(others):
            others = np.asarray(others, np.float64)
            K = len(others)
            masked = np.zeros((K + len(pos),) * 2, dtype=bool)
            masked[K:, :K] = True
            raster = (self._occlusion_test(others, on_device=True)[0].labels, p.occlusion.downscale, masked)
            counts = [0] * K + counts
        counts = hk.likelihood.region_histograms(boxes, counts, p.bgsub.hs_bin, others=raster).astype(np.float64)
        counts[:, ~self.usable] = 0
        total = counts.sum(axis=2)
        hist = np.zeros(counts.shape[:2] + (counts.shape[2] + 1,))
        hist[..., :-1] = counts / np.maximum(total, 1)[..., None]
        return hist, total.astype(int)


def areas_in_force(source: FolderSource, cfg: Config) -> tuple[Config, Areas, list[str]]:
    """``cfg`` with the tracking and detection areas of ``source``'s rig in force
    (:func:`mhtrack.rig.resolve_areas`), the areas, and warnings where the rig sees part of the
    tracking area with too few cameras or from too few directions. Raises :class:`RigError` where a
    camera's calibration cannot be watching the tracking area (:func:`mhtrack.rig.check_views`)."""
    areas = resolve_areas(cfg.areas.tracking_area, cfg.areas.detection_area, room_tracking_area(source.folder),
                          source.cameras)
    check_views(source.cameras, areas)
    cfg = dataclasses.replace(cfg, areas=dataclasses.replace(cfg.areas, tracking_area=areas.tracking,
                                                             detection_area=areas.detection))
    warnings = [coverage_warning(source.cameras, areas.tracking), crossing_warning(source.cameras, areas.tracking)]
    return cfg, areas, source.notes + [w for w in warnings if w]


class TrackerEngine:
    """Source -> frame processor -> tracker -> :class:`~mhtrack.snapshot.Snapshot`, one frame set
    per :meth:`step`; the engine the live service and ``mhtrack track`` drive. ``cfg``'s areas,
    where empty, are taken from the source's rig: :attr:`cfg` holds those in force, :attr:`areas`
    says where they came from and :attr:`warnings` where the rig falls short."""

    def __init__(self, source: FolderSource, cfg: Config, device=None, seed: int = 0):
        if cfg.tracker.min_views > len(source.cameras):
            raise RigError(f"tracker.min_views is {cfg.tracker.min_views} and the input has {len(source.cameras)} "
                           f"camera(s): no target could ever be updated; lower it or add cameras")
        if device is None:
            from mhtrack.device import configured_device
            device = configured_device(cfg.device.name)
        cfg, self.areas, self.warnings = areas_in_force(source, cfg)
        self.source, self.cfg, self.device = source, cfg, device
        self.cameras = tuple(source.camera_names)
        self.fps = source.fps
        self.processor = FrameProcessor(device, source.cameras, cfg)
        self.seed = seed
        self.tracker = Tracker(cfg, len(source.cameras), source.fps, seed=seed)
        self.params = OnlineParams(cfg)
        self.lighting_model = configured_model(cfg.lighting) if cfg.lighting.enabled else None
        self._restart_lighting(cfg.lighting)
        self._rebuild_started = np.full(len(source.cameras), -np.inf)
        self.lighting = {name: "good" for name in self.cameras}
        self.background_update = BackgroundUpdate(len(source.cameras), self.processor.height, self.processor.width)
        self.room = room_size(source.folder)
        self.start_people = np.zeros((0, 3))
        self.index = 0
        self._last_good = [None] * len(source.cameras)
        self._images: dict = {}
        # optional callable(observer) -> observer: sees what the tracker measures (the experiments)
        self.observer_wrapper = None

    def reset(self) -> None:
        self.index = 0
        self.processor = FrameProcessor(self.device, self.source.cameras, self.cfg)
        self.tracker = Tracker(self.cfg, len(self.source.cameras), self.fps, seed=self.seed)
        self._restart_lighting(self.cfg.lighting)
        self._rebuild_started = np.full(len(self.source.cameras), -np.inf)
        self.background_update = BackgroundUpdate(len(self.source.cameras), self.processor.height,
                                                  self.processor.width)
        self.start_people = np.zeros((0, 3))

    def recover(self) -> None:
        """After a :meth:`step` that raised: the tracking starts afresh (no targets, filters or
        pending detections) with the frame after the one that failed; the background model, the
        lighting and the source's position are kept, so that the people are found again in the
        next frames rather than after the source is played again from its start."""
        self.index += 1
        self.tracker = Tracker(self.cfg, len(self.source.cameras), self.fps, seed=self.seed)

    def step(self) -> Snapshot | None:
        if self.index >= len(self.source):
            return None
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        fs = self.source.read(self.index)
        # a camera that failed this frame keeps its last image for the background model and is
        # left out of every measurement of the frame
        images = [img if img is not None else last for img, last in zip(fs.images, self._last_good)]
        usable = np.array([img is not None for img in fs.images])
        self._last_good = [img if img is not None else last for img, last in zip(fs.images, self._last_good)]
        frames, have = stack_frames(type(fs)(fs.index, images), self.source.cameras)
        usable &= have
        timings["acquire"] = 1e3 * (time.perf_counter() - t0)
        self._release_start_people()
        self.processor.process(frames, timings, self._frozen_boxes())
        events = [{"type": "camera_problem", "frame": self.index, "message": m} for m in fs.problems]
        if self.index == 0 and self.cfg.background.empty_room_at_start:
            t_room = time.perf_counter()
            self.start_people = self._empty_room(frames)
            timings["empty_room"] = 1e3 * (time.perf_counter() - t_room)
            if len(self.start_people):
                events.append({"type": "people_at_start", "frame": self.index, "positions":
                               [[round(float(x), 3), round(float(y), 3)] for x, y in self.start_people[:, :2]]})
        changed = self._classify_lighting(events)
        self._update_background(frames, changed, events)
        flooded = self.processor.foreground_fractions() > FOREGROUND_FLOOD
        rebuilding = self.index - self._rebuild_started < REBUILD_S * self.fps
        self.tracker.detection_views = usable & ~flooded & ~rebuilding
        t1 = time.perf_counter()
        observer = DeviceObserver(self.processor, 1.0 / self.fps, usable)
        if self.observer_wrapper is not None:
            observer = self.observer_wrapper(observer)
        ev = self.tracker.step(self.index, observer, [self.lighting[c] for c in self.cameras])
        if self.tracker.ghosts:
            self._forget_ghosts(frames, self.tracker.ghosts)
        timings["tracker"] = 1e3 * (time.perf_counter() - t1)
        timings.update(self.tracker.timings_ms)
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        self._images = {name: img for name, img in zip(self.cameras, images) if img is not None}
        health = engine_health(self.cameras, self.source.camera_states(), self.background_update.cameras_updating(),
                               self.tracker.detection_views, self.cfg.detector.enabled)
        snap = Snapshot(self.index, self.index / self.fps, tuple(self._target_states()), dict(self.lighting),
                        "updating" if self.background_update.active else "idle", timings, tuple(events + ev.events),
                        health=health)
        self.index += 1
        return snap

    def _classify_lighting(self, events: list) -> list[int]:
        """Classify the views' lighting every few frames; returns the cameras whose class changed."""
        if self.lighting_model is None or self.index % self.cfg.lighting.every_n_frames:
            return []
        histograms = self.processor.v_histograms()
        before = dict(self.lighting)
        self.light_classes.update(self.lighting_model.predict(histograms))
        for m, state in enumerate(self.light_classes.state):
            if state is not None:
                self.lighting[self.cameras[m]] = state
        changed = []
        for m, level, now in self.light_changes.update(median_brightness(histograms)):
            name = self.cameras[m]
            events.append({"type": "lighting_change", "frame": self.index, "camera": name,
                           "from": before[name], "to": self.lighting[name],
                           "brightness_from": round(level, 4), "brightness_to": round(now, 4)})
            changed.append(m)
        return changed

    def _target_positions(self) -> np.ndarray:
        """(T, 3) the targets' estimated positions, metres."""
        return np.array([t.position for t in self.tracker.targets.values()]).reshape(-1, 3)

    def _regions_per_camera(self, positions: np.ndarray | None = None) -> list[np.ndarray]:
        """Each camera's (N, 4) rectangles of the boxes at ``positions`` (N, 3) that it sees;
        by default the targets' boxes, L(t) of Eq. 4.1."""
        if positions is None:
            positions = self._target_positions()
        if not len(positions):
            return [np.zeros((0, 4), int)] * len(self.cameras)
        boxes = self.processor.hypotheses.projector.project(positions, None, 0.0).read(self.device.queue)
        return [boxes["regions"][boxes["flags"][:, m] == 0, m] for m in range(len(self.cameras))]

    def _empty_room(self, frames) -> np.ndarray:
        """Start the background model from the empty room (:func:`first_background`); the
        positions (N, 3) of the people found standing in it."""
        dcfg = self.cfg.detector
        area = scan_area(self.cfg.areas.detection_area, self.cfg.areas.tracking_area, dcfg.edge_margin)
        return first_background(self.processor, frames, SurfaceMaps(self.processor.cameras, self.room),
                                floor_grid(area, dcfg.grid_step), grid_shape(area, dcfg.grid_step), dcfg,
                                self.cfg.tracker.box_size, self.cfg.background.freeze_margin_px)

    def _release_start_people(self) -> None:
        """Let go of the people found in the first frame set once ``START_HOLD_S`` has passed, and
        of each one as soon as a target stands within ``detector.exclusion_radius`` of them."""
        if self.index >= START_HOLD_S * self.fps:
            self.start_people = np.zeros((0, 3))
        elif len(self.start_people) and self.tracker.targets:
            targets = self._target_positions()
            gap = np.hypot(*(self.start_people[:, None, :2] - targets[None, :, :2]).transpose(2, 0, 1))
            self.start_people = self.start_people[gap.min(axis=1) > self.cfg.detector.exclusion_radius]

    def _frozen_boxes(self) -> list[np.ndarray] | None:
        """Where the background model must not learn this frame: the targets' regions from the
        previous frame set's estimates and those of the people found in the empty room's first
        frame set that are held still (``START_HOLD_S``), enlarged by
        ``background.freeze_margin_px`` (None: nowhere)."""
        bg = self.cfg.background
        targets = self._target_positions()
        if not bg.freeze_under_targets or not (len(targets) or len(self.start_people)):
            return None
        positions = np.concatenate([targets, self.start_people])
        grow = np.array([-1, -1, 1, 1]) * bg.freeze_margin_px
        return [r.astype(np.int64) + grow for r in self._regions_per_camera(positions)]

    def _forget_ghosts(self, frames, ghosts: list[np.ndarray]) -> None:
        """Re-learn the background model from this frame set in the regions of the ghosts the
        tracker refused (positions (3,)), enlarged by ``background.freeze_margin_px`` as a frozen
        region is, except where tracked targets' regions lie: the floor they showed is background."""
        _, h, w = self.background_update.shape
        grow = np.array([-1, -1, 1, 1]) * self.cfg.background.freeze_margin_px
        ghost_regions, targets = self._regions_per_camera(np.array(ghosts)), self._regions_per_camera()
        mask = np.zeros((len(self.cameras), h, w), np.uint8)
        for m in range(len(self.cameras)):
            mask[m][region_mask(ghost_regions[m].astype(np.int64) + grow, h, w)] = 255
            mask[m][region_mask(targets[m].astype(np.int64) + grow, h, w)] = 0
        self.processor.bgsub.reinitialise(frames, mask)

    def _update_background(self, frames, changed: list[int], events: list) -> None:
        """The background model update procedure (§4.5.4) around the tracked targets."""
        bmu = self.background_update
        new = [m for m in changed if m not in bmu.cameras_updating()]
        if not new and not bmu.active:
            return
        regions = self._regions_per_camera()
        mask, finished = bmu.step(regions)  # pixels exposed in the cameras already updating
        if new:
            self._rebuild_started[new] = self.index
            start = bmu.start(new, regions)
            mask = start if mask is None else np.maximum(mask, start)
            events.append({"type": "background_update", "frame": self.index, "state": "updating",
                           "cameras": [self.cameras[m] for m in new]})
        if mask is not None:
            self.processor.bgsub.reinitialise(frames, mask)
        if finished:
            # the appearance models of these views were taken in the old light: take them anew
            for t in self.tracker.targets.values():
                t.has_reference[finished] = False
            events.append({"type": "background_update", "frame": self.index,
                           "state": "idle" if not bmu.active else "updating",
                           "finished": [self.cameras[m] for m in finished]})

    def _target_states(self):
        targets = list(self.tracker.targets.values())
        if not targets:
            return []
        boxes = self.processor.hypotheses.projector.project(
            np.array([t.position for t in targets]), np.zeros((len(targets), 3)), 1.0 / self.fps
        ).read(self.device.queue)
        out = []
        for i, t in enumerate(targets):
            regions = {self.cameras[m]: tuple(float(v) for v in boxes["regions"][i, m])
                       for m in range(len(self.cameras))
                       if not boxes["flags"][i, m] & (REGION_BEHIND | REGION_OUTSIDE)}
            out.append(TargetState(
                t.id, tuple(float(v) for v in t.position), tuple(float(v) for v in t.velocity),
                "coasting" if t.state == "coasting" else "tracking",
                tuple(self.cameras[m] for m in np.flatnonzero(t.views)), tuple(float(w) for w in t.weights),
                tuple((float(x), float(y)) for _, x, y in t.history[-100:]), regions))
        return out

    def latest_images(self) -> dict:
        return dict(self._images)

    def get_params(self) -> dict:
        return self.params.get()

    def set_param(self, key: str, value) -> None:
        """Change one online parameter, in force from the next frame; a refused one (ConfigError)
        leaves everything as it was."""
        cfg = self.params.validated(key, value)
        if cfg.lighting.enabled != self.cfg.lighting.enabled:
            self._switch_lighting(cfg.lighting)
        self.tracker.configure(cfg)
        self.cfg = self.params.config = cfg

    def _switch_lighting(self, settings) -> None:
        """Lighting classification on or off (``lighting.enabled``). Switched on, it reads every
        view afresh (classes and settled brightness); off, every view counts as well lit again, as
        in a run without it, and light changes are no longer looked for."""
        if not settings.enabled:
            self.lighting_model = None
            self.lighting = {name: "good" for name in self.cameras}
            return
        try:
            model = configured_model(settings)
        except LightingModelError as exc:
            raise ConfigError([f"lighting.enabled: cannot switch the lighting on: {exc}"]) from None
        self._restart_lighting(settings)
        self.lighting_model = model

    def _restart_lighting(self, settings) -> None:
        """The light-change detector and the class smoothing start afresh (``[lighting]``)."""
        self.light_changes = LightChangeDetector(len(self.cameras), settings.stability_frames)
        self.light_classes = StableClasses(len(self.cameras), settings.stability_frames)

    def close(self) -> None:
        self.device.queue.finish()
