"""Background model update in the presence of targets (thesis §4.5.4, Eq. 4.1–4.6).

On a light change in a camera, its model is re-initialised from the current frame everywhere
except under the targets' regions L(t0) (Eq. 4.2–4.3). While the targets move, the pixels they
expose, h_L(t) = L(t-1) minus L(t) (Eq. 4.4), are re-initialised too (Eq. 4.5) and join the
updated area D(t) = D(t-1) + h_L(t) (Eq. 4.6), until D covers the whole image. Meanwhile the
regions under the targets keep their old model, so they stay foreground and their H-S bins are
what the thesis calls the frame masked to the regions around the targets; detection is
suspended until every camera is done.

The regions are the targets' projected rectangles (the union mask of the occlusion test), held
here as boolean masks on the host: a few rectangles per target, only while an update runs.
"""

from __future__ import annotations

import numpy as np


def region_mask(regions: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) bool union of integer rectangles (N, 4) x0, y0, x1, y1 (exclusive ends), L(t)."""
    mask = np.zeros((height, width), bool)
    for x0, y0, x1, y1 in np.asarray(regions, int).reshape(-1, 4):
        mask[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = True
    return mask


class BackgroundUpdate:
    """The update procedure of M cameras of H x W.

    :meth:`start` begins it for some cameras; :meth:`step` returns, per frame, the (M, H, W) uint8
    re-initialisation mask (255 = re-initialise this pixel now) or None when nothing is to be done,
    and the cameras that finished this frame.
    """

    def __init__(self, n_cameras: int, height: int, width: int):
        self.shape = (n_cameras, height, width)
        self.updated: list[np.ndarray | None] = [None] * n_cameras   # D(t) per camera, None = not updating
        self.previous: list[np.ndarray | None] = [None] * n_cameras  # L(t-1)

    @property
    def active(self) -> bool:
        return any(d is not None for d in self.updated)

    def cameras_updating(self) -> list[int]:
        return [m for m, d in enumerate(self.updated) if d is not None]

    def start(self, cameras, regions_per_camera) -> np.ndarray:
        """Begin for ``cameras`` (indices); ``regions_per_camera[m]``: (N, 4) target rectangles.
        Returns the first re-initialisation mask: everything outside L(t0) (Eq. 4.2–4.3)."""
        _, h, w = self.shape
        out = np.zeros(self.shape, np.uint8)
        for m in cameras:
            L = region_mask(regions_per_camera[m], h, w)
            self.updated[m] = ~L
            self.previous[m] = L
            out[m][~L] = 255
        return out

    def step(self, regions_per_camera) -> tuple[np.ndarray | None, list[int]]:
        """The pixels the targets exposed since the last frame, and the cameras now complete."""
        _, h, w = self.shape
        out, finished, any_new = np.zeros(self.shape, np.uint8), [], False
        for m, done in enumerate(self.updated):
            if done is None:
                continue
            L = region_mask(regions_per_camera[m], h, w)
            exposed = self.previous[m] & ~L & ~done         # h_L(t), Eq. 4.4
            if exposed.any():
                out[m][exposed] = 255                        # Eq. 4.5
                done |= exposed                              # Eq. 4.6
                any_new = True
            self.previous[m] = L
            if done.all():
                self.updated[m] = self.previous[m] = None
                finished.append(m)
        return (out if any_new else None), finished

    def coverage(self) -> list[float | None]:
        """|D(t)| / |A| per camera (None where no update runs)."""
        return [None if d is None else float(d.mean()) for d in self.updated]
