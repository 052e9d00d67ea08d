"""Motion models of the particle filters (thesis §3.5.5, Eq. 3.8–3.9).

A particle is a row ``(x, y, z, vx, vy, vz)``: position in metres (the footprint centre, so z stays
at the floor) and velocity in m/s. Both models move x and y only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _per_particle(sigma):
    """A scalar as it is, (n,) per-particle values as an (n, 1) column for (n, 2) noise."""
    sigma = np.asarray(sigma, dtype=np.float64)
    return sigma[:, None] if sigma.ndim else sigma


@dataclass(frozen=True)
class Brownian:
    """s_t = s_{t-1} + v_t, v_t ~ N(0, sigma^2) per frame in x and y (Eq. 3.8). Velocities are kept
    as they are (the target's estimate), for the flow reference."""

    position_noise: float  # m per frame, standard deviation

    def predict(self, states: np.ndarray, dt: float, rng: np.random.Generator, extra_sigma=0.0) -> np.ndarray:
        """(n, 6) particles one frame ahead; ``extra_sigma`` (m, a scalar or (n,) per particle)
        widens the spread."""
        out = states.copy()
        sigma = np.hypot(self.position_noise, _per_particle(extra_sigma))
        out[:, :2] += rng.normal(0.0, sigma, (len(states), 2))
        return out


@dataclass(frozen=True)
class CWNA:
    """Constant velocity with white-noise acceleration (Eq. 3.9): with a ~ N(0, q^2) per frame,
    s_t = s_{t-1} + v dt + a dt^2 / 2 and v_t = v_{t-1} + a dt."""

    acceleration_noise: float  # m/s^2, standard deviation

    def predict(self, states: np.ndarray, dt: float, rng: np.random.Generator, extra_sigma=0.0) -> np.ndarray:
        out = states.copy()
        a = rng.normal(0.0, self.acceleration_noise, (len(states), 2))
        out[:, :2] += states[:, 3:5] * dt + 0.5 * a * dt * dt
        out[:, 3:5] += a * dt
        extra = _per_particle(extra_sigma)
        if np.any(extra > 0):
            out[:, :2] += rng.normal(0.0, extra, (len(states), 2))
        return out


def make_motion_model(tracker_cfg):
    """The motion model named by ``[tracker] motion_model``."""
    if tracker_cfg.motion_model == "brownian":
        return Brownian(tracker_cfg.position_noise)
    return CWNA(tracker_cfg.acceleration_noise)


def speed_adapted_sigma(speed: float, dt: float, adapt_to_speed: float) -> float:
    """Extra position noise (m) for a target moving at ``speed`` m/s: the faster it goes, the wider
    the hypotheses spread (§3.5.5, refining the motion model)."""
    return adapt_to_speed * speed * dt
