import numpy as np
import pytest

from mhtrack.ops.occlusion import raster_cells
from mhtrack.tracking.claimed import claimed_distance, claimed_fraction, unhidden_distance


def test_raster_cells_are_the_cells_a_region_touches(rng):
    lo = rng.integers(0, 300, (40, 3, 2))
    regions = np.concatenate([lo, lo + rng.integers(1, 60, (40, 3, 2))], axis=-1)
    ds = 4
    cells = raster_cells(regions, ds)
    for r, c in zip(regions.reshape(-1, 4), cells.reshape(-1, 4)):
        x0, y0, x1, y1 = r
        touched_x = [k for k in range(100) if k * ds < x1 and (k + 1) * ds > x0]
        touched_y = [k for k in range(100) if k * ds < y1 and (k + 1) * ds > y0]
        assert list(c) == [touched_x[0], touched_y[0], touched_x[-1] + 1, touched_y[-1] + 1]


def test_claimed_fraction_counts_cells_of_other_targets(rng):
    M, cy, cx, T = 3, 37, 53, 4
    labels = rng.integers(-1, T, (M, cy, cx))
    P = 60
    lo = rng.integers(-5, 50, (P, M, 2))
    size = rng.integers(0, 20, (P, M, 2))
    cells = np.concatenate([lo, lo + size], axis=-1)
    cells[0, 0] = [10, 10, 10, 15]  # empty
    cells[1, 1] = [40, 30, 70, 50]  # partly outside the raster
    owner = rng.integers(0, T, P)
    got = claimed_fraction(labels, cells, owner)
    for p in range(P):
        for m in range(M):
            x0, y0, x1, y1 = np.clip(cells[p, m], 0, [cx, cy, cx, cy])
            block = labels[m, y0:y1, x0:x1]
            want = np.mean((block >= 0) & (block != owner[p])) if block.size else 0.0
            assert got[p, m] == want or abs(got[p, m] - want) < 1e-12, (p, m)
    assert got[0, 0] == 0.0


def test_claimed_fraction_with_no_targets_shown():
    labels = np.full((2, 5, 6), -1)
    cells = np.array([[[0, 0, 6, 5], [1, 1, 3, 3]]])
    np.testing.assert_array_equal(claimed_fraction(labels, cells, np.array([0])), [[0.0, 0.0]])


def _brute_claimed(labels, cells, owner):
    M, cy, cx = labels.shape
    want = np.zeros(cells.shape[:2])
    for p in range(len(cells)):
        for m in range(M):
            x0, y0, x1, y1 = np.clip(cells[p, m], 0, [cx, cy, cx, cy])
            block = labels[m, y0:y1, x0:x1]
            want[p, m] = np.mean((block >= 0) & (block != owner[p])) if block.size else 0.0
    return want


def test_claimed_fraction_with_windows_of_the_painted_regions(rng):
    """Labels painted as the occlusion kernel does (rectangles in a random order, each overwriting
    what it covers), the painted rectangles as windows: some partly outside the raster, one
    empty, one target painted over entirely, one target behind its camera (no window)."""
    M, cy, cx, T, P = 3, 41, 57, 5, 80
    labels = np.full((M, cy, cx), -1)
    lo = rng.integers(-8, 50, (T, M, 2))
    windows = np.concatenate([lo, lo + rng.integers(1, 25, (T, M, 2))], axis=-1)
    windows[1, 0] = [20, 20, 20, 30]            # empty
    windows[2, 1] = [0, 0, 0, 0]                # not painted
    windows[4, 2] = [10, 10, 30, 25]
    windows[3, 2] = [12, 12, 20, 20]            # painted first below, then covered by target 4
    for m in range(M):
        order = [3, 4] + [t for t in rng.permutation(T) if t not in (3, 4)] if m == 2 else rng.permutation(T)
        for t in order:
            x0, y0, x1, y1 = np.clip(windows[t, m], 0, [cx, cy, cx, cy])
            labels[m, y0:y1, x0:x1] = t
    lo = rng.integers(-5, 52, (P, M, 2))
    cells = np.concatenate([lo, lo + rng.integers(0, 22, (P, M, 2))], axis=-1)
    owner = rng.integers(0, T, P)
    want = _brute_claimed(labels, cells, owner)
    assert np.any(want > 0.1)
    got = claimed_fraction(labels, cells, owner, windows)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(claimed_fraction(labels, cells, owner), got)
    assert not np.allclose(claimed_fraction(labels, cells, owner, windows // 2), want)  # too small


def test_claimed_fraction_with_no_hypotheses_and_too_few_windows():
    labels = np.full((2, 5, 6), -1)
    labels[0, 1:3, 2:4] = 1
    got = claimed_fraction(labels, np.zeros((0, 2, 4), int), np.zeros(0, int), np.zeros((2, 2, 4), int))
    assert got.shape == (0, 2)
    with pytest.raises(ValueError, match="windows"):
        claimed_fraction(labels, np.zeros((1, 2, 4), int), np.array([0]), np.zeros((1, 2, 4), int))


def test_claimed_distance_counts_the_claimed_share_as_background(rng):
    d = rng.random((50, 4))
    c = rng.random((50, 4))
    got = claimed_distance(d, c)
    # direct: foreground share f of n pixels, BC over all pixels sqrt(f) BC_fg = 1 - d^2; taking the
    # claimed share out of the foreground multiplies f by (1 - c)
    f = rng.uniform(0.2, 1.0, d.shape)
    bc_fg = (1 - d ** 2) / np.sqrt(f)
    want = np.sqrt(1 - np.sqrt(f * (1 - c)) * bc_fg)
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(claimed_distance(d, np.zeros_like(d)), d, atol=1e-9)
    np.testing.assert_allclose(claimed_distance(d, np.ones_like(d)), 1.0)
    assert np.all(got >= d - 1e-12)


def _kernel_regions(cam, positions, box=(0.2, 0.3, 1.8)):
    """Numpy regions rounded as kernels/project.cl specifies: x0 = floor(umin + 0.5),
    x1 = floor(umax + 0.5) + 1, clipped; None where a corner is behind the camera."""
    from mhtrack.ops.project import box_corners
    px, front = cam.project(box_corners(positions, box))
    px = np.nan_to_num(px, nan=0.0, posinf=0.0, neginf=0.0)
    lo = np.floor(px.min(axis=1) + 0.5).astype(int)
    hi = np.floor(px.max(axis=1) + 0.5).astype(int) + 1
    lo = np.clip(lo, 0, [cam.width, cam.height])
    hi = np.clip(hi, 0, [cam.width, cam.height])
    ok = front.all(axis=1) & (hi > lo).all(axis=1)
    return np.where(ok[:, None], np.column_stack([lo, hi]), 0), ok


def test_device_observer_claimed_fraction_matches_numpy(device, rng):
    """The pipeline's observer (project + occlusion kernels, a raster of one cell per pixel)
    against a numpy raster of the boxes painted far-to-near, on targets close together and
    particles around them, some outside the images."""
    from mhtrack.camera import Camera
    from mhtrack.config import from_dict
    from mhtrack.pipeline import DeviceObserver, FrameProcessor

    cams = [Camera.look_at(f"c{i}", pos, (3, 3, 0.8), (161, 117), 85)
            for i, pos in enumerate([(0.2, 0.2, 2.9), (5.8, 0.2, 2.9), (5.8, 5.8, 2.9)])]
    cfg = from_dict({"flow": {"enabled": False}, "occlusion": {"downscale": 1}})
    observer = DeviceObserver(FrameProcessor(device, cams, cfg), 0.04, np.ones(3, bool))
    targets = np.column_stack([rng.uniform(2.0, 4.0, (4, 2)), np.zeros(4)])
    targets[1, :2] = targets[0, :2] + [0.3, 0.2]
    owner = rng.integers(0, 4, 300)
    particles = targets[owner] + np.column_stack([rng.normal(0, 0.3, (300, 2)), np.zeros(300)])
    particles[:5, :2] = [[-3.0, 3.0], [9.0, 9.0], [3.0, -4.0], [0.2, 0.2], [6.5, 3.0]]
    got = observer.claimed_fraction(particles, owner, targets)
    pairs = rng.random((4, 4)) < 0.7
    got_nearer = observer.claimed_fraction(particles, owner, targets, pairs=pairs, nearer_only=True)
    # the tracker's order: the occlusion test at the same positions first, whose raster is reused;
    # a test at other positions in between must not be taken for it
    again = DeviceObserver(observer.p, 0.04, np.ones(3, bool))
    again.visible_fraction(targets)
    np.testing.assert_array_equal(again.claimed_fraction(particles, owner, targets), got)
    again.visible_fraction(targets[:2] + 0.5)
    np.testing.assert_array_equal(again.claimed_fraction(particles, owner, targets), got)

    want = np.zeros((300, 3))
    want_nearer = np.zeros((300, 3))
    for m, cam in enumerate(cams):
        rects, ok = _kernel_regions(cam, targets)
        labels = np.full((cam.height, cam.width), -1)
        depth = np.linalg.norm(targets + [0.0, 0.0, 0.9] - cam.centre, axis=1)  # to the box centres
        for i in np.argsort(-depth):
            if ok[i]:
                x0, y0, x1, y1 = rects[i]
                labels[y0:y1, x0:x1] = i
        prects, pok = _kernel_regions(cam, particles)
        particle_depth = np.linalg.norm(particles + [0.0, 0.0, 0.9] - cam.centre, axis=1)
        for i in np.flatnonzero(pok):
            x0, y0, x1, y1 = prects[i]
            block = labels[y0:y1, x0:x1]
            claimed = (block >= 0) & (block != owner[i])
            want[i, m] = np.mean(claimed)
            shown = np.maximum(block, 0)
            want_nearer[i, m] = np.mean(claimed & (depth[shown] < particle_depth[i]) & pairs[owner[i]][shown])
    assert np.any(want > 0.2) and np.all(want[:3] == 0)
    assert np.any(want_nearer > 0.2) and np.any(want_nearer < want - 0.2)
    # a projected corner may round to the neighbouring pixel in float32
    for g, w in ((got, want), (got_nearer, want_nearer)):
        np.testing.assert_allclose(g, w, atol=0.1)
        assert np.mean(np.abs(g - w) < 1e-9) > 0.95


def test_device_observer_head_boxes_match_numpy(device, rng):
    """The head boxes' foreground fraction (occupancy kernel), the share of them that the targets'
    silhouettes cover and the foreground fraction of the rest, against numpy on a random mask and
    the targets' box hulls filled band by band; points around the targets, some outside the images
    and one behind a camera's image plane."""
    import cv2

    from mhtrack.camera import Camera
    from mhtrack.config import from_dict
    from mhtrack.ops.project import box_corners
    from mhtrack.pipeline import DETECTION_STRIPS, DeviceObserver, FrameProcessor
    from reference.tracking import regions

    cams = [Camera.look_at(f"c{i}", pos, (3, 3, 0.8), (161, 117), 85)
            for i, pos in enumerate([(0.2, 0.2, 2.9), (5.8, 0.2, 2.9), (5.8, 5.8, 2.9)])]
    cfg = from_dict({"flow": {"enabled": False}, "occlusion": {"downscale": 1}})
    observer = DeviceObserver(FrameProcessor(device, cams, cfg), 0.04, np.ones(3, bool))
    mask = np.where(rng.random((3, 117, 161)) < 0.6, 255, 0).astype(np.uint8)
    mask[:, :40, :60] = 0
    observer.p.occupancy.integrate(mask)
    targets = np.column_stack([rng.uniform(2.0, 4.0, (4, 2)), np.zeros(4)])
    points = np.column_stack([rng.uniform(1.0, 5.0, (60, 2)), np.zeros(60)])
    points[:3, :2] = [[-3.0, 3.0], [9.0, 9.0], [-1.0, -1.0]]  # the last behind camera 0
    fill, in_view = observer.head_fill(points)
    claimed, free_fill = observer.head_claimed(points, targets)
    # a subset of the positions: the same values
    grid = np.column_stack([rng.uniform(1.0, 5.0, (600, 2)), np.zeros(600)])
    first = observer.head_fill(grid)
    which = rng.random(600) < 0.1
    part = observer.head_fill(grid[which])
    np.testing.assert_array_equal(part[0], first[0][which])
    np.testing.assert_array_equal(part[1], first[1][which])
    assert observer.head_fill(grid[:0])[0].shape == (0, 3) and observer.head_fill(grid[:0])[1].shape == (0, 3)
    tcfg = cfg.tracker
    want_fill, want_claimed, want_free = np.zeros((60, 3)), np.zeros((60, 3)), np.zeros((60, 3))
    want_in = np.zeros((60, 3), bool)
    for m, cam in enumerate(cams):
        # the targets' silhouettes: their boxes' hulls, filled at 8 times the resolution, each of
        # the floor scan's bands painted over the columns the hull touches in it
        painted = np.zeros((cam.height, cam.width), bool)
        for corners in box_corners(targets, tcfg.box_size):
            px, front = cam.project(corners)
            if not front.all():
                continue
            hull = np.zeros((8 * cam.height, 8 * cam.width), np.uint8)
            cv2.fillConvexPoly(hull, cv2.convexHull(np.round(8 * px).astype(np.int32)), 1)
            top, bottom = np.floor(px[:, 1].min()), np.ceil(px[:, 1].max())
            bands = np.round(top + (bottom - top) * np.linspace(0, 1, DETECTION_STRIPS + 1)).astype(int)
            for lo, hi in zip(np.clip(bands[:-1], 0, cam.height), np.clip(bands[1:], 0, cam.height)):
                cols = np.flatnonzero(hull[8 * lo:8 * hi].any(axis=0)) // 8
                if len(cols):
                    painted[lo:hi, cols[0]:cols[-1] + 1] = True
        heads, valid, want_in[:, m] = regions(cam, points + [0.0, 0.0, tcfg.head_bottom], tcfg.head_box)
        for i in np.flatnonzero(valid):
            x0, y0, x1, y1 = heads[i]
            want_fill[i, m] = np.mean(mask[m, y0:y1, x0:x1] > 0)
            covered = painted[y0:y1, x0:x1]
            want_claimed[i, m] = np.mean(covered)
            if not covered.all():
                want_free[i, m] = np.mean(mask[m, y0:y1, x0:x1][~covered] > 0)
    assert 0.3 < want_in.mean() < 1 and not want_in[2, 0]
    assert np.any(want_claimed > 0.5) and np.any((want_claimed > 0) & (want_claimed < 1))
    assert np.any(want_fill > 0.4) and np.any(want_fill == 0)
    np.testing.assert_array_equal(in_view, want_in)
    np.testing.assert_allclose(fill, want_fill, atol=1e-6)
    # where the hull only grazes a pixel the rasterised hull and the strips' exact extent may
    # differ by a pixel column or row, of a head box a few pixels wide in these small images
    np.testing.assert_allclose(claimed, want_claimed, atol=0.2)
    assert np.mean(np.abs(claimed - want_claimed) < 0.02) > 0.9
    exact = np.abs(claimed - want_claimed) < 1e-9  # the same pixels left uncovered
    assert np.any(exact & (want_claimed > 0) & (want_claimed < 1))
    np.testing.assert_allclose(free_fill[exact], want_free[exact], atol=1e-6)


def _painted_raster(rng, M, cy, cx, T, size):
    """(M, cy, cx) labels with a rectangle of each of T targets per camera, painted in turn (later
    ones over earlier ones), sides in [size[0], size[1]) cells; and the (T, M, 4) rectangles."""
    labels = np.full((M, cy, cx), -1)
    windows = np.zeros((T, M, 4), int)
    for t in range(T):
        for m in range(M):
            x0, y0 = rng.integers(0, cx - 10), rng.integers(0, cy - 10)
            x1, y1 = x0 + rng.integers(*size), y0 + rng.integers(*size)
            labels[m, y0:y1, x0:x1] = t
            windows[t, m] = [x0, y0, x1, y1]
    return labels, windows


def test_claimed_fraction_of_a_candidate_counts_every_shown_cell(rng):
    """A hypothesis whose owner index is no painted target's (a new candidate tested against the
    tracked targets) is claimed wherever the raster shows any target, with or without windows."""
    M, cy, cx, T = 2, 30, 40, 3
    labels, windows = _painted_raster(rng, M, cy, cx, T, (3, 10))
    lo = rng.integers(0, 30, (6, M, 2))
    cells = np.concatenate([lo, lo + rng.integers(2, 12, (6, M, 2))], axis=-1)
    owner = np.full(6, T)
    want = np.zeros((6, M))
    for i in range(6):
        for m in range(M):
            x0, y0, x1, y1 = np.clip(cells[i, m], 0, [cx, cy, cx, cy])
            block = labels[m, y0:y1, x0:x1]
            want[i, m] = (block >= 0).mean() if block.size else 0.0
    assert np.any(want > 0)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, windows), want, atol=1e-12)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner), want, atol=1e-12)


def test_claimed_fraction_with_depths_counts_only_targets_nearer_than_the_hypothesis(rng):
    """With depths, a cell showing another target counts only if that target is nearer to the
    camera than the hypothesis (it hides whoever stands there), and with pairs only the targets
    they mark for the hypothesis's owner; against a direct count over the cells, with and without
    windows."""
    M, cy, cx, T, P = 3, 40, 50, 4, 60
    labels, windows = _painted_raster(rng, M, cy, cx, T, (4, 12))
    target_depth = rng.uniform(2.0, 6.0, (T, M))
    depth = rng.uniform(2.0, 6.0, (P, M))
    owner = rng.integers(0, T + 1, P)  # index T: a candidate, no window of its own
    lo = rng.integers(-3, 45, (P, M, 2))
    cells = np.concatenate([lo, lo + rng.integers(0, 14, (P, M, 2))], axis=-1)
    pairs = rng.random((T, T)) < 0.5

    def direct(nearer_only, use_pairs):
        """The share of each rectangle's cells that show a counted target, cell by cell."""
        want = np.zeros((P, M))
        for i in range(P):
            for m in range(M):
                x0, y0, x1, y1 = np.clip(cells[i, m], 0, [cx, cy, cx, cy])
                block = labels[m, y0:y1, x0:x1]
                if not block.size:
                    continue
                shown = np.maximum(block, 0)
                counts = (block >= 0) & (block != owner[i])
                if nearer_only:
                    counts &= target_depth[shown, m] < depth[i, m]
                if use_pairs and owner[i] < T:  # the candidate has no row: every target counts
                    counts &= pairs[owner[i]][shown]
                want[i, m] = np.mean(counts)
        return want

    all_targets, nearer, paired, both = (direct(n, p) for n, p in ((0, 0), (1, 0), (0, 1), (1, 1)))
    assert np.any(nearer > 0.1) and np.any(nearer < all_targets - 0.1)
    assert np.any(paired < all_targets - 0.1) and np.any(both < paired - 0.1)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, windows), all_targets, atol=1e-12)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, windows, depth, target_depth), nearer, atol=1e-12)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, None, depth, target_depth), nearer, atol=1e-12)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, windows, pairs=pairs), paired, atol=1e-12)
    np.testing.assert_allclose(claimed_fraction(labels, cells, owner, windows, depth, target_depth, pairs), both,
                               atol=1e-12)


def test_unhidden_distance_takes_the_hidden_share_out_of_the_region(rng):
    """Against the distance computed directly from counts: a region of n pixels, n_fg foreground
    whose histogram matches the reference with coefficient BC_fg, and a hidden share h of the
    region (none of it foreground); over the n (1 - h) unhidden pixels the foreground share is
    n_fg / (n (1 - h))."""
    n = rng.integers(50, 400, 200).astype(float)
    h = rng.uniform(0.0, 0.8, 200)
    n_fg = np.floor(rng.uniform(0.0, 1.0, 200) * n * (1 - h))
    bc_fg = rng.uniform(0.0, 1.0, 200)
    d_all = np.sqrt(1 - np.sqrt(n_fg / n) * bc_fg)
    want = np.sqrt(1 - np.sqrt(n_fg / (n * (1 - h))) * bc_fg)
    np.testing.assert_allclose(unhidden_distance(d_all, h), want, atol=1e-9)
    np.testing.assert_allclose(unhidden_distance(d_all, np.zeros(200)), d_all, atol=1e-12)
    np.testing.assert_array_equal(unhidden_distance(np.full(3, 0.4), np.ones(3)), 1.0)
    assert np.all(unhidden_distance(d_all, h) <= d_all + 1e-12)


@pytest.mark.parametrize("downscale, n_targets", [(1, 5), (3, 5), (3, 1), (3, 0)])
def test_device_claimed_counts_match_numpy(device, rng, downscale, n_targets):
    """``ClaimedCounts`` (kernels/claimed.cl) against ``claimed_fraction`` on the raster the
    occlusion kernel painted, read back: odd image and raster sizes, a target behind a camera and
    one outside every image (empty windows), regions partly outside, an owner with no window (a
    candidate), random pairs, no targets."""
    from mhtrack.camera import Camera
    from mhtrack.ops.claimed import ClaimedCounts
    from mhtrack.ops.occlusion import OcclusionTest
    from mhtrack.ops.project import BoxProjector
    from mhtrack.tracking.claimed import counted_targets

    cams = [Camera.look_at(f"c{i}", pos, (3, 3, 0.8), (161, 117), 85)
            for i, pos in enumerate([(0.2, 0.2, 2.9), (5.8, 0.2, 2.9), (5.8, 5.8, 2.9)])]
    occ = OcclusionTest(device, cams, downscale)
    targets = np.column_stack([rng.uniform(2.0, 4.0, (n_targets, 2)), np.zeros(n_targets)])
    if n_targets >= 5:
        targets[1, :2] = targets[0, :2] + [0.3, 0.2]
        targets[3, :2] = [-1.0, -1.0]   # behind camera 0
        targets[4, :2] = [30.0, -30.0]  # outside every image, or behind the camera
    test = occ.compute(targets, union_mask=False)
    labels = occ.read_labels(test)
    counter = ClaimedCounts(device, occ)
    tables = counter.tables(test)
    painted = test.boxes.read(device.queue)
    assert tables.n_targets == n_targets

    P = 400
    owner = rng.integers(0, n_targets + 1, P)  # n_targets: a candidate
    centre = np.vstack([targets, [[3.0, 3.0, 0.0]]])[owner]
    particles = centre + np.column_stack([rng.normal(0, 0.3, (P, 2)), np.zeros(P)])
    particles[:4, :2] = [[-3.0, 3.0], [9.0, 9.0], [0.3, 0.3], [6.5, 3.0]]
    boxes = BoxProjector(device, cams).project(particles)
    projected = boxes.read(device.queue)
    pairs = rng.random((n_targets, n_targets)) < 0.6
    claimed, nearer, cells = counter.counts(tables, boxes, owner, counted_targets(owner, pairs, n_targets))

    hyp_cells = raster_cells(projected["regions"], downscale)
    windows = raster_cells(painted["regions"], downscale)
    want_area = np.clip(hyp_cells[..., 2:], 0, [occ.cells_x, occ.cells_y]) - hyp_cells[..., :2]
    np.testing.assert_array_equal(cells, np.maximum(want_area[..., 0], 0) * np.maximum(want_area[..., 1], 0))
    for got, depth in ((claimed, None), (nearer, projected["distance"])):
        want = claimed_fraction(labels, hyp_cells, owner, windows, depth, painted["distance"], pairs)
        np.testing.assert_array_equal(np.where(cells > 0, got / np.maximum(cells, 1), 0.0), want)
    if n_targets >= 5:
        assert claimed.max() > 20 and np.any(nearer < claimed) and np.any(nearer > 0)


def test_device_observer_visible_beside_is_the_visible_fraction_of_a_joint_test(device, rng):
    """A box's visibility from the raster of the others alone equals its visible fraction in the
    occlusion test of the others and itself, for boxes among them, behind a camera, outside the
    images, and with no others."""
    from mhtrack.camera import Camera
    from mhtrack.config import from_dict
    from mhtrack.pipeline import DeviceObserver, FrameProcessor

    cams = [Camera.look_at(f"c{i}", pos, (3, 3, 0.8), (161, 117), 85)
            for i, pos in enumerate([(0.2, 0.2, 2.9), (5.8, 0.2, 2.9), (5.8, 5.8, 2.9)])]
    cfg = from_dict({"flow": {"enabled": False}, "occlusion": {"downscale": 3}})
    observer = DeviceObserver(FrameProcessor(device, cams, cfg), 0.04, np.array([True, True, False]))
    others = np.column_stack([rng.uniform(2.0, 4.0, (5, 2)), np.zeros(5)])
    boxes = np.column_stack([rng.uniform(1.5, 4.5, (30, 2)), np.zeros(30)])
    boxes[:3, :2] = [[-1.0, -1.0], [30.0, -30.0], [0.6, 5.4]]  # behind camera 0; outside every image
    for near in (others, others[:0]):
        got = observer.visible_beside(boxes, near)
        want = np.array([observer.visible_fraction(np.vstack([near, b[None]]))[-1] for b in boxes])
        np.testing.assert_allclose(got, want, atol=1e-6)
        assert np.all(got[:, 2] == 0) and np.all(got[1] == 0) and got[0, 0] == 0  # camera 2 not usable
    assert np.all(got[2:, :2].max(axis=1) == 1)  # alone
    got = observer.visible_beside(boxes, others)
    assert np.any((got[:, :2] > 0.05) & (got[:, :2] < 0.95))
