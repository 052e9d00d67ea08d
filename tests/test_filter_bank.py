"""The vectorised filter bank against straightforward per-filter numpy references on random inputs."""

import numpy as np
import pytest

from mhtrack.config import Config, from_dict
from mhtrack.robustness.fusion import _heading_difference_deg, flow_usabilities
from mhtrack.tracking.filters import (FilterBank, ParticleFilter, Segments, fused_likelihood, proximity_penalties,
                                      proximity_penalty, segmented_systematic_resample, systematic_resample)
from mhtrack.tracking.motion import CWNA, Brownian


class _Offset:
    """Gives the reference resampling the offset the bank drew (it draws one from its generator)."""

    def __init__(self, offset):
        self.offset = float(offset)

    def random(self):
        return self.offset


def _random_segments(rng, n):
    counts = rng.integers(1, 60, n)
    counts[0] = 1  # a filter of one particle
    return Segments(counts)


def test_segmented_systematic_resampling_equals_each_segment_alone(rng):
    seg = _random_segments(rng, 7)
    w = rng.random(seg.total) ** 3
    w[seg.starts[2]:seg.starts[2] + seg.counts[2]] = 0.0
    w[seg.starts[2]] = 1.0  # all the weight of one filter on its first particle
    w /= seg.sum(w)[seg.owner]
    n_out = rng.integers(1, 80, len(seg))
    offsets = rng.random(len(seg))
    offsets[3] = 0.0
    idx = segmented_systematic_resample(w, seg, n_out, offsets)
    expected = []
    for k, (start, count) in enumerate(zip(seg.starts, seg.counts)):
        expected.append(start + systematic_resample(w[start:start + count], int(n_out[k]), _Offset(offsets[k])))
    np.testing.assert_array_equal(idx, np.concatenate(expected))


def test_segmented_likelihood_equals_each_filter_alone(rng):
    seg = _random_segments(rng, 5)
    d = rng.random((seg.total, 4))
    views = rng.random((len(seg), 4)) < 0.7
    lik = fused_likelihood(d, views[seg.owner], 0.05, seg)
    for k, (start, count) in enumerate(zip(seg.starts, seg.counts)):
        part = slice(start, start + count)
        np.testing.assert_allclose(lik[part], fused_likelihood(d[part], views[k], 0.05), rtol=1e-12)


@pytest.mark.parametrize("mode", ["hard", "linear", "none"])
def test_penalties_of_the_bank_equal_the_per_target_loop(rng, mode):
    for n_targets in (1, 2, 6):
        seg = _random_segments(rng, n_targets)
        targets = rng.uniform(0, 0.6, (n_targets, 2))
        # hypotheses around their own target, so that some fall near another one
        xy = targets[seg.owner] + rng.normal(0, 0.4, (seg.total, 2))
        got = proximity_penalties(xy, seg.owner, targets, mode, 0.35, 0.3)
        for k, (start, count) in enumerate(zip(seg.starts, seg.counts)):
            others = np.delete(targets, k, axis=0)
            np.testing.assert_allclose(got[start:start + count],
                                       proximity_penalty(xy[start:start + count], others, mode, 0.35, 0.3),
                                       rtol=1e-12)
        if mode != "none" and n_targets > 1:
            assert got.min() < 1  # the inputs do exercise the penalty


def _bank_with_filters(rng, budget=301, n=3):
    bank = FilterBank(budget, np.random.default_rng(7))
    for k in range(n):
        bank.add(10 + k, np.array([k, 1.0, 0.0]), np.array([0.5, 0.0, 0.0]), 0.2, velocity_spread=0.3)
    bank.weights[:] = rng.random(len(bank.weights))
    bank.weights /= bank.segments.sum(bank.weights)[bank.segments.owner]
    return bank


def _copies(bank):
    """Standalone filters with the same particles and weights as the bank's."""
    out = []
    for f in bank.filters.values():
        c = ParticleFilter(np.zeros(3), np.zeros(3), f.n, 0.0, np.random.default_rng(0))
        c.states[:], c.weights[:] = f.states, f.weights
        out.append(c)
    return out


def test_bank_update_estimate_and_mean_equal_each_filter_alone(rng):
    bank = _bank_with_filters(rng)
    assert bank.ids == [10, 11, 12] and bank.segments.counts.tolist() == [100, 100, 100]
    alone = _copies(bank)
    lik = rng.random(len(bank.weights))
    lik[bank.segments.owner == 1] = 0.0  # all of one filter penalised away
    active = np.array([True, True, False])
    ok = bank.update(lik, active)
    assert ok.tolist() == [True, False, False]
    for k, f in enumerate(alone):
        part = bank.segments.owner == k
        if active[k]:
            assert f.update(lik[part]) == ok[k]
        np.testing.assert_allclose(bank.weights[part], f.weights, rtol=1e-12)
        np.testing.assert_allclose(bank.estimate()[k], f.estimate(), rtol=1e-12, atol=1e-15)
        values = rng.random(f.n)
        full = np.zeros(len(bank.weights))
        full[part] = values
        np.testing.assert_allclose(bank.mean(full)[k], f.weights @ values, rtol=1e-12)
        # the bank's filters are views of its arrays
        assert np.shares_memory(bank.filters[bank.ids[k]].states, bank.states)


def test_bank_resampling_equals_each_filter_alone(rng):
    bank = _bank_with_filters(rng)
    alone = _copies(bank)
    which = np.array([True, False, True])
    offsets = np.random.default_rng(3).random(3)
    bank.rng = np.random.default_rng(3)
    bank.resample(which)
    for k, f in enumerate(alone):
        got = bank.filters[bank.ids[k]]
        if which[k]:
            f.resample(_Offset(offsets[k]))
        np.testing.assert_array_equal(got.states, f.states)
        np.testing.assert_array_equal(got.weights, f.weights)
        assert np.shares_memory(got.states, bank.states) and np.shares_memory(got.weights, bank.weights)


def test_bank_budget_is_split_evenly_and_filters_stay_views(rng):
    bank = _bank_with_filters(rng, budget=1000, n=3)
    kept = bank.filters[10].states.copy(), bank.filters[10].weights.copy()
    bank.remove(11)
    assert bank.ids == [10, 12] and bank.segments.counts.tolist() == [500, 500]
    bank.set_budget(200)
    assert [f.n for f in bank.filters.values()] == [100, 100]
    np.testing.assert_allclose(bank.weights, 1 / 100)
    # resampled filters draw only particles they held
    assert np.isin(bank.filters[10].states[:, 0], kept[0][:, 0]).all()
    bank.filters[12].states[:, 3:] = 7.0  # written in place through the view
    assert np.all(bank.states[bank.segments.owner == 1, 3:] == 7.0)
    bank.remove(10)
    bank.remove(12)
    assert len(bank) == 0 and bank.states.shape == (0, 6) and bank.estimate().shape == (0, 6)


@pytest.mark.parametrize("model", [Brownian(0.03), CWNA(3.0)])
def test_bank_prediction_spreads_each_filter_by_its_own_sigma(model):
    rng = np.random.default_rng(11)
    bank = FilterBank(200000, rng)
    for k in range(2):
        bank.add(k + 1, np.zeros(3), np.array([1.0, -0.5, 0.0]), 0.0)
    before = bank.states.copy()
    extra = np.array([0.0, 0.04])
    dt = 0.04
    bank.predict(model, dt, rng, extra)
    step = bank.states[:, :2] - before[:, :2] - before[:, 3:5] * (dt if isinstance(model, CWNA) else 0.0)
    for k in range(2):
        part = bank.segments.owner == k
        base = model.position_noise if isinstance(model, Brownian) else 0.5 * model.acceleration_noise * dt * dt
        np.testing.assert_allclose(step[part].std(axis=0), np.hypot(base, extra[k]), rtol=0.02)
        np.testing.assert_allclose(step[part].mean(axis=0), 0.0, atol=3e-4)


def _flow_usability_loop(index, positions, velocities, cfg):
    """The rules of §4.6.2 target by target, pair by pair."""
    speed = float(np.hypot(*velocities[index, :2]))
    ternary = cfg.classes == "ternary"
    if speed < cfg.speed_threshold:
        return "bad"
    worst = "ok" if ternary and speed < 2 * cfg.speed_threshold else "good"
    for j in range(len(positions)):
        if j == index or np.hypot(*(positions[j, :2] - positions[index, :2])) >= cfg.distance_threshold:
            continue
        if np.hypot(*velocities[j, :2]) < cfg.speed_threshold:
            continue
        diff = float(_heading_difference_deg(velocities[index, :2], velocities[j, :2]))
        if diff < cfg.heading_threshold_deg:
            return "bad"
        if ternary and diff < 2 * cfg.heading_threshold_deg:
            worst = "ok"
    return worst


@pytest.mark.parametrize("classes", ["binary", "ternary"])
def test_flow_usabilities_equal_the_pairwise_rules(rng, classes):
    cfg = from_dict({"fusion": {"classes": classes}}).fusion if classes == "ternary" else Config().fusion
    seen = set()
    for n in (1, 2, 5, 9):
        positions = np.column_stack([rng.uniform(0, 1.5, (n, 2)), np.zeros(n)])
        velocities = np.column_stack([rng.normal(0, 0.15, (n, 2)), np.zeros(n)])
        got = flow_usabilities(positions, velocities, cfg)
        assert got == [_flow_usability_loop(i, positions, velocities, cfg) for i in range(n)]
        seen.update(got)
    assert seen == ({"bad", "ok", "good"} if classes == "ternary" else {"bad", "good"})
