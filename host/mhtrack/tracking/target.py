"""A tracked person (thesis §3.5.3: id, initial pose, shape, appearance, occlusion data, pose,
velocity)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mhtrack.tracking.filters import ParticleFilter

HISTORY_LENGTH = 250  # floor positions kept for trajectories (10 s at 25 fps)


@dataclass
class Target:
    """State of one target.

    Attributes:
        id: target id, unique among the live targets.
        filter: its particle filter (a view of its rows of the bank's particles).
        position: (3,) smoothed position, m (footprint centre on the floor).
        velocity: (3,) smoothed velocity, m/s.
        reference: (M, B) float64 normalised H-S reference histogram per camera (B = h_bins * s_bins).
        has_reference: (M,) bool, the views whose reference is built (postponed while occluded).
        visible_fraction: (M,) float, the share of its projected box not hidden by nearer targets.
        views: (M,) bool, the views its last update used.
        weights: (W_col, W_flow) in use.
        state: ``tracking`` or ``coasting`` (fewer than the needed views: prediction only).
        missing_frames: consecutive frames with too weak evidence (or no usable modality, or too few views).
        vanished_frames: consecutive updates whose evidence says the region holds nothing of it.
        no_modality: the fusion rules gave both modalities weight 0 this frame.
        found_in_contact: registered beside a tracked person, in a group in contact: its
            appearance models come from the views where it is visible, its neighbours' pixels left
            out, as it may never have a clean view.
        overlap_frames: frames closer than ``tracker.SAME_PERSON_M`` to an older target, less those
            farther (never below 0).
        history: recent (frame, x, y) rows.
    """

    id: int
    filter: ParticleFilter
    position: np.ndarray
    velocity: np.ndarray
    reference: np.ndarray
    has_reference: np.ndarray
    first_frame: int
    visible_fraction: np.ndarray = None
    views: np.ndarray = None
    weights: tuple[float, float] = (1.0, 0.0)
    state: str = "tracking"
    evidence: float = 0.0
    missing_frames: int = 0
    vanished_frames: int = 0
    no_modality: bool = False
    found_in_contact: bool = False
    overlap_frames: int = 0
    history: list = field(default_factory=list)

    def __post_init__(self):
        m = len(self.has_reference)
        if self.visible_fraction is None:
            self.visible_fraction = np.zeros(m)
        if self.views is None:
            self.views = np.zeros(m, dtype=bool)

    @property
    def speed(self) -> float:
        """Floor speed, m/s."""
        return float(np.hypot(self.velocity[0], self.velocity[1]))

    def track_speed(self, dt: float, frames: int = 10) -> float:
        """Floor speed of the estimated positions over the last ``frames`` frames, m/s (the
        velocity's speed until there is such a history)."""
        h = np.array(self.history[-frames:], dtype=float).reshape(-1, 3)
        span = (h[-1, 0] - h[0, 0]) * dt if len(h) >= 2 else 0.0
        if span <= 0:
            return self.speed
        return float(np.hypot(*(h[-1, 1:] - h[0, 1:])) / span)

    def remember(self, frame: int) -> None:
        self.history.append((frame, float(self.position[0]), float(self.position[1])))
        if len(self.history) > HISTORY_LENGTH:
            del self.history[: len(self.history) - HISTORY_LENGTH]
