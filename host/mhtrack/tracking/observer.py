"""The tracker's view of one frame set: the :class:`Observer` protocol.

The tracker sees the images only through an observer of the current frame set, which the
pipeline builds from the kernels' device buffers (:class:`mhtrack.pipeline.DeviceObserver`) and
the tests from numpy references (``tests/reference/tracking.py``). Shapes: T targets, N or C
positions, P particles, M cameras, B histogram bins; positions are floor points (x, y, z) in
metres; distances are Bhattacharyya distances in [0, 1].
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Observer(Protocol):
    """What the tracker asks about a frame set."""

    def visible_fraction(self, positions: np.ndarray) -> np.ndarray:
        """(T, M) visible fraction of the boxes at ``positions`` (T, 3) in their occlusion test."""

    def visible_beside(self, positions: np.ndarray, others: np.ndarray) -> np.ndarray:
        """(N, M) visible fraction each box at ``positions`` (N, 3) would have in the occlusion
        test of ``others`` (K, 3) and itself."""

    def distances(self, particles: np.ndarray, owner: np.ndarray, velocities: np.ndarray,
                  references: np.ndarray, views: np.ndarray, others=None, masked=None):
        """(colour (P, M), flow (P, M)) distances of the hypotheses ``particles`` (P, 3) of the
        targets ``owner`` (P,) int, against their ``references`` (T, M, B) in their ``views``
        (T, M) bool; ``velocities`` (P, 3) are the motion each hypothesis expects in the flow
        (:func:`mhtrack.tracking.tracker.expected_motion`); with ``others`` (T, 3), the raster
        cells of a target s are left out of target t's colour histograms where ``masked`` (T, T)
        marks (t, s) (default: every other target)."""

    def claimed_fraction(self, particles: np.ndarray, owner: np.ndarray, positions: np.ndarray,
                         pairs=None, nearer_only: bool = False) -> np.ndarray:
        """(P, M) share of each particle's region that the occlusion raster of the targets at
        ``positions`` (T, 3) shows as another target than its owner: only those ``pairs`` (T, T)
        marks, only those nearer to the camera than the particle if ``nearer_only``
        (:mod:`mhtrack.tracking.claimed`)."""

    def occupancy(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fraction (C, M), in_view (C, M) bool): foreground fraction of the silhouettes of the
        boxes at ``positions`` (C, 3), and the views that see each whole."""

    def occupancy_map(self, cells: np.ndarray, views: np.ndarray, occupied: np.ndarray | None = None) -> np.ndarray:
        """(C,) probability that a person stands on each floor cell (C, 3), from the probabilistic
        occupancy map of the foreground of ``views`` (M,) bool (``detector.occupancy_map``), the
        cells ``occupied`` (C,) bool held at 1 (tracked people)."""

    def head_fill(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fraction (C, M), in_view (C, M) bool) of the head box (``tracker.head_box`` from
        ``tracker.head_bottom`` up) above each position."""

    def head_claimed(self, positions: np.ndarray, others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(claimed (C, M), free_fill (C, M)): share of each head box that the silhouettes of the
        boxes at ``others`` (K, 3) cover, and the foreground fraction of what they leave (0 if
        nothing)."""

    def histograms(self, positions: np.ndarray, others=None) -> tuple[np.ndarray, np.ndarray]:
        """(hist (T, M, B) normalised, pixel counts (T, M)) of the foreground in the boxes at
        ``positions`` (T, 3), for appearance models; with ``others`` (K, 3), the pixels their
        occlusion raster shows as one of them left out."""

    def background_match(self, positions: np.ndarray, others=None) -> np.ndarray:
        """(N, M) distance between the colours of the foreground of each box's region and those of
        the background around it, 1 where either is missing or the foreground moves, the regions
        of the boxes at ``others`` (K, 3) left out (:mod:`mhtrack.tracking.ghosts`)."""
