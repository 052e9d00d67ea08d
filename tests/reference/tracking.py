"""Numpy references for the tracker tests: a scene of box-shaped people drawn into the bin images
and foreground masks of ceiling cameras, and an observer that measures them exactly as the
tracker's kernels are specified to (bounding rectangle of the 8 projected corners, clipped)."""

from __future__ import annotations

import cv2
import numpy as np

from mhtrack.camera import Camera
from mhtrack.ops.project import box_corners
from mhtrack.pipeline import DETECTION_STRIPS
from mhtrack.tracking.detection import silhouette_strips

NO_BIN = 255


def regions(cam: Camera, positions: np.ndarray, box):
    """(N, 4) int rectangles x0, y0, x1, y1 (exclusive ends) clipped to the image, (N,) valid,
    (N,) wholly inside the image."""
    px, front = cam.project(box_corners(positions, box))
    ok = front.all(axis=1)
    px = np.where(ok[:, None, None], px, 0)
    lo = np.floor(px.min(axis=1)).astype(int)
    hi = np.ceil(px.max(axis=1)).astype(int)
    inside = ok & (lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (hi[:, 0] <= cam.width) & (hi[:, 1] <= cam.height)
    lo = np.clip(lo, 0, [cam.width, cam.height])
    hi = np.clip(hi, 0, [cam.width, cam.height])
    valid = ok & (hi[:, 0] > lo[:, 0]) & (hi[:, 1] > lo[:, 1])
    return np.column_stack([lo, hi]), valid, inside


def hs_bin(colour_bgr, hs_bins=(10, 10)) -> int:
    hsv = cv2.cvtColor(np.uint8([[colour_bgr]]), cv2.COLOR_BGR2HSV)[0, 0].astype(int)
    return int(min(hsv[0] * hs_bins[0] // 180, hs_bins[0] - 1) * hs_bins[1] + min(hsv[1] * hs_bins[1] // 256, hs_bins[1] - 1))


class BoxScene:
    """People as boxes with a shirt (upper 55 %) and trousers colour, rendered far-to-near as
    filled convex hulls into per-camera bin images and masks, with bin noise and clutter. With
    ``head``, the box ends at the shoulders, 1.5 m, and a head box of that width and depth (m), in
    skin colour, stands on it up to the box's height."""

    SKIN = (120, 150, 200)

    def __init__(self, cameras, box=(0.2, 0.3, 1.8), hs_bins=(10, 10), seed=0, head=None):
        self.cameras, self.box, self.hs_bins, self.head = cameras, box, hs_bins, head
        self.rng = np.random.default_rng(seed)

    def _parts(self, pos, shirt, trousers):
        """(8, 3) corners and BGR colour of each part of the person at ``pos``."""
        w, d, h = self.box
        top = h if self.head is None else 1.5
        parts = []
        for z0, z1, colour, size in ((0.0, 0.45 * top, trousers, (w, d)), (0.45 * top, top, shirt, (w, d)),
                                     (top, h, self.SKIN, (self.head or 0, self.head or 0))):
            if z1 > z0 and size[0] > 0:
                corners = box_corners(np.array([pos]), (size[0], size[1], h))[0]
                corners[:, 2] = np.where(corners[:, 2] > 0, z1, z0)
                parts.append((corners, colour))
        return parts

    def render(self, people):
        """``people``: list of (position (3,), shirt BGR, trousers BGR). Returns bins (M, H, W)
        uint8 and mask (M, H, W) bool."""
        bins, masks = [], []
        for cam in self.cameras:
            img = np.full((cam.height, cam.width), NO_BIN, np.uint8)
            order = sorted(people, key=lambda p: -np.linalg.norm(p[0] - cam.centre))
            for pos, shirt, trousers in order:
                for part, colour in self._parts(pos, shirt, trousers):
                    px, front = cam.project(part)
                    if not front.all():
                        continue
                    hull = cv2.convexHull(np.round(px).astype(np.int32))
                    cv2.fillConvexPoly(img, hull, hs_bin(colour, self.hs_bins))
            fg = img != NO_BIN
            flip = fg & (self.rng.random(img.shape) < 0.05)
            img[flip] = self.rng.integers(0, self.hs_bins[0] * self.hs_bins[1], flip.sum())
            clutter = self.rng.random(img.shape) < 0.003
            img[clutter & ~fg] = self.rng.integers(0, 100, (clutter & ~fg).sum())
            bins.append(img)
            masks.append(img != NO_BIN)
        return np.array(bins), np.array(masks)


class ReferenceObserver:
    """The tracker's observer over numpy bin images and masks (colour only: flow distance 1)."""

    def __init__(self, cameras, bins, mask, box=(0.2, 0.3, 1.8), hs_bins=(10, 10), stride=1,
                 head=((0.16, 0.16, 0.12), 1.53)):
        self.cameras, self.bins, self.mask, self.box, self.stride = cameras, bins, mask, box, stride
        self.head = head  # tracker.head_box, tracker.head_bottom
        self.n_bins = hs_bins[0] * hs_bins[1]

    def _hist(self, m, r, labels=None, owner=-1, masked=None):
        """Counts over B + 1 bins: the H-S bins of the foreground pixels, then the background; with
        ``labels`` (H, W), pixels that show a target other than ``owner`` (of those ``masked[owner]``
        marks) count as background."""
        x0, y0, x1, y1 = r
        b = self.bins[m, y0:y1:self.stride, x0:x1:self.stride].ravel()
        if labels is not None:
            shown = labels[y0:y1:self.stride, x0:x1:self.stride].ravel()
            out = (shown >= 0) & (shown != owner)
            if masked is not None:
                out &= masked[owner][np.maximum(shown, 0)]
            b = np.where(out, self.n_bins, b)
        return np.bincount(np.minimum(b, self.n_bins), minlength=self.n_bins + 1).astype(np.float64)

    def histograms(self, positions, others=None):
        """Appearance models: (T, M, B + 1) foreground histograms (background bin 0), counts (T, M);
        with ``others`` (K, 3), the pixels that the raster of their boxes shows are left out."""
        out = np.zeros((len(positions), len(self.cameras), self.n_bins + 1))
        counts = np.zeros((len(positions), len(self.cameras)), int)
        for m, cam in enumerate(self.cameras):
            rects, valid, _ = regions(cam, positions, self.box)
            labels = None if others is None or not len(others) else self._labels(m, np.asarray(others))[0]
            for i in np.flatnonzero(valid):
                h = self._hist(m, rects[i], labels)
                counts[i, m] = h[:-1].sum()
                if counts[i, m]:
                    out[i, m, :-1] = h[:-1] / counts[i, m]
        return out, counts

    def distances(self, particles, owner, velocities, references, views, others=None, masked=None):
        """Bhattacharyya distance between the region's histogram over all its pixels (background
        in its own bin) and the foreground-only reference: a region that holds less of the
        person scores worse even where its colours match. With ``others`` (T, 3), the pixels that
        the raster of boxes there shows as a target s with ``masked[owner, s]`` (default: any
        other) count as background."""
        colour = np.ones((len(particles), len(self.cameras)))
        for m, cam in enumerate(self.cameras):
            rects, valid, _ = regions(cam, particles, self.box)
            labels = None if others is None else self._labels(m, others)[0]
            for i in np.flatnonzero(valid & views[owner, m]):
                h = self._hist(m, rects[i], labels, owner[i], masked)
                if h[:-1].sum() == 0:
                    continue
                bc = np.sum(np.sqrt(h / h.sum() * references[owner[i], m]))
                colour[i, m] = np.sqrt(max(0.0, 1 - bc))
        return colour, np.ones_like(colour)

    def background_match(self, positions, others=None):
        """(N, M) ones: a box scene's background carries no colour (its pixels hold no bin), so
        nothing matches the surroundings and no candidate is taken for a ghost."""
        return np.ones((len(positions), len(self.cameras)))

    def occupancy(self, positions):
        frac = np.zeros((len(positions), len(self.cameras)))
        in_view = np.zeros_like(frac, dtype=bool)
        for m, cam in enumerate(self.cameras):
            strips, in_view[:, m] = silhouette_strips(cam, positions, self.box)
            for i in range(len(positions)):
                fg = area = 0
                for x0, y0, x1, y1 in strips[i]:
                    if x1 > x0 and y1 > y0:
                        fg += self.mask[m, y0:y1, x0:x1].sum()
                        area += (x1 - x0) * (y1 - y0)
                frac[i, m] = fg / area if area else 0.0
        return frac, in_view

    def occupancy_map(self, cells, views, occupied=None, iterations=40):
        """(C,) the paper's mean field (``reference/pom.py``) over the masks in the pipeline's
        tiles, with its person box and model, from the prior (an observer sees one frame:
        ``iterations`` stand in for the pipeline's start from the last frame's map). ``cells``: a
        floor grid whose spacing is its first two x positions' difference."""
        from mhtrack.ops.pom import block_strips
        from mhtrack.pipeline import MAP_STRIPS, map_block, map_model
        from reference.pom import block_foreground, pom
        cells = np.asarray(cells, np.float64)
        xs = np.unique(cells[:, 0])
        box, params = map_model(self.box, float(xs[1] - xs[0]) if len(xs) > 1 else 0.1)
        M, H, W = self.mask.shape
        block = map_block(W)
        tiles = block_foreground(np.where(self.mask, 255, 0).astype(np.uint8), block)
        strips = block_strips(np.stack([silhouette_strips(c, cells, box, MAP_STRIPS)[0] for c in self.cameras]),
                              block, *tiles.shape[1:])
        initial = np.full(len(cells), params.prior)
        if occupied is not None:
            initial[np.asarray(occupied, bool)] = 1.0
        return pom(tiles, strips, iterations, params.prior, params.sigma, params.damping, params.noise,
                   initial=initial, views=np.asarray(views, bool), fixed=occupied)

    def head_boxes(self, positions):
        """(N, M, 4) bounding rectangles of the head boxes above ``positions``, (N, M) wholly in view."""
        cfg_box, bottom = self.head
        lifted = np.asarray(positions, np.float64) + [0.0, 0.0, bottom]
        rects = np.zeros((len(lifted), len(self.cameras), 4), int)
        in_view = np.zeros((len(lifted), len(self.cameras)), bool)
        for m, cam in enumerate(self.cameras):
            r, valid, in_view[:, m] = regions(cam, lifted, cfg_box)
            rects[valid, m] = r[valid]
        return rects, in_view

    def head_claimed(self, positions, others):
        """(N, M) share of each head box's rectangle that the silhouette strips of the boxes at
        ``others`` cover, painted into a whole image, and (N, M) the foreground fraction of the
        rest of it."""
        rects, _ = self.head_boxes(positions)
        claimed, free_fill = np.zeros(rects.shape[:2]), np.zeros(rects.shape[:2])
        for m, cam in enumerate(self.cameras):
            painted = np.zeros((cam.height, cam.width), bool)
            strips, _ = silhouette_strips(cam, np.asarray(others, np.float64).reshape(-1, 3), self.box,
                                          DETECTION_STRIPS)
            for x0, y0, x1, y1 in strips.reshape(-1, 4):
                painted[y0:y1, x0:x1] = True
            for i in range(len(rects)):
                x0, y0, x1, y1 = rects[i, m]
                if x1 > x0 and y1 > y0:
                    covered = painted[y0:y1, x0:x1]
                    claimed[i, m] = np.mean(covered)
                    if not covered.all():
                        free_fill[i, m] = np.mean(self.mask[m, y0:y1, x0:x1][~covered] > 0)
        return claimed, free_fill

    def head_fill(self, positions):
        """(N, M) foreground fraction of each head box's rectangle, (N, M) wholly in view."""
        rects, in_view = self.head_boxes(positions)
        fill = np.zeros(in_view.shape)
        for m in range(len(self.cameras)):
            # a summed-area table: the tracker asks for the whole floor grid's head boxes
            sat = np.zeros((self.mask.shape[1] + 1, self.mask.shape[2] + 1))
            sat[1:, 1:] = np.cumsum(np.cumsum(self.mask[m] > 0, axis=0), axis=1)
            x0, y0, x1, y1 = rects[:, m].T
            area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
            fg = sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]
            fill[:, m] = np.where(area > 0, fg / np.maximum(area, 1), 0.0)
        return fill, in_view

    def _labels(self, m, positions):
        """Per-pixel index of the nearest target whose region covers the pixel (-1 for none) in
        camera m, the rectangles painted far-to-near; and the rectangles and their validity."""
        cam = self.cameras[m]
        rects, valid, _ = regions(cam, positions, self.box)
        labels = np.full((cam.height, cam.width), -1, int)
        order = np.argsort(-np.linalg.norm(positions - cam.centre, axis=1))
        for i in order:
            if valid[i]:
                x0, y0, x1, y1 = rects[i]
                labels[y0:y1, x0:x1] = i
        return labels, rects, valid

    def claimed_fraction(self, particles, owner, positions, pairs=None, nearer_only=False):
        out = np.zeros((len(particles), len(self.cameras)))
        for m, cam in enumerate(self.cameras):
            labels, _, _ = self._labels(m, positions)
            rects, valid, _ = regions(cam, particles, self.box)
            target_depth = np.linalg.norm(positions - cam.centre, axis=1)
            for i in np.flatnonzero(valid):
                x0, y0, x1, y1 = rects[i]
                cell = labels[y0:y1, x0:x1]
                claimed = (cell >= 0) & (cell != owner[i])
                if nearer_only:
                    depth = np.linalg.norm(particles[i] - cam.centre)
                    claimed &= np.where(cell >= 0, target_depth[np.maximum(cell, 0)], np.inf) < depth
                if pairs is not None:
                    claimed &= pairs[owner[i]][np.maximum(cell, 0)]
                out[i, m] = np.mean(claimed)
        return out

    def visible_fraction(self, positions):
        vis = np.zeros((len(positions), len(self.cameras)))
        for m, cam in enumerate(self.cameras):
            labels, rects, valid = self._labels(m, positions)
            for i in np.flatnonzero(valid):
                x0, y0, x1, y1 = rects[i]
                vis[i, m] = np.mean(labels[y0:y1, x0:x1] == i)
        return vis

    def visible_beside(self, positions, others):
        others = np.asarray(others, float).reshape(-1, 3)
        return np.array([self.visible_fraction(np.vstack([others, p[None]]))[-1] for p in np.asarray(positions, float)])
