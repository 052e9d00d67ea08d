"""Optical flow files and pictures: the Middlebury ``.flo`` format and its colour coding.

``.flo`` (Baker et al., IJCV 2011): float32 magic 202021.25, int32 width, int32 height, then
width*height (u, v) float32 pairs, row-major, little-endian. Components above 1e9 mark unknown flow.
The picture uses the Middlebury colour wheel (hue = direction, saturation = magnitude relative to
the largest known vector, or to ``max_magnitude``); unknown flow is black.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FLO_MAGIC = np.float32(202021.25)
UNKNOWN_FLOW_THRESHOLD = 1e9


class FlowFileError(ValueError):
    """A ``.flo`` file that cannot be read or written; the message names the file."""


def read_flo(path) -> np.ndarray:
    """The flow of a ``.flo`` file as (H, W, 2) float32 (unknown flow stays > 1e9)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FlowFileError(f"{path}: cannot read ({exc.strerror})") from None
    if len(raw) < 12:
        raise FlowFileError(f"{path}: not a .flo file (only {len(raw)} bytes)")
    magic = np.frombuffer(raw, "<f4", 1)[0]
    if magic != FLO_MAGIC:
        raise FlowFileError(f"{path}: not a .flo file (magic {magic!r}, expected 202021.25)")
    width, height = (int(v) for v in np.frombuffer(raw, "<i4", 2, 4))
    if not (0 < width < 1 << 16 and 0 < height < 1 << 16):
        raise FlowFileError(f"{path}: implausible size {width} x {height}")
    expected = 12 + width * height * 8
    if len(raw) != expected:
        raise FlowFileError(f"{path}: {len(raw)} bytes, expected {expected} for {width} x {height}")
    return np.frombuffer(raw, "<f4", width * height * 2, 12).reshape(height, width, 2).astype(np.float32)


def write_flo(path, flow: np.ndarray) -> None:
    """Write (H, W, 2) flow (pixels) as a ``.flo`` file."""
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2 or flow.shape[0] < 1 or flow.shape[1] < 1:
        raise FlowFileError(f"{path}: flow must be (H, W, 2), got {flow.shape}")
    h, w = flow.shape[:2]
    try:
        with open(path, "wb") as fh:
            fh.write(FLO_MAGIC.astype("<f4").tobytes())
            fh.write(np.array([w, h], "<i4").tobytes())
            fh.write(np.ascontiguousarray(flow, "<f4").tobytes())
    except OSError as exc:
        raise FlowFileError(f"{path}: cannot write ({exc.strerror})") from None


def known_mask(flow: np.ndarray) -> np.ndarray:
    """True where the flow is known (finite, both components at most 1e9 in magnitude)."""
    with np.errstate(invalid="ignore"):
        return np.all(np.isfinite(flow) & (np.abs(flow) <= UNKNOWN_FLOW_THRESHOLD), axis=-1)


def endpoint_error(flow: np.ndarray, truth: np.ndarray) -> float:
    """Mean end-point error (px) over the pixels where ``truth`` is known."""
    mask = known_mask(truth)
    if not mask.any():
        raise ValueError("the ground truth has no known flow")
    d = flow[mask].astype(np.float64) - truth[mask]
    return float(np.mean(np.hypot(d[:, 0], d[:, 1])))


def _colour_wheel() -> np.ndarray:
    """The Middlebury colour wheel: 55 RGB colours (red, yellow, green, cyan, blue, magenta)."""
    segments = [(15, (255, 0, 0), (255, 255, 0)), (6, (255, 255, 0), (0, 255, 0)),
                (4, (0, 255, 0), (0, 255, 255)), (11, (0, 255, 255), (0, 0, 255)),
                (13, (0, 0, 255), (255, 0, 255)), (6, (255, 0, 255), (255, 0, 0))]
    rows = []
    for n, a, b in segments:
        t = np.arange(n)[:, None] / n
        rows.append(np.asarray(a) * (1 - t) + np.asarray(b) * t)
    return np.concatenate(rows)


def flow_to_colour(flow: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB picture of (H, W, 2) flow in the Middlebury colour coding."""
    flow = np.asarray(flow, np.float32)
    mask = known_mask(flow)
    u = np.where(mask, flow[..., 0], 0.0)
    v = np.where(mask, flow[..., 1], 0.0)
    mag = np.hypot(u, v)
    top = max_magnitude if max_magnitude else (float(mag.max()) if mag.size else 0.0)
    if top <= 0:
        top = 1.0
    r = np.minimum(mag / top, 1.0)
    wheel = _colour_wheel()
    ncols = len(wheel)
    angle = np.arctan2(-v, -u) / np.pi  # -1..1, as in the Middlebury code
    fk = (angle + 1) / 2 * (ncols - 1)
    k0 = np.floor(fk).astype(int) % ncols
    k1 = (k0 + 1) % ncols
    f = (fk - np.floor(fk))[..., None]
    col = ((1 - f) * wheel[k0] + f * wheel[k1]) / 255.0
    col = 1 - r[..., None] * (1 - col)  # small vectors fade to white
    col[~mask] = 0
    return np.clip(np.floor(255 * col + 0.5), 0, 255).astype(np.uint8)
