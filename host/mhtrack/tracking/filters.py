"""The SIR particle-filter bank (thesis §3.4.4, §3.5.5).

One filter per target; all share one global particle budget N_p split evenly, n_p = N_p / N
(Eq. 3.7), so a frame costs the same whatever the number of targets. The bank keeps every filter's
particles in one array, filter after filter, so that prediction, likelihood, penalty, update,
estimate and resampling are each one pass over the N_p particles, not N passes over n_p.

The likelihood of a hypothesis fuses the colour and flow distances of every view in which its
target is visible, d_m = W_col B_m + W_flow F_m (Eq. 3.12), as exp(-sum_m d_m^2 / lambda) (Eq.
3.13), times a proximity penalty against the other targets (Eq. 3.14–3.15). Resampling is
systematic, per filter; the estimate is the weighted mean (Eq. 3.16).
"""

from __future__ import annotations

import numpy as np


def hold_speed(velocities: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Velocities (n, 3), m/s, with their floor speed set to ``speed`` (n,) and their heading and
    vertical part kept; a velocity with no floor heading is left as it is."""
    floor = np.hypot(velocities[:, 0], velocities[:, 1])
    scale = np.where(floor > 0, speed / np.where(floor > 0, floor, 1.0), 1.0)
    out = velocities.copy()
    out[:, :2] *= scale[:, None]
    return out


def systematic_resample(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """(n_out,) int indices drawn from normalised ``weights`` (n,) with one uniform offset."""
    return _systematic(weights, n_out, rng.random())


def _systematic(weights: np.ndarray, n_out: int, offset: float) -> np.ndarray:
    w = np.asarray(weights, dtype=np.float64)
    cumulative = np.cumsum(w)
    cumulative /= cumulative[-1]
    positions = (offset + np.arange(n_out)) / n_out
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), len(w) - 1)


class Segments:
    """Consecutive runs of rows, one per filter: ``counts`` (N,) rows each, all non-empty."""

    def __init__(self, counts):
        self.counts = np.asarray(counts, dtype=np.int64).reshape(-1)
        if (self.counts < 1).any():
            raise ValueError(f"every segment needs at least one row, got counts {self.counts.tolist()}")
        self.starts = np.cumsum(self.counts) - self.counts
        self.owner = np.repeat(np.arange(len(self.counts)), self.counts)  # (P,) segment of each row

    def __len__(self) -> int:
        return len(self.counts)

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    def sum(self, values: np.ndarray) -> np.ndarray:
        """(N, ...) sums of ``values`` (P, ...) over each segment."""
        return np.add.reduceat(values, self.starts, axis=0) if len(self) else values[:0]

    def min(self, values: np.ndarray) -> np.ndarray:
        return np.minimum.reduceat(values, self.starts, axis=0) if len(self) else values[:0]


def segmented_systematic_resample(weights: np.ndarray, segments: Segments, n_out, offsets) -> np.ndarray:
    """Systematic resampling of every segment at once: segment k's ``n_out[k]`` draws come from its
    own ``weights`` with its own uniform ``offsets[k]``, exactly as :func:`systematic_resample` on
    that segment alone (up to rounding at 2^-53 times the number of segments).

    Returns:
        (sum(n_out),) int indices into ``weights``, segment after segment.
    """
    w = np.asarray(weights, dtype=np.float64)
    n_out = np.broadcast_to(np.asarray(n_out, dtype=np.int64), segments.counts.shape)
    ends = segments.starts + segments.counts
    cumulative = np.cumsum(w)
    base = np.where(segments.starts > 0, cumulative[segments.starts - 1], 0.0)
    local = cumulative - base[segments.owner]
    local /= local[ends - 1][segments.owner]  # each segment's cumulative ends at 1 exactly
    out_owner = np.repeat(np.arange(len(segments)), n_out)
    k = np.arange(len(out_owner)) - np.repeat(np.cumsum(n_out) - n_out, n_out)
    positions = (np.asarray(offsets, dtype=np.float64)[out_owner] + k) / n_out[out_owner]
    # segment k's values are shifted to [k, k + 1], so that one sorted search serves them all
    idx = np.searchsorted(segments.owner + local, out_owner + positions, side="right")
    return np.clip(idx, segments.starts[out_owner], ends[out_owner] - 1)


def fused_distance(colour: np.ndarray, flow: np.ndarray, w_colour, w_flow) -> np.ndarray:
    """d = W_col B + W_flow F per hypothesis and view (Eq. 3.12); arrays (n, M), the weights
    scalars or (n, 1) per hypothesis."""
    return w_colour * colour + w_flow * flow


def fused_likelihood(distance: np.ndarray, views: np.ndarray, lam: float, segments: Segments | None = None
                     ) -> np.ndarray:
    """exp(-sum over the usable views of d_m^2 / lambda) (Eq. 3.13).

    Args:
        distance: (n, M) fused distances in [0, 1].
        views: (M,) bool, the views in which the target is visible, or (n, M) per hypothesis.
        lam: lambda of the Gaussian residual.
        segments: the hypotheses' filters, if they are of several.
    Returns:
        (n,) float64 likelihoods, scaled so that the best of each filter is 1 (the filter
        normalises anyway).
    """
    views = np.broadcast_to(views, distance.shape)
    residual = np.sum(np.where(views, distance, 0.0) ** 2, axis=1) / lam
    best = residual.min() if segments is None else segments.min(residual)[segments.owner]
    return np.exp(-(residual - best))


def _penalty(d_min: np.ndarray, mode: str, distance: float, factor: float) -> np.ndarray:
    """H_pf of Eq. 3.14 from the hypotheses' distances to the nearest other target."""
    near = d_min < distance
    if mode == "hard":
        return np.where(near, 0.0, 1.0)
    return np.where(near, np.minimum(1.0, d_min / factor), 1.0)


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
    return _penalty(d_min, mode, distance, factor)


def distances_to_targets(targets_xy: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, n) floor distances, m, from each of N targets (N, 2) to each of n points (n, 2): the
    square root of the summed squares (``np.hypot`` is several times slower), targets first so
    that the nearest target is a reduction over rows."""
    dx = np.subtract.outer(targets_xy[:, 0], xy[:, 0])
    dy = np.subtract.outer(targets_xy[:, 1], xy[:, 1])
    return np.sqrt(dx * dx + dy * dy)


def proximity_penalties(xy: np.ndarray, owner: np.ndarray, targets_xy: np.ndarray, mode: str, distance: float,
                        factor: float) -> np.ndarray:
    """:func:`proximity_penalty` of the hypotheses of every filter at once: hypothesis i of target
    ``owner[i]`` against every target but its own.

    Args:
        xy: (P, 2) hypothesis floor positions, m; owner: (P,) their targets' rows in ``targets_xy``.
        targets_xy: (N, 2) every target's predicted floor position, m.
    Returns:
        (P,) factors in [0, 1].
    """
    if mode == "none" or len(targets_xy) < 2:
        return np.ones(len(xy))
    d = distances_to_targets(targets_xy, xy)
    d[owner, np.arange(len(xy))] = np.inf
    return _penalty(d.min(axis=0), mode, distance, factor)


def lookalike_penalties(xy: np.ndarray, owner: np.ndarray, targets_xy: np.ndarray, alike: np.ndarray,
                        distance: float) -> np.ndarray:
    """An extra linear penalty d / D between targets that look alike (not in the thesis): for two
    twins nothing in the images holds each filter on its own person, so a hypothesis within
    ``distance`` D of another target that looks like its own is weighted by its distance d to the
    nearest such target over D.

    Args:
        xy: (P, 2) hypothesis floor positions, m; owner: (P,) their targets' rows.
        targets_xy: (N, 2) every target's predicted floor position, m.
        alike: (N, N) bool, the pairs that look alike (the diagonal is ignored).
    Returns:
        (P,) factors in [0, 1]; 1 where no look-alike is within D (or D is 0).
    """
    alike = np.asarray(alike, bool) & ~np.eye(len(targets_xy), dtype=bool)
    if distance <= 0 or not alike.any():
        return np.ones(len(xy))
    d_min = np.where(alike[owner].T, distances_to_targets(targets_xy, xy), np.inf).min(axis=0)
    return np.where(d_min < distance, d_min / distance, 1.0)


class ParticleFilter:
    """One target's particles ``states`` (n, 6: x y z vx vy vz) and normalised ``weights`` (n,).

    In a :class:`FilterBank` both are views of the bank's arrays: change them in place (the
    methods here do), the bank re-points them whenever it reallocates."""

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
        self.states[:] = model.predict(self.states, dt, rng, extra_sigma)

    def update(self, likelihood: np.ndarray) -> bool:
        """Weight by ``likelihood`` (n,). Returns False (and keeps uniform weights) when every
        hypothesis has zero likelihood, e.g. all penalised."""
        w = self.weights * likelihood
        total = w.sum()
        if not np.isfinite(total) or total <= 0:
            self.weights[:] = 1.0 / self.n
            return False
        self.weights[:] = w / total
        return True

    def estimate(self) -> np.ndarray:
        """(6,) weighted mean state (Eq. 3.16)."""
        return self.weights @ self.states

    def effective_size(self) -> float:
        return 1.0 / float(np.sum(self.weights ** 2))

    def resample(self, rng: np.random.Generator) -> None:
        """Systematic resampling to as many equally weighted particles, in place (the bank
        resamples its filters itself, and changes their counts there)."""
        self.states[:] = self.states[systematic_resample(self.weights, self.n, rng)]
        self.weights[:] = 1.0 / self.n


class FilterBank:
    """Particle filters by target id, sharing ``particle_budget`` particles evenly (Eq. 3.7).

    Filter k of ``ids`` holds rows ``segments.starts[k]`` to ``+ segments.counts[k]`` of ``states``
    (P, 6) and ``weights`` (P,) (normalised per filter); ``filters[id]`` is a view of its rows.
    The per-frame methods take and return arrays in the order of ``ids``."""

    def __init__(self, particle_budget: int, rng: np.random.Generator):
        self.particle_budget = int(particle_budget)
        self.rng = rng
        self.ids: list[int] = []
        self.states = np.zeros((0, 6))
        self.weights = np.zeros(0)
        self.segments = Segments([])
        self.filters: dict[int, ParticleFilter] = {}

    def per_filter(self, n_targets: int | None = None) -> int:
        """n_p = N_p / N (at least one particle each)."""
        n = len(self.filters) if n_targets is None else n_targets
        return max(1, self.particle_budget // max(1, n))

    # -- the frame: one pass over all particles ----------------------------------------------------

    def predict(self, model, dt: float, rng: np.random.Generator, extra_sigma) -> None:
        """Every particle one frame ahead; ``extra_sigma`` (N,) m widens each filter's spread."""
        extra = np.asarray(extra_sigma, dtype=np.float64)[self.segments.owner]
        self.states[:] = model.predict(self.states, dt, rng, extra)

    def update(self, likelihood: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Weight the particles of the ``active`` (N,) filters by ``likelihood`` (P,); the others
        keep their weights. A filter whose every hypothesis has zero likelihood (e.g. all
        penalised) gets uniform weights. Returns (N,) bool, the filters that were weighted."""
        seg = self.segments
        w = self.weights * likelihood
        total = seg.sum(w)
        ok = np.isfinite(total) & (total > 0) & active
        uniform = 1.0 / seg.counts
        weighted = np.where(ok, total, 1.0)[seg.owner]
        new = np.where(ok[seg.owner], w / weighted, uniform[seg.owner])
        self.weights[:] = np.where(active[seg.owner], new, self.weights)
        return ok

    def estimate(self) -> np.ndarray:
        """(N, 6) weighted mean state of every filter (Eq. 3.16)."""
        return self.segments.sum(self.weights[:, None] * self.states)

    def mean(self, values: np.ndarray) -> np.ndarray:
        """(N,) weighted mean of per-particle ``values`` (P,) in each filter."""
        return self.segments.sum(self.weights * values)

    def resample(self, which: np.ndarray, n_out=None) -> None:
        """Systematic resampling of the filters ``which`` (N,) bool to ``n_out`` (N,) equally
        weighted particles each (default: as many as they hold); the others are kept as they are."""
        seg = self.segments
        n_out = seg.counts if n_out is None else np.broadcast_to(np.asarray(n_out, dtype=np.int64), seg.counts.shape)
        n_out = np.where(which, n_out, seg.counts)
        offsets = self.rng.random(len(seg))
        idx = segmented_systematic_resample(self.weights, seg, n_out, offsets)
        out = Segments(n_out)
        kept = ~which[out.owner]
        idx[kept] = (seg.starts[out.owner] + np.arange(out.total) - out.starts[out.owner])[kept]
        self.states = self.states[idx]
        self.weights = np.where(kept, self.weights[idx], 1.0 / n_out[out.owner])
        self._bind(out)

    # -- lifecycle ---------------------------------------------------------------------------------

    def add(self, target_id: int, position, velocity, spread: float, velocity_spread: float = 0.0) -> ParticleFilter:
        """A new filter with particles around ``position`` (spread in m, velocity spread in m/s)."""
        n = self.per_filter(len(self.filters) + 1)
        f = ParticleFilter(position, velocity, n, spread, self.rng, velocity_spread)
        self.ids.append(target_id)
        self.filters[target_id] = f
        self.states = np.concatenate([self.states, f.states])
        self.weights = np.concatenate([self.weights, f.weights])
        self._bind(Segments(np.append(self.segments.counts, n)))
        self.redistribute()
        return f

    def remove(self, target_id: int) -> None:
        if target_id not in self.filters:
            return
        k = self.ids.index(target_id)
        keep = self.segments.owner != k
        self.ids.pop(k)
        del self.filters[target_id]
        self.states, self.weights = self.states[keep], self.weights[keep]
        self._bind(Segments(np.delete(self.segments.counts, k)))
        self.redistribute()

    def set_budget(self, particle_budget: int) -> None:
        self.particle_budget = int(particle_budget)
        self.redistribute()

    def redistribute(self) -> None:
        """Resample the filters that do not hold n_p particles to n_p."""
        n = self.per_filter()
        which = self.segments.counts != n
        if which.any():
            self.resample(which, n)

    def _bind(self, segments: Segments) -> None:
        self.segments = segments
        for target_id, start, count in zip(self.ids, segments.starts, segments.counts):
            f = self.filters[target_id]
            f.states, f.weights = self.states[start:start + count], self.weights[start:start + count]

    def __len__(self) -> int:
        return len(self.filters)
