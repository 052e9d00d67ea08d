
import dataclasses

import numpy as np
import pytest

from mhtrack.camera import Camera
from mhtrack.config import AreasConfig, Config, from_dict
from mhtrack.tracking.detection import (FILL_REACH, Confirmation, box_rectangles, candidates, filled_in_enough_views,
                                        filled_peaks, floor_grid, grid_shape, map_peaks, neighbourhood_sums,
                                        silhouette_strips, split_by_cover, views_to_detect)
from mhtrack.tracking.filters import (FilterBank, ParticleFilter, distances_to_targets, fused_likelihood,
                                      lookalike_penalties, proximity_penalty, systematic_resample)
from mhtrack.tracking.motion import CWNA, Brownian
from mhtrack.tracking.tracker import (FrameEvents, Tracker, expected_motion, head_likelihood,
                                     lone_lookalikes, lookalikes)
from reference.tracking import BoxScene, ReferenceObserver, regions


def in_lab(cfg: Config) -> Config:
    """``cfg`` with the areas of the 6 x 6 m lab the box scenes stand in (a tracker takes its areas
    from the rig; these tests drive it without one), unless it sets its own, and with the floor
    scan's candidates: these tests are of the scan's rules and of the filters, and the reference
    observer's occupancy map (the paper's equations over whole images) takes seconds a frame; the
    map's candidates are tested on its own and end to end (test_pipeline)."""
    cfg = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, occupancy_map=False))
    if cfg.areas.tracking_area:
        return cfg
    return dataclasses.replace(cfg, areas=AreasConfig((0.5, 0.5, 5.5, 5.5), (0.75, 0.75, 5.25, 5.25)))


def test_systematic_resampling_counts_follow_weights(rng):
    w = rng.random(50)
    w /= w.sum()
    idx = systematic_resample(w, 10000, rng)
    counts = np.bincount(idx, minlength=50)
    # systematic resampling puts floor(n w) or ceil(n w) copies on each particle
    assert np.all(np.abs(counts - 10000 * w) <= 1.0 + 1e-9)


def test_fused_likelihood_is_the_gaussian_residual(rng):
    d = rng.random((30, 4))
    views = np.array([True, False, True, True])
    lik = fused_likelihood(d, views, 0.1)
    direct = np.exp(-np.sum(d[:, views] ** 2, axis=1) / 0.1)
    np.testing.assert_allclose(lik, direct / direct.max(), rtol=1e-12)


def test_expected_motion_is_the_particles_own_only_where_flow_carries_alone(rng):
    velocities = rng.normal(size=(3, 3))
    flow_alone = np.array([False, True, False])
    owner = rng.integers(0, 3, 40)
    states = rng.normal(size=(40, 6))
    out = expected_motion(states, owner, velocities, flow_alone)
    for p in range(40):
        want = states[p, 3:] if owner[p] == 1 else velocities[owner[p]]
        np.testing.assert_array_equal(out[p], want)


def test_lookalikes_compare_the_models_over_the_views_both_have(rng):
    """Against cv2.compareHist's Bhattacharyya distance per view, averaged over the shared views:
    two copies of one model with noise look alike, random models do not, and a target with no view
    in common with another is alike to none but itself."""
    import cv2
    T, M, B = 5, 3, 20
    refs = rng.random((T, M, B)) ** 3
    refs[1] = refs[0] * rng.uniform(0.9, 1.1, (M, B))  # a twin
    refs /= refs.sum(axis=2, keepdims=True)
    has = np.ones((T, M), bool)
    has[1, 2] = False
    has[4] = [False, False, True]
    has[3, 2] = has[2, 2] = has[0, 2] = False  # target 4 shares no view with 0, 2 and 3
    want = np.eye(T, dtype=bool)
    mean = np.full((T, T), np.inf)
    for a in range(T):
        for b in range(T):
            views = np.flatnonzero(has[a] & has[b])
            if len(views):
                mean[a, b] = np.mean([cv2.compareHist(refs[a, m].astype(np.float32), refs[b, m].astype(np.float32),
                                                      cv2.HISTCMP_BHATTACHARYYA) for m in views])
    for distance in (0.1, 0.35, 0.6):
        got = lookalikes(refs, has, distance)
        np.testing.assert_array_equal(got, want | (mean < distance))
    assert lookalikes(refs, has, 0.35)[0, 1] and not lookalikes(refs, has, 0.35)[0, 2]
    # at distance 1 every pair that shares a view is alike; target 4 shares none
    np.testing.assert_array_equal(lookalikes(refs, has, 1.0)[4], np.eye(T, dtype=bool)[4])
    assert lookalikes(refs, has, 1.0)[:4, :4].all()


def test_lone_lookalikes_are_the_targets_with_exactly_one_twin_near(rng):
    """Against a direct loop on random positions and look-alike pairs: a twin beside its twin is a
    pair, a third look-alike near either makes a group, one beyond the radius or a distinct person
    beside them does not count."""
    T = 9
    for _ in range(20):
        positions = np.c_[rng.uniform(0, 3, (T, 2)), np.zeros(T)]
        alike = rng.random((T, T)) < 0.4
        alike = alike | alike.T | np.eye(T, dtype=bool)
        radius = rng.uniform(0.3, 1.5)
        want = [sum(1 for b in range(T) if b != a and alike[a, b]
                    and np.hypot(*(positions[a, :2] - positions[b, :2])) < radius) == 1 for a in range(T)]
        np.testing.assert_array_equal(lone_lookalikes(alike, positions, radius), want)
    twins = np.array([[1.0, 1.0, 0.0], [1.5, 1.0, 0.0], [3.0, 3.0, 0.0]])
    alike = np.ones((3, 3), bool)
    np.testing.assert_array_equal(lone_lookalikes(alike, twins, 1.0), [True, True, False])
    np.testing.assert_array_equal(lone_lookalikes(alike, twins, 0.0), [False, False, False])
    twins[2] = [1.2, 1.4, 0.0]  # a third look-alike joins them: a group
    np.testing.assert_array_equal(lone_lookalikes(alike, twins, 1.0), [False, False, False])


def test_hold_speed_keeps_heading_and_vertical_part(rng):
    from mhtrack.tracking.filters import hold_speed
    v = rng.normal(size=(30, 3))
    v[3, :2] = 0.0
    speed = rng.random(30) + 0.1
    out = hold_speed(v, speed)
    floor = np.hypot(out[:, 0], out[:, 1])
    keep = np.arange(30) != 3
    np.testing.assert_allclose(floor[keep], speed[keep], rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(out[keep, 1], out[keep, 0]), np.arctan2(v[keep, 1], v[keep, 0]), rtol=1e-12)
    np.testing.assert_array_equal(out[:, 2], v[:, 2])
    np.testing.assert_array_equal(out[3], v[3])


def test_track_speed_is_the_displacement_over_the_recent_frames(rng):
    from mhtrack.tracking.target import Target
    t = Target(1, None, np.zeros(3), np.array([0.3, 0.4, 0.0]), np.zeros((2, 5)), np.zeros(2, bool), 0)
    assert t.track_speed(0.04) == 0.5  # no history yet: the velocity's speed
    path = np.cumsum(rng.normal(0, 0.02, (30, 2)), axis=0)
    for f, (x, y) in enumerate(path):
        t.position = np.array([x, y, 0.0])
        t.remember(f)
    assert abs(t.track_speed(0.04, frames=10) - np.hypot(*(path[-1] - path[-10])) / (9 * 0.04)) < 1e-9


def test_proximity_penalties():
    xy = np.array([[0.0, 0.0], [0.2, 0.0], [1.0, 0.0]])
    others = np.array([[0.0, 0.1]])
    np.testing.assert_array_equal(proximity_penalty(xy, others, "hard", 0.35, 0.35), [0, 0, 1])
    np.testing.assert_allclose(proximity_penalty(xy, others, "linear", 0.35, 0.35),
                               [0.1 / 0.35, np.hypot(0.2, 0.1) / 0.35, 1])
    np.testing.assert_array_equal(proximity_penalty(xy, others, "none", 0.35, 0.35), 1)
    np.testing.assert_array_equal(proximity_penalty(xy, np.empty((0, 2)), "hard", 0.35, 0.35), 1)


def test_distances_to_targets_are_the_floor_distances(rng):
    targets, points = rng.uniform(-3, 3, (7, 2)), rng.uniform(-3, 3, (301, 3))
    want = np.hypot(targets[:, None, 0] - points[None, :, 0], targets[:, None, 1] - points[None, :, 1])
    np.testing.assert_allclose(distances_to_targets(targets, points), want, rtol=1e-14)
    assert distances_to_targets(targets, points[:0]).shape == (7, 0)


def test_lookalike_penalties_against_a_direct_loop(rng):
    """Each hypothesis against every other target that looks like its own: d / D for the nearest
    within D, else 1; none for unalike pairs, D = 0 or no pair."""
    targets = rng.uniform(0, 3, (5, 2))
    alike = np.zeros((5, 5), bool)
    alike[0, 1] = alike[1, 0] = alike[2, 3] = alike[3, 2] = alike[2, 4] = alike[4, 2] = True
    alike[np.diag_indices(5)] = True
    owner = rng.integers(0, 5, 400)
    xy = targets[owner] + rng.normal(0, 0.4, (400, 2))
    want = np.ones(400)
    for i in range(400):
        for b in range(5):
            if b != owner[i] and alike[owner[i], b]:
                d = np.linalg.norm(xy[i] - targets[b])
                if d < 0.5:
                    want[i] = min(want[i], d / 0.5)
    got = lookalike_penalties(xy, owner, targets, alike, 0.5)
    assert np.sum(want < 1) > 20 and np.all(got[owner == 1] <= 1)
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_array_equal(lookalike_penalties(xy, owner, targets, alike, 0.0), 1.0)
    np.testing.assert_array_equal(lookalike_penalties(xy, owner, targets, np.eye(5, dtype=bool), 0.5), 1.0)


def test_split_by_cover_tiles_a_rectangle_into_covered_and_free_cells(rng):
    """Against painting the cover rectangles into one image: the cells tile each rectangle without
    overlap, and each is wholly inside or wholly outside the painted cover, as its flag says;
    rectangles of odd sizes, partly outside the image, empty ones, covers that overlap each other
    or are empty, none for some."""
    h, w, big = 61, 87, 40  # the image and a margin around it, so that no index wraps
    rects = np.column_stack([rng.integers(-10, w, 40), rng.integers(-10, h, 40)])
    rects = np.column_stack([rects, rects + rng.integers(0, 25, (40, 2))])
    rects[:3, 2] = rects[:3, 0]  # empty
    cover = np.column_stack([rng.integers(-20, w, 30), rng.integers(-20, h, 30)])
    cover = np.column_stack([cover, cover + rng.integers(0, 30, (30, 2))])
    cover[0] = [100, 100, 120, 130]  # outside every rectangle
    cover[1, 2] = cover[1, 0]  # empty
    painted = np.zeros((h + 2 * big, w + 2 * big), bool)
    for x0, y0, x1, y1 in cover:
        painted[y0 + big:max(y1, y0) + big, x0 + big:max(x1, x0) + big] = True
    shares = []
    for x0, y0, x1, y1 in rects:
        cells, covered = split_by_cover((x0, y0, x1, y1), cover)
        if x1 <= x0 or y1 <= y0:
            assert len(cells) == 0
            continue
        tiled = np.zeros((y1 - y0, x1 - x0), int)
        for (cx0, cy0, cx1, cy1), inside in zip(cells - [x0, y0, x0, y0], covered):
            tiled[cy0:cy1, cx0:cx1] += 1
            patch = painted[cy0 + y0 + big:cy1 + y0 + big, cx0 + x0 + big:cx1 + x0 + big]
            assert patch.size and (patch.all() if inside else not patch.any())
        assert (tiled == 1).all()
        shares.append(painted[y0 + big:y1 + big, x0 + big:x1 + big].mean())
    shares = np.array(shares)
    assert np.any(shares == 0) and np.any(shares == 1) and np.any((shares > 0.1) & (shares < 0.9))
    cells, covered = split_by_cover((3, 4, 10, 9), np.zeros((0, 4), int))
    np.testing.assert_array_equal(cells, [[3, 4, 10, 9]])
    assert not covered.any()


def test_box_rectangles_are_the_one_strip_silhouettes(rng):
    """Head boxes at random places, some behind the camera, some partly outside the image: the
    bounding rectangles of the projected corners, clipped (the numpy reference's regions), and the
    silhouette cut into one strip."""
    cam = _cameras(161, 117)[1]
    positions = np.column_stack([rng.uniform(-3, 9, (400, 2)), rng.uniform(0, 2.5, 400)])
    rects, in_view = box_rectangles(cam, positions, (0.16, 0.16, 0.12))
    want, valid, inside = regions(cam, positions, (0.16, 0.16, 0.12))
    front = cam.project(positions)[1]
    assert (~front).sum() > 20 and (valid & ~inside).sum() > 2 and inside.sum() > 50
    np.testing.assert_array_equal(rects[valid], want[valid])
    assert not rects[~front].any()
    np.testing.assert_array_equal(in_view, inside)
    strips, strips_in_view = silhouette_strips(cam, positions, (0.16, 0.16, 0.12), 1)
    np.testing.assert_array_equal(strips[:, 0], rects)
    np.testing.assert_array_equal(strips_in_view, in_view)


def test_head_likelihood_against_a_direct_loop(rng):
    fill = rng.random((50, 4))
    in_view, views = rng.random((50, 4)) < 0.8, rng.random((50, 4)) < 0.7
    got = head_likelihood(fill, in_view, views, 0.3)
    want = [np.exp(-sum((1 - fill[i, m]) ** 2 for m in range(4) if in_view[i, m] and views[i, m]) / 0.3)
            for i in range(50)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    lam = rng.uniform(0.1, 0.5, 50)  # one per hypothesis (a pair of twins weighs its heads more)
    want = [np.exp(-sum((1 - fill[i, m]) ** 2 for m in range(4) if in_view[i, m] and views[i, m]) / lam[i])
            for i in range(50)]
    np.testing.assert_allclose(head_likelihood(fill, in_view, views, lam), want, rtol=1e-12)


def test_motion_models_statistics(rng):
    states = np.zeros((200000, 6))
    states[:, 3:5] = [1.0, -0.5]
    dt, q = 0.04, 3.0
    out = CWNA(q).predict(states, dt, rng)
    np.testing.assert_allclose(out[:, :2].mean(0), [dt, -0.5 * dt], atol=1e-4)
    np.testing.assert_allclose(out[:, :2].std(0), 0.5 * q * dt * dt, rtol=0.02)
    np.testing.assert_allclose(out[:, 3:5].std(0), q * dt, rtol=0.02)
    assert np.all(out[:, 2] == 0)
    b = Brownian(0.03).predict(states, dt, rng, extra_sigma=0.04)
    np.testing.assert_allclose(b[:, :2].std(0), 0.05, rtol=0.02)
    np.testing.assert_array_equal(b[:, 3:], states[:, 3:])


def test_bank_shares_one_budget(rng):
    bank = FilterBank(1000, rng)
    for i in range(1, 4):
        bank.add(i, np.zeros(3), np.zeros(3), 0.1)
        assert all(f.n == 1000 // i for f in bank.filters.values())
    bank.remove(2)
    assert [f.n for f in bank.filters.values()] == [500, 500]
    bank.set_budget(300)
    assert [f.n for f in bank.filters.values()] == [150, 150]


def test_filter_update_and_estimate(rng):
    f = ParticleFilter(np.array([1.0, 2.0, 0.0]), np.zeros(3), 4000, 0.2, rng)
    target = np.array([1.1, 1.9])
    lik = np.exp(-np.sum((f.states[:, :2] - target) ** 2, axis=1) / (2 * 0.05 ** 2))
    assert f.update(lik)
    # the product of the N(mu, 0.2) prior and the N(target, 0.05) likelihood
    post = (np.array([1.0, 2.0]) / 0.2 ** 2 + target / 0.05 ** 2) / (1 / 0.2 ** 2 + 1 / 0.05 ** 2)
    np.testing.assert_allclose(f.estimate()[:2], post, atol=0.01)
    assert not f.update(np.zeros(f.n)) and np.allclose(f.weights, 1 / f.n)


def test_candidates_and_confirmation():
    cells = floor_grid((0, 0, 2, 1), 0.1)
    assert len(cells) == 200 and np.allclose(cells[0], [0.05, 0.05, 0])
    occ = np.zeros((len(cells), 3))
    in_view = np.ones_like(occ, dtype=bool)
    peak = np.argmin(np.linalg.norm(cells[:, :2] - [1.25, 0.45], axis=1))
    near = np.linalg.norm(cells[:, :2] - cells[peak, :2], axis=1) < 0.15
    occ[near] = 0.75
    occ[peak] = 0.95
    occ[near, 2] = 0.1
    in_view[:, 2] = False  # the failing view does not see these boxes whole: ignored
    found = candidates(cells, occ, in_view, 0.7, 2, 0.5)
    assert len(found) == 1 and np.linalg.norm(found[0][0][:2] - cells[peak, :2]) < 0.05
    in_view[:, 1:] = False
    assert candidates(cells, occ, in_view, 0.7, 2, 0.5) == []  # one view is not enough
    conf = Confirmation(3, 0.25)
    p = np.array([1.0, 1.0, 0.0])
    assert conf.update(1, [(p, 1)]) == [] and conf.update(2, [(p + 0.05, 1)]) == []
    assert len(conf.update(3, [(p + 0.1, 1)])) == 1
    assert conf.update(5, [(p, 1)]) == []  # a gap restarts the count


def test_candidates_against_a_direct_suppression_loop(rng):
    """Blobs of random occupancy, some within the suppression radius of each other: the peaks are
    the best passing cells not within the radius of a better peak, each with the occupancy-weighted
    mean of the passing cells around it (those taken by a better peak too); radius 0 makes every
    passing cell a peak."""
    cells = floor_grid((0, 0, 3, 2), 0.1)
    occ = rng.uniform(0.0, 0.6, (len(cells), 3))
    for centre in rng.uniform(0.3, 1.7, (6, 2)) * [1.5, 1.0]:
        blob = np.linalg.norm(cells[:, :2] - centre, axis=1) < 0.25
        occ[blob] = rng.uniform(0.7, 1.0, (blob.sum(), 3))
    in_view = rng.random(occ.shape) < 0.9
    for radius in (0.5, 0.3, 0.0):
        score = np.where(in_view, occ, 0.0).sum(axis=1) / np.maximum(in_view.sum(axis=1), 1)
        passing = np.flatnonzero((in_view.sum(axis=1) >= 2) & np.all((occ >= 0.7) | ~in_view, axis=1))
        passing = passing[np.argsort(-score[passing], kind="stable")]
        want, suppressed = [], set()
        for i in passing:
            if i in suppressed:
                continue
            around = [j for j in passing if np.linalg.norm(cells[j, :2] - cells[i, :2]) < radius] or [i]
            suppressed.update(around)
            w = score[around] - 0.7 + 1e-6
            want.append((np.sum(cells[around] * w[:, None], axis=0) / w.sum(), score[i]))
        got = candidates(cells, occ, in_view, 0.7, 2, radius)
        assert len(got) == len(want) > (0 if radius == 0 else 3)
        for (p, s), (q, t) in zip(got, want):
            np.testing.assert_allclose(p, q, atol=1e-12)
            assert s == t


def test_views_to_detect_and_enough_filled_views_against_loops(rng):
    """Each cell asks ``min_views`` of the views that see its box whole, all it has where it has
    fewer, never fewer than two; a map peak is kept where that many of its whole views are filled,
    whatever the others hold."""
    fill = rng.uniform(0.0, 1.0, (40, 5))
    in_view = rng.random(fill.shape) < 0.6
    for min_views in (1, 3, 5):
        need = views_to_detect(in_view, min_views)
        kept = filled_in_enough_views(fill, in_view, 0.4, need)
        for c in range(len(fill)):
            seen = int(in_view[c].sum())
            assert need[c] == max(min(min_views, seen), 2)
            assert kept[c] == (sum(fill[c, m] >= 0.4 for m in range(5) if in_view[c, m]) >= need[c])
    assert 0 < filled_in_enough_views(fill, in_view, 0.4, 2).sum() < len(fill)


def test_filled_peaks_against_a_loop_over_the_cells_within_reach(rng):
    """A map peak is kept where some cell within ``FILL_REACH`` of it has its box filled in enough
    of the views that see it whole; the peaks off the grid's cells by a fraction of a cell too."""
    cells = floor_grid((0.0, 0.0, 2.3, 1.7), 0.1)
    fill = rng.uniform(0.0, 0.7, (len(cells), 4))
    in_view = rng.random(fill.shape) < 0.8
    peaks = [(np.array([x, y, 0.0]), 1.0) for x, y in rng.uniform(0.0, 2.0, (30, 2))]

    class Cells:
        """An observer whose boxes at the grid's cells have the fill above."""

        def occupancy(self, positions):
            index = [int(np.flatnonzero(np.all(cells == p, axis=1))[0]) for p in positions]
            return fill[index], in_view[index]

    got = filled_peaks(peaks, cells, Cells(), np.ones(4, bool), 0.4, 3)
    want = []
    for p, score in peaks:
        for c in range(len(cells)):
            need = max(min(3, int(in_view[c].sum())), 2)
            passes = sum(fill[c, m] >= 0.4 for m in range(4) if in_view[c, m]) >= need
            if np.hypot(*(cells[c, :2] - p[:2])) <= FILL_REACH + 1e-9 and passes:
                want.append(p)
                break
    assert 0 < len(want) < len(peaks)
    assert [tuple(p) for p, _ in got] == [tuple(p) for p in want]


@pytest.mark.parametrize("area, step", [((0, 0, 2, 1), 0.1), ((0.3, -0.2, 1.05, 0.41), 0.07), ((0, 0, 0.1, 5), 0.1)])
def test_neighbourhood_sums_add_each_cell_and_its_eight_neighbours(rng, area, step):
    cells = floor_grid(area, step)
    shape = grid_shape(area, step)
    assert shape[0] * shape[1] == len(cells)
    values = rng.random(len(cells))
    want = np.array([values[np.max(np.abs(cells[:, :2] - c[:2]), axis=1) < 1.5 * step].sum() for c in cells])
    np.testing.assert_allclose(neighbourhood_sums(values, shape), want, rtol=1e-12)


def test_a_refused_candidate_waits_longer_each_time_it_persists():
    """Refused at registration, a candidate that stays must persist 3 frames again, then 6, and no
    more; one that vanishes for a frame starts afresh, and one elsewhere is unaffected."""
    conf = Confirmation(3, 0.25)
    p, other = np.array([1.0, 1.0, 0.0]), np.array([3.0, 1.0, 0.0])
    frame, tried = 0, []
    while frame < 100:
        frame += 1
        confirmed = conf.update(frame, [(p, 1.0), (other, 1.0)])
        assert any(np.allclose(c, other) for c in confirmed) == (frame >= 3)
        if any(np.allclose(c, p) for c in confirmed):
            tried.append(frame)
            conf.refuse(p)
    assert np.diff(tried).tolist() == [3] + [6] * 15
    conf.update(frame + 2, [(p, 1.0)])  # a gap: the refusals are forgotten with the candidate
    assert conf.update(frame + 3, [(p, 1.0)]) == [] and len(conf.update(frame + 4, [(p, 1.0)])) == 1


def _cameras(w=200, h=150):
    return [Camera.look_at(f"c{i}", pos, (3, 3, 0.8), (w, h), 85)
            for i, pos in enumerate([(0.2, 0.2, 2.9), (5.8, 0.2, 2.9), (5.8, 5.8, 2.9), (0.2, 5.8, 2.9)])]


def _path(start, end, frames):
    a = np.linspace(0, 1, frames)[:, None]
    return np.column_stack([(1 - a) * np.array(start) + a * np.array(end), np.zeros(frames)])


@pytest.mark.slow
def test_tracks_two_people_on_rendered_boxes():
    """End to end on exact geometry: two people walk, get registered, keep their identities, and
    one walks out of the tracking area."""
    cams = _cameras()
    cfg = from_dict({"tracker": {"particle_budget": 400, "pixel_stride": 1},
                     "flow": {"enabled": False}, "areas": {"tracking_area": [0.5, 0.5, 5.5, 5.5],
                                                           "detection_area": [1.0, 1.0, 5.0, 5.0]}})
    scene = BoxScene(cams, seed=3)
    frames = 60
    paths = {1: _path((1.8, 2.0), (3.8, 2.6), frames), 2: _path((4.0, 4.2), (4.2, 6.3), frames)}
    looks = {1: ((40, 40, 200), (120, 40, 40)), 2: ((40, 200, 40), (30, 30, 30))}
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=1)
    estimates, events = {}, []
    for f in range(frames):
        people = [(paths[k][f], *looks[k]) for k in paths if paths[k][f, 1] < 6.0]
        bins, mask = scene.render(people)
        ev = tracker.step(f, ReferenceObserver(cams, bins, mask))
        events += ev.events
        for t in tracker.targets.values():
            estimates.setdefault(t.id, []).append((f, t.position.copy()))
    registered = [e for e in events if e["type"] == "target_registered"]
    assert len(registered) == 2 and all(e["frame"] <= 5 for e in registered)
    exited = [e for e in events if e["type"] == "target_exited"]
    assert len(exited) == 1
    for tid, rows in estimates.items():
        fr = np.array([r[0] for r in rows])
        pos = np.array([r[1] for r in rows])
        truth_id = min(paths, key=lambda k: np.linalg.norm(paths[k][fr[0], :2] - pos[0, :2]))
        err = np.linalg.norm(pos[:, :2] - paths[truth_id][fr, :2], axis=1)
        assert np.all(err < 0.2), (tid, err.max())
        assert np.sqrt(np.mean(err[10:] ** 2)) < 0.06, tid  # once its velocity is found
    assert not any(e["type"] == "target_lost" for e in events)


def _first_registration(cams, margin, frames=40):
    """(frame, x) of the first registration of one person walking in along +x from the tracking
    area's west edge at 0.6 m/s, with the detection area 0.5 m inside it and ``margin`` of scan
    beyond it."""
    cfg = from_dict({"tracker": {"particle_budget": 200, "pixel_stride": 1}, "flow": {"enabled": False},
                     "detector": {"min_views": 2, "edge_margin": margin},
                     "areas": {"tracking_area": [0.5, 0.5, 5.5, 5.5], "detection_area": [1.0, 1.0, 5.0, 5.0]}})
    scene = BoxScene(cams, seed=4)
    path = _path((0.55, 3.0), (0.55 + 0.024 * (frames - 1), 3.0), frames)
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=2)
    for f in range(frames):
        bins, mask = scene.render([(path[f], (40, 40, 200), (120, 40, 40))])
        for e in tracker.step(f, ReferenceObserver(cams, bins, mask)).events:
            if e["type"] == "target_registered":
                return f, e["position"][0], len(e["views"])
    return None


@pytest.mark.slow
def test_two_cameras_find_a_person_with_the_built_in_detector():
    """detector.min_views (3) asks for as many views as the rig has of a floor point, at least two:
    a rig of two cameras registers a person walking where both see them, from both views, and
    keeps tracking them."""
    cams = _cameras()
    pair = [cams[0], cams[2]]
    cfg = from_dict({"tracker": {"particle_budget": 200, "pixel_stride": 1}, "flow": {"enabled": False}})
    assert cfg.detector.min_views == 3
    scene = BoxScene(pair, seed=6)
    frames = 30
    path = _path((2.2, 2.6), (3.2, 3.3), frames)
    tracker = Tracker(in_lab(cfg), len(pair), fps=25, seed=3)
    registered = None
    for f in range(frames):
        bins, mask = scene.render([(path[f], (40, 160, 60), (110, 70, 40))])
        for e in tracker.step(f, ReferenceObserver(pair, bins, mask)).events:
            if e["type"] == "target_registered":
                registered = (f, len(e["views"]))
    assert registered is not None and registered[0] <= cfg.detector.confirm_frames + 3 and registered[1] == 2
    (target,) = tracker.targets.values()
    assert np.linalg.norm(target.position[:2] - path[-1][:2]) < 0.15


@pytest.mark.slow
def test_the_edge_margin_registers_a_person_walking_in_only_with_a_view_to_spare():
    """With the scan reaching 0.4 m beyond the detection area, a person walking in is registered
    before reaching it when four cameras see them clean (one view more than the two needed);
    without the margin, only inside it. A rig of two cameras has no view to spare: it registers
    in the margin with both."""
    cams = _cameras()
    frame, x, views = _first_registration(cams, 0.4)
    assert 0.6 <= x < 1.0 and views >= 3
    later, x0, _ = _first_registration(cams, 0.0)
    assert x0 >= 1.0 - 0.15 and later > frame  # refinement probes reach 1.5 grid steps out
    _, x2, views2 = _first_registration([cams[0], cams[2]], 0.4)
    assert 0.55 <= x2 < 1.0 and views2 == 2
    tracker = Tracker(from_dict({"detector": {"edge_margin": 0.4},
                                 "areas": {"tracking_area": [0.5, 0.5, 5.5, 5.5],
                                           "detection_area": [0.75, 1.0, 5.0, 5.3]}}), 4, fps=25)
    assert tracker._scan_area() == (0.5, 0.6, 5.4, 5.5)  # within the tracking area


@pytest.mark.parametrize("offset", [0.2, 0.25])
def test_a_person_partly_hidden_by_another_is_located_where_they_stand(offset):
    """Person B partly hidden in one view by A, who stands 0.55 m nearer to that camera and
    ``offset`` m aside. Over a grid of B's hypotheses in the views where B is visible enough, the
    tracker's colour evidence is best at B's position: A's pixels are left out of B's histograms and,
    where A is in front, out of B's regions. If A looks like B, A's pixels count as background
    instead, which also holds B where it stands, and so does counting only the share beyond the one
    A takes of B's own region (the rule for a pair of twins), whereas with A's pixels kept as they
    are the hypotheses are drawn towards A."""
    from mhtrack.tracking.claimed import claimed_distance, unhidden_distance
    cams = _cameras()
    scene = BoxScene(cams, seed=2)
    b = np.array([3.0, 3.0, 0.0])
    toward = (cams[0].centre[:2] - b[:2]) / np.linalg.norm(cams[0].centre[:2] - b[:2])
    a = b.copy()
    a[:2] += 0.55 * toward + offset * np.array([-toward[1], toward[0]])
    targets = np.array([a, b])
    look_a, look_b = ((40, 40, 200), (120, 40, 40)), ((40, 200, 40), (30, 30, 30))
    alone = ReferenceObserver(cams, *scene.render([(b, *look_b)]))
    refs = np.zeros((2, len(cams), 101))
    refs[1] = alone.histograms(b[None])[0][0]
    g = np.linspace(-0.2, 0.2, 21)
    hyp = np.array([b + [x, y, 0.0] for x in g for y in g])
    owner, vel = np.ones(len(hyp), int), np.zeros_like(hyp)
    others = ~np.eye(2, dtype=bool)

    def best(d):
        return np.linalg.norm(hyp[np.argmin(np.sum(d ** 2, axis=1))] - b)

    obs = ReferenceObserver(cams, *scene.render([(a, *look_a), (b, *look_b)]))
    vis = obs.visible_fraction(targets)
    views = vis >= 0.5
    assert views[1, 0] and vis[1, 0] < 0.7  # a partly hidden view counts
    colour = obs.distances(hyp, owner, vel, refs, views, others=targets, masked=others)[0]
    hidden = obs.claimed_fraction(hyp, owner, targets, pairs=others, nearer_only=True)
    assert hidden.max() > 0.2
    assert best(unhidden_distance(colour, hidden)) < 0.01

    twins = ReferenceObserver(cams, *scene.render([(a, *look_b), (b, *look_b)]))
    kept = twins.distances(hyp, owner, vel, refs, views, others=targets, masked=np.zeros((2, 2), bool))[0]
    claimed = twins.claimed_fraction(hyp, owner, targets)
    assert best(claimed_distance(kept, claimed)) < 0.01
    own = twins.claimed_fraction(targets, np.arange(2), targets)[1]
    assert own.max() > 0.1  # A takes part of B's own region in the view where it is in front
    assert best(claimed_distance(kept, np.maximum(claimed - own, 0.0))) < 0.01
    assert best(kept) > 0.03


@pytest.mark.slow
def test_the_reference_observers_occupancy_map_finds_box_people():
    """Three box people, two of them 0.6 m apart: the map's peaks are where they stand, and
    nowhere else on the floor around them."""
    cams = _cameras(120, 90)
    scene = BoxScene(cams, seed=8)
    people = [np.array(p) for p in ((2.4, 2.6, 0.0), (3.0, 2.6, 0.0), (3.0, 3.4, 0.0))]
    bins, mask = scene.render([(p, (40, 40, 200), (120, 40, 40)) for p in people])
    area = (2.0, 2.1, 3.4, 3.8)
    cells = floor_grid(area, 0.1)
    occupancy = ReferenceObserver(cams, bins, mask).occupancy_map(cells, np.ones(len(cams), bool))
    found = map_peaks(cells, occupancy, grid_shape(area, 0.1), 0.35)
    assert len(found) == 3
    d = np.linalg.norm(np.array([p[:2] for p, _ in found])[:, None] - np.array(people)[None, :, :2], axis=2)
    assert np.all(d.min(axis=1) < 0.15) and np.all(d.min(axis=0) < 0.15)


@pytest.mark.slow
def test_a_person_held_occupied_in_the_map_is_not_found_again():
    """Two box people 0.6 m apart, one of them tracked and held occupied in the map: the map's
    only peaks are the held cell and the other person, and the cells around the held one fall
    to the prior, their pixels explained."""
    cams = _cameras(120, 90)
    people = [np.array(p) for p in ((2.4, 2.6, 0.0), (3.0, 2.6, 0.0))]
    bins, mask = BoxScene(cams, seed=9).render([(p, (40, 40, 200), (120, 40, 40)) for p in people])
    area = (2.0, 2.1, 3.4, 3.1)
    cells = floor_grid(area, 0.1)
    held = np.zeros(len(cells), bool)
    held[np.argmin(np.linalg.norm(cells - people[0], axis=1))] = True
    observer = ReferenceObserver(cams, bins, mask)
    occupancy = observer.occupancy_map(cells, np.ones(len(cams), bool), held)
    assert occupancy[held][0] > 0.99
    near = (np.linalg.norm(cells - people[0], axis=1) < 0.25) & ~held
    free = observer.occupancy_map(cells, np.ones(len(cams), bool))
    assert occupancy[near].max() < 0.05 < free[near].max()
    found = map_peaks(cells, occupancy, grid_shape(area, 0.1), 0.35)
    assert sorted(np.linalg.norm(np.array([p for p, _ in found])[:, None, :2] - np.array(people)[None, :, :2],
                                 axis=2).argmin(axis=1)) == [0, 1]


@pytest.mark.slow
def test_no_people_no_targets():
    cams = _cameras(120, 90)
    tracker = Tracker(in_lab(Config()), len(cams), fps=25)
    scene = BoxScene(cams, seed=0)
    for f in range(5):
        bins, mask = scene.render([])
        assert tracker.step(f, ReferenceObserver(cams, bins, mask)).events == []
    assert not tracker.targets


@pytest.mark.parametrize("keys, reason", [({"loss_frames": 25, "vanish_frames": 5}, "vanished"),
                                          ({"loss_frames": 5, "vanish_frames": 50}, "weak evidence")])
@pytest.mark.slow
def test_vanished_person_is_declared_lost_and_id_freed(keys, reason):
    """A person gone from every view leaves regions with nothing of them: lost after vanish_frames,
    long before loss_frames; with vanishing set slower, the weak-evidence rule drops it."""
    cams = _cameras(160, 120)
    cfg = from_dict({"tracker": {"particle_budget": 200, **keys}, "flow": {"enabled": False}})
    scene = BoxScene(cams, seed=5)
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=2)
    events = []
    for f in range(24):
        people = [(np.array([2.5, 3.0, 0.0]), (200, 40, 40), (40, 40, 120))] if f < 12 else []
        events += tracker.step(f, ReferenceObserver(cams, *scene.render(people))).events
    kinds = [(e["type"], e["frame"]) for e in events]
    assert kinds[0][0] == "target_registered"
    lost = [e for e in events if e["type"] == "target_lost"]
    assert len(lost) == 1 and 12 + 4 <= lost[0]["frame"] <= 12 + 6 and lost[0]["reason"] == reason
    assert not tracker.targets and tracker._free_id() == 1


def _covered(rect_b, rect_a) -> float:
    """Share of rectangle b (x0, y0, x1, y1) inside rectangle a."""
    w = max(0, min(rect_a[2], rect_b[2]) - max(rect_a[0], rect_b[0]))
    h = max(0, min(rect_a[3], rect_b[3]) - max(rect_a[1], rect_b[1]))
    return w * h / max(1, (rect_b[2] - rect_b[0]) * (rect_b[3] - rect_b[1]))


@pytest.mark.slow
def test_registration_takes_models_from_clean_views_only():
    """A person who appears 1.2 m from a tracked one is registered with appearance models only in
    the views where the tracked person's region covers at most detector.clean_overlap of theirs,
    in front or behind, even where the tracked person, in front, leaves enough of them visible to
    be tracked there (visibility_threshold)."""
    cams = _cameras(160, 120)
    cfg = from_dict({"tracker": {"particle_budget": 300}, "flow": {"enabled": False}})
    scene = BoxScene(cams, seed=7)
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=4)
    a = (np.array([3.0, 3.0, 0.0]), (200, 40, 40), (40, 40, 120))
    b = (np.array([2.4, 2.0, 0.0]), (40, 200, 40), (120, 40, 40))
    found = None
    for f in range(16):
        bins, mask = scene.render([a] + ([b] if f >= 6 else []))
        obs = ReferenceObserver(cams, bins, mask)
        known = [t.position.copy() for t in tracker.targets.values()]
        for e in tracker.step(f, obs).events:
            if e["type"] == "target_registered" and known:
                found = f, known, e, tracker.targets[e["id"]].has_reference.copy()
        if found:
            break
    assert found, "the second person was not registered"
    frame_b, known, event, has_reference = found
    assert frame_b >= 6 and len(known) == 1
    both = np.array([known[0], [*event["position"], 0.0]])
    covered = np.array([_covered(regions(c, both[1:], cfg.tracker.box_size)[0][0],
                                 regions(c, both[:1], cfg.tracker.box_size)[0][0]) for c in cams])
    visible = obs.visible_fraction(both)[1] >= cfg.occlusion.visibility_threshold
    clean = visible & (covered <= cfg.detector.clean_overlap)
    assert np.any(visible & ~clean), (covered, visible)  # the rule decides at least one view
    np.testing.assert_array_equal(has_reference, clean)


@pytest.mark.slow
def test_refinement_stays_clear_of_tracked_people():
    """Beside a tracked person the most filled silhouette lies between the two: the refined position
    of a detection is the most filled probe at exclusion_radius or more from every target."""
    cams = _cameras(160, 120)
    cfg = from_dict({"tracker": {"particle_budget": 200}, "flow": {"enabled": False}})
    scene = BoxScene(cams, seed=8)
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=5)
    a = (np.array([3.0, 3.0, 0.0]), (200, 40, 40), (40, 40, 120))
    for f in range(6):
        tracker.step(f, ReferenceObserver(cams, *scene.render([a])))
    assert len(tracker.targets) == 1
    tracked = next(iter(tracker.targets.values())).position
    b = np.array([3.0, 3.55, 0.0])
    obs = ReferenceObserver(cams, *scene.render([a, (b, (40, 200, 40), (120, 40, 40))]))
    refined = tracker._refine(b, obs)
    step = cfg.detector.grid_step
    g = np.linspace(-1.5 * step, 1.5 * step, 11)
    probes = np.array([[b[0] + dx, b[1] + dy, 0.0] for dx in g for dy in g])
    occupancy, in_view = obs.occupancy(probes)
    score = np.where(in_view, occupancy, 0).sum(axis=1) / np.maximum(in_view.sum(axis=1), 1)
    far = np.linalg.norm(probes[:, :2] - tracked[:2], axis=1) >= cfg.detector.exclusion_radius
    assert np.linalg.norm(probes[np.argmax(score), :2] - tracked[:2]) < cfg.detector.exclusion_radius
    np.testing.assert_allclose(refined, probes[far][np.argmax(score[far])])
    assert tracker._refine(tracked + np.array([0.05, 0.0, 0.0]), obs) is None  # no probe that far


def test_a_candidate_hidden_behind_a_target_is_rejected_before_its_refinement():
    """Registration on exact geometry: a candidate whose box overlaps a tracked person's in every
    view fails the clean-view test at once, without the 121-probe refinement; a person apart is
    refined and registered."""
    cams = _cameras()
    cfg = from_dict({"tracker": {"particle_budget": 200}, "flow": {"enabled": False}})
    a, b = np.array([3.0, 3.0, 0.0]), np.array([1.6, 4.3, 0.0])
    bins, mask = BoxScene(cams, seed=4).render([(a, (40, 40, 200), (120, 40, 40)), (b, (40, 200, 40), (30, 30, 30))])
    observer = ReferenceObserver(cams, bins, mask)
    probes = []
    measure = observer.occupancy
    observer.occupancy = lambda positions: probes.append(len(positions)) or measure(positions)
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=0)
    ev = FrameEvents(0)
    assert tracker._register(0, a, observer, ev) and probes == [121]
    assert not tracker._register(0, a + [0.15, 0.1, 0.0], observer, ev) and probes == [121]
    assert tracker._register(0, b + [0.05, -0.04, 0.0], observer, ev) and probes == [121, 121]
    assert [e["type"] for e in ev.events] == ["target_registered"] * 2
    assert np.linalg.norm(tracker.targets[2].position[:2] - b[:2]) < 0.1


def _step_up(people, arrivals, frames):
    """People dressed alike (box people with heads, four 400 x 300 views), person k present from
    frame ``arrivals[k]``, tracked for ``frames`` frames; returns the tracker and its events."""
    cams = _cameras(400, 300)
    cfg = from_dict({"tracker": {"particle_budget": 600, "pixel_stride": 1}, "flow": {"enabled": False}})
    scene = BoxScene(cams, seed=11, head=0.18)
    look = ((40, 40, 40), (30, 30, 30))
    tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=2)
    events = []
    for f in range(frames):
        present = [p for p, start in zip(people, arrivals) if f >= start]
        bins, mask = scene.render([(p, *look) for p in present])
        events += tracker.step(f, ReferenceObserver(cams, bins, mask)).events
    return tracker, events


@pytest.mark.slow
def test_people_stepping_up_to_a_tracked_one_are_registered_by_their_heads():
    """Two people dressed like a tracked one step up to them one after the other, the three in a
    triangle 0.45 m apart. Their bodies make one blob on the floor scan, closer to the tracked
    people than the exclusion radius; their heads stand apart. The last one is registered in
    contact, where they stand, and the tracker holds all three, with no phantom in the gaps between
    the heads."""
    people = [np.array([2.85, 2.95, 0.0]), np.array([3.3, 2.95, 0.0]), np.array([3.075, 3.34, 0.0])]
    tracker, events = _step_up(people, arrivals=(14, 6, 0), frames=24)
    registered = [e for e in events if e["type"] == "target_registered"]
    assert len(registered) == 3 and len(tracker.targets) == 3, registered
    assert registered[-1]["contact"] and registered[-1]["frame"] >= 14
    estimates = np.array([t.position[:2] for t in tracker.targets.values()])
    error = np.linalg.norm(estimates[:, None] - np.array(people)[None, :, :2], axis=2)
    assert sorted(error.argmin(axis=1)) == [0, 1, 2]  # one target per person
    assert error.min(axis=1).max() < 0.1, error.min(axis=1)
    assert not any(e["type"] == "target_lost" for e in events)


@pytest.mark.slow
def test_a_head_inside_a_neighbours_rectangle_but_outside_its_silhouette_is_registered():
    """Near the wall between two corner cameras (§5.4.2's group as it walks in), a third person
    dressed like two tracked ones steps up beside them. The tracked people's bounding rectangles
    cover 82-100 % of the newcomer's head box in three views of four, their silhouettes 17 % and
    45 % in two: the head counts as clear there, and the person is registered in contact where
    they stand (by the rectangles it was refused frame after frame)."""
    people = [np.array([1.61, 2.95, 0.0]), np.array([1.09, 2.95, 0.0]), np.array([1.35, 2.5, 0.0])]
    tracker, events = _step_up(people, arrivals=(0, 6, 14), frames=30)
    registered = [e for e in events if e["type"] == "target_registered"]
    assert len(registered) == 3 and len(tracker.targets) == 3, registered
    last = registered[-1]
    assert last["contact"] and 14 <= last["frame"] <= 26, last
    assert np.linalg.norm(np.array(last["position"]) - people[2][:2]) < 0.05
    estimates = np.array([t.position[:2] for t in tracker.targets.values()])
    error = np.linalg.norm(estimates[:, None] - np.array(people)[None, :, :2], axis=2)
    assert sorted(error.argmin(axis=1)) == [0, 1, 2]  # one target per person, no phantom
    assert not any(e["type"] == "target_lost" for e in events)


@pytest.mark.slow
def test_two_targets_on_one_person_are_merged_into_the_older():
    """A second target started 0.1 m from a tracked person (a person registered again beside
    their own lagging target) is dropped into the older one after SAME_PERSON_S; two people
    apart keep one target each."""
    from mhtrack.tracking.target import Target
    from mhtrack.tracking.tracker import SAME_PERSON_S
    cams = _cameras(160, 120)
    cfg = from_dict({"tracker": {"particle_budget": 300}, "flow": {"enabled": False}})
    scene = BoxScene(cams, seed=3)
    a = (np.array([2.6, 3.0, 0.0]), (200, 40, 40), (40, 40, 120))
    b = (np.array([3.8, 3.0, 0.0]), (40, 200, 40), (120, 40, 40))
    for people, duplicate in (([a], True), ([a, b], False)):
        tracker = Tracker(in_lab(cfg), len(cams), fps=25, seed=1)
        events = []
        for f in range(60):
            bins, mask = scene.render(people)
            if f == 20 and duplicate:
                (old,) = tracker.targets.values()
                position = old.position + [0.1, 0.0, 0.0]
                filt = tracker.bank.add(9, position, np.zeros(3), spread=0.05)
                tracker.targets[9] = Target(9, filt, position.copy(), np.zeros(3), old.reference.copy(),
                                            old.has_reference.copy(), f)
            events += tracker.step(f, ReferenceObserver(cams, bins, mask)).events
        merged = [e for e in events if e["type"] == "target_merged"]
        if duplicate:
            assert len(merged) == 1 and merged[0]["id"] == 9 and merged[0]["into"] == 1
            assert 20 + SAME_PERSON_S * 25 - 1 <= merged[0]["frame"] <= 20 + 2 * SAME_PERSON_S * 25
            assert list(tracker.targets) == [1]
        else:
            assert not merged
            positions = np.array([t.position[:2] for t in tracker.targets.values()])
            assert len(positions) == 2
            for person, _, _ in people:
                assert np.min(np.hypot(*(positions - person[:2]).T)) < 0.2


def test_a_chain_of_duplicates_merges_into_the_oldest():
    """Three targets on one spot, registered one frame apart: after SAME_PERSON_S both younger
    ones are merged into the oldest (never into one merged the same frame); a target 0.5 m away
    is left alone."""
    from mhtrack.tracking.target import Target
    from mhtrack.tracking.tracker import SAME_PERSON_S
    tracker = Tracker(in_lab(from_dict({"tracker": {"particle_budget": 200}})), 2, fps=25)
    spots = {1: (2.0, 2.0), 2: (2.2, 2.0), 3: (2.25, 2.05), 4: (2.0, 2.6)}  # 3 nearest to 2
    for first, (tid, (x, y)) in enumerate(spots.items()):
        position = np.array([x, y, 0.0])
        filt = tracker.bank.add(tid, position, np.zeros(3), spread=0.05)
        tracker.targets[tid] = Target(tid, filt, position, np.zeros(3), np.zeros((2, 101)), np.zeros(2, bool), first)
    merged = []
    for f in range(2 * round(SAME_PERSON_S * 25)):
        ev = FrameEvents(f)
        tracker._merge_same_person(ev)
        merged += ev.events
    assert sorted((e["id"], e["into"]) for e in merged) == [(2, 1), (3, 1)]
    assert sorted(tracker.targets) == [1, 4]
