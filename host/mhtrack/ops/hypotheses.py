"""The tracker's call: colour and flow distances of every particle of every target in every camera.

``hypothesis_distances(particles, targets, cameras, frame_buffers)`` projects all particles' boxes
in one launch (``kernels/project.cl``) and evaluates their regions against the current frame's
device images (``kernels/likelihood.cl``). The settings come from the config: ``tracker.box_size``,
``tracker.pixel_stride``, ``tracker.flow_direction_bins``, ``tracker.flow_min_magnitude_px``,
``background.hs_bins`` and ``flow.image_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyopencl as cl

from mhtrack.camera import Camera
from mhtrack.config import Config
from mhtrack.ops.likelihood import HypothesisLikelihood, LikelihoodResult
from mhtrack.ops.project import BoxProjector


@dataclass
class HypothesisTarget:
    """One target's share of the particles and its models.

    n_particles: how many consecutive rows of ``particles`` are this target's;
    reference_histograms: (M, hbins * sbins) its appearance model per camera (any non-negative scale,
        all zeros where the view has none yet: distance 1 there);
    velocity: (3,) m/s, its predicted velocity, the flow reference for particles that carry none.
    """

    n_particles: int
    reference_histograms: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class FrameBuffers:
    """The current frame's device images, all cameras in one buffer each, camera-major.

    bins: (M, H, W) uint8 H-S bin index per pixel (``no_bin`` for background), from the pre-processing;
    flow: (M, H', W', 2) float32 flow field (u, v) in flow-field pixels per frame at ``flow.image_scale``,
        or None when the flow modality is off (flow distances are then 1);
    dt: seconds between this frame and the previous one (the flow's time step);
    flow_size: (W', H') of the flow field; None = the image size times ``flow.image_scale``, rounded;
    no_bin, bin_dtype: the bin image's background value and storage (uint16 beyond 255 bins).
    """

    bins: cl.Buffer
    flow: cl.Buffer | None = None
    dt: float = 0.04
    flow_size: tuple[int, int] | None = None
    no_bin: int = 255
    bin_dtype: type = np.uint8


class HypothesisKernels:
    """Projection and likelihood kernels for one camera set and config, with buffers kept between
    frames."""

    def __init__(self, device, cameras: Sequence[Camera], config: Config | None = None,
                 flow_size: tuple[int, int] | None = None, no_bin: int = 255, bin_dtype=np.uint8):
        config = config or Config()
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) != 1:
            raise ValueError(f"all cameras must have one image size, got {sorted(sizes)}")
        width, height = sizes.pop()
        tr = config.tracker
        self.projector = BoxProjector(device, cameras, tr.box_size)
        self.likelihood = HypothesisLikelihood(
            device, len(cameras), width, height, hs_bins=config.background.hs_bins,
            pixel_stride=tr.pixel_stride, flow_direction_bins=tr.flow_direction_bins,
            flow_min_magnitude_px=tr.flow_min_magnitude_px, no_bin=no_bin, bin_dtype=bin_dtype,
            flow_scale=config.flow.image_scale, flow_size=flow_size)

    def evaluate(self, particles: np.ndarray, targets: Sequence[HypothesisTarget], dt: float,
                 bins: cl.Buffer, flow: cl.Buffer | None, views: np.ndarray | None = None) -> LikelihoodResult:
        parts = np.asarray(particles, dtype=np.float64)
        if parts.ndim != 2 or parts.shape[1] not in (3, 6):
            raise ValueError(f"particles must be (P, 3) positions or (P, 6) positions and velocities, "
                             f"got shape {parts.shape}")
        counts = np.array([int(t.n_particles) for t in targets], dtype=np.int64)
        if (counts < 0).any() or counts.sum() != len(parts):
            raise ValueError(f"the targets' n_particles ({counts.sum()} in all) must add up to the "
                             f"{len(parts)} particles")
        M = self.projector.n_cameras
        if parts.shape[1] == 6:
            velocities = parts[:, 3:]
        else:
            v = np.array([np.asarray(t.velocity, dtype=np.float64).reshape(3) for t in targets]).reshape(-1, 3)
            velocities = np.repeat(v, counts, axis=0)
        refs = np.array([np.asarray(t.reference_histograms, dtype=np.float64) for t in targets])
        refs = refs.reshape(len(targets), M, -1) if len(targets) else np.zeros((0, M, self.likelihood.n_bins))
        boxes = self.projector.project(parts[:, :3], velocities, dt)
        return self.likelihood.compute(boxes, counts, bins, refs, flow, views)


_cache: dict[tuple, HypothesisKernels] = {}


def hypothesis_distances(particles: np.ndarray, targets: Sequence[HypothesisTarget],
                         cameras: Sequence[Camera], frame_buffers: FrameBuffers, *,
                         views: np.ndarray | None = None, config: Config | None = None,
                         device=None) -> tuple[np.ndarray, np.ndarray]:
    """Colour and flow distances of all particles in all cameras.

    Args:
        particles: (P, 3) positions (x, y, z) in metres (centre of the box's footprint), or (P, 6)
            positions and velocities (m/s, CWNA state: each particle's own flow reference); grouped by
            target in the order of ``targets``.
        targets: per target its particle count, reference histograms and velocity.
        cameras: the M cameras, in the order of the frame buffers.
        frame_buffers: the frame's device images.
        views: (T, M) bool, the views to evaluate, e.g. ``visible_fraction >= occlusion.visibility_threshold``
            (the others get distance 1 at no cost); None = all.
        config: the configuration (default: built-in defaults); device: default ``mhtrack.device``'s.
    Returns:
        (colour, flow): float32 (P, M) Bhattacharyya distances B (Eq. 3.10) and F (Eq. 3.11), 1 where
        a view holds no evidence (box behind the camera or outside the image, no foreground, no flow).
    """
    if device is None:
        from mhtrack.device import default_device
        device = default_device()
    config = config or Config()
    key = (id(device), tuple(c.packed().tobytes() for c in cameras), config.tracker, config.background.hs_bins,
           config.flow.image_scale, frame_buffers.flow_size, frame_buffers.no_bin,
           np.dtype(frame_buffers.bin_dtype))
    kernels = _cache.get(key)
    if kernels is None:
        kernels = _cache[key] = HypothesisKernels(device, cameras, config, frame_buffers.flow_size,
                                                  frame_buffers.no_bin, frame_buffers.bin_dtype)
    result = kernels.evaluate(particles, targets, frame_buffers.dt, frame_buffers.bins, frame_buffers.flow, views)
    return result.colour, result.flow
