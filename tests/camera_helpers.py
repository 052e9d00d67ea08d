"""Random cameras and points for the camera and kernel tests."""

import numpy as np

from mhtrack.camera import Camera


def random_camera(rng, n_dist: int = 5, width: int = 753, height: int = 481) -> Camera:
    """A ceiling-style camera above a 6 x 6 m floor with random intrinsics and mild distortion."""
    pos = np.array([rng.uniform(0, 6), rng.uniform(0, 6), rng.uniform(2.5, 3.2)])
    target = np.array([rng.uniform(2, 4), rng.uniform(2, 4), rng.uniform(0, 1)])
    cam = Camera.look_at("rand", pos, target, (width, height), rng.uniform(60, 100))
    K = cam.K.copy()
    K[0, 0] *= rng.uniform(0.95, 1.05)
    K[1, 1] = K[0, 0] * rng.uniform(0.98, 1.02)
    K[0, 2] += rng.uniform(-10, 10)
    K[1, 2] += rng.uniform(-10, 10)
    scale = np.array([0.1, 0.02, 0.002, 0.002, 0.005, 0.05, 0.01, 0.002, 0.002, 0.001, 0.002, 0.001])
    dist = rng.uniform(-1, 1, 12) * scale
    dist[5:8] = np.abs(dist[5:8])  # keep the rational denominator away from zero
    return Camera("rand", K, dist[:n_dist], cam.R, cam.t, width, height)


def random_points(rng, n: int) -> np.ndarray:
    """(n, 3) world points in the room, some of them above or behind a ceiling camera."""
    return np.column_stack([rng.uniform(-1, 7, n), rng.uniform(-1, 7, n), rng.uniform(0, 3.5, n)])
