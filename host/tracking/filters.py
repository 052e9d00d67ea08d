"""The SIR particle-filter bank (thesis §3.4.4, §3.5.5).

One filter per target; all share one global particle budget N_p split evenly, n_p = N_p / N
(Eq. 3.7), so a frame costs the same whatever the number of targets. The likelihood of a hypothesis
fuses the colour and flow distances of every view in which the target is visible,
d_m = W_col B_m + W_flow F_m (Eq. 3.12), as exp(-sum_m d_m^2 / lambda) (Eq. 3.13), times a
proximity penalty against other targets (Eq. 3.14–3.15). Resampling is systematic; the estimate
is the weighted mean (Eq. 3.16).
"""

from __future__ import annotations

import numpy as np


def systematic_resample(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """(n_out,) int indices drawn from normalised ``weights`` (n,) with one uniform offset."""
    w = np.asarray(weights, dtype=np.float64)
    cumulative = np.cumsum(w)
    cumulative /= cumulative[-1]
    positions = (rng.random() + np.arange(n_out)) / n_out
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), len(w) - 1)


def fused_distance(colour: np.ndarray, flow: np.ndarray, w_colour: float, w_flow: float) -> np.ndarray:
    """d = W_col B + W_flow F per hypothesis and view (Eq. 3.12); arrays (n, M)."""
    return w_colour * colour + w_flow * flow


def fused_likelihood(distance: np.ndarray, views: np.ndarray, lam: float) -> np.ndarray:
    """exp(-sum over the usable views of d_m^2 / lambda) (Eq. 3.13).

    Args:
        distance: (n, M) fused distances in [0, 1].
        views: (M,) bool, the views in which the target is visible.
        lam: lambda of the Gaussian residual.
    Returns:
        (n,) float64 likelihoods, scaled so that the best is 1 (the filter normalises anyway).
    """
    residual = np.sum(np.where(views[None, :], distance, 0.0) ** 2, axis=1) / lam
    return np.exp(-(residual - residual.min()))


def proximity_penalty(xy: np.ndarray, others_xy: np.ndarray, mode: str, distance: float, factor: float) -> np.ndarray:
    """Penalty factor per hypothesis against the other targets (Eq. 3.14–3.15).

    Args:
        xy: (n, 2) hypothesis floor positions, m.
        others_xy: (k, 2) the other targets' predicted floor positions, m.
        mode: ``none``, ``hard`` (0 within ``distance``) or ``linear`` (d_min / F within ``distance``).
    Returns:
        (n,) factors in [0, 1].
    """
    if mode == "none" or len(others_xy) == 0:
        return np.ones(len(xy))
    d_min = np.min(np.linalg.norm(xy[:, None, :] - others_xy[None, :, :], axis=2), axis=1)
    near = d_min < distance
    if mode == "hard":
        return np.where(near, 0.0, 1.0)
    return np.where(near, np.minimum(1.0, d_min / factor), 1.0)


class ParticleFilter:
    """One target's particles ``states`` (n, 6: x y z vx vy vz) and normalised ``weights`` (n,)."""

    def __init__(self, position, velocity, n: int, spread: float, rng: np.random.Generator,
                 velocity_spread: float = 0.0):
        self.states = np.zeros((n, 6))
        self.states[:, :3] = position
        self.states[:, 3:] = velocity
        self.states[:, :2] += rng.normal(0.0, spread, (n, 2))
        self.states[:, 3:5] += rng.normal(0.0, velocity_spread, (n, 2))
        self.weights = np.full(n, 1.0 / n)

    @property
    def n(self) -> int:
        return len(self.weights)

    def predict(self, model, dt: float, rng: np.random.Generator, extra_sigma: float = 0.0) -> None:
        self.states = model.predict(self.states, dt, rng, extra_sigma)

    def update(self, likelihood: np.ndarray) -> bool:
        """Weight by ``likelihood`` (n,). Returns False (and keeps uniform weights) when every
        hypothesis has zero likelihood, e.g. all penalised."""
        w = self.weights * likelihood
        total = w.sum()
        if not np.isfinite(total) or total <= 0:
            self.weights = np.full(self.n, 1.0 / self.n)
            return False
        self.weights = w / total
        return True

    def estimate(self) -> np.ndarray:
        """(6,) weighted mean state (Eq. 3.16)."""
        return self.weights @ self.states

    def effective_size(self) -> float:
        return 1.0 / float(np.sum(self.weights ** 2))

    def resample(self, n_out: int, rng: np.random.Generator) -> None:
        """Systematic resampling to ``n_out`` equally weighted particles (also changes the count
        when the bank redistributes its budget)."""
        idx = systematic_resample(self.weights, n_out, rng)
        self.states = self.states[idx]
        self.weights = np.full(n_out, 1.0 / n_out)


class FilterBank:
    """Particle filters by target id, sharing ``particle_budget`` particles evenly (Eq. 3.7)."""

    def __init__(self, particle_budget: int, rng: np.random.Generator):
        self.particle_budget = int(particle_budget)
        self.rng = rng
        self.filters: dict[int, ParticleFilter] = {}

    def per_filter(self, n_targets: int | None = None) -> int:
        """n_p = N_p / N (at least one particle each)."""
        n = len(self.filters) if n_targets is None else n_targets
        return max(1, self.particle_budget // max(1, n))

    def add(self, target_id: int, position, velocity, spread: float, velocity_spread: float = 0.0) -> ParticleFilter:
        """A new filter with particles around ``position`` (spread in m, velocity spread in m/s)."""
        n = self.per_filter(len(self.filters) + 1)
        self.filters[target_id] = ParticleFilter(position, velocity, n, spread, self.rng, velocity_spread)
        self.redistribute()
        return self.filters[target_id]

    def remove(self, target_id: int) -> None:
        self.filters.pop(target_id, None)
        self.redistribute()

    def set_budget(self, particle_budget: int) -> None:
        self.particle_budget = int(particle_budget)
        self.redistribute()

    def redistribute(self) -> None:
        n = self.per_filter()
        for f in self.filters.values():
            if f.n != n:
                f.resample(n, self.rng)

    def __len__(self) -> int:
        return len(self.filters)
