"""The occupancy map's kernels against the numpy reference of the paper's equations, at awkward
sizes, and its known answer on a rig: people's boxes explain the views, phantoms do not."""

import numpy as np
import pytest

from mhtrack.camera import Camera
from mhtrack.ops.occupancy import Occupancy
from mhtrack.ops.pom import OccupancyMap, PomParams, block_strips, corner_lists
from mhtrack.tracking.detection import filled_in_view, floor_grid, silhouette_strips
from reference.pom import block_foreground, cell_regions, pom

BOX = (0.4, 0.4, 1.8)


def random_strips(rng, cams, cells, n_strips, h, w):
    """Strips inside, straddling the borders, outside, empty (a cell behind a camera), with the
    strips of one cell in disjoint row bands as silhouettes have them."""
    bands = np.sort(rng.integers(-h // 3, h + h // 3, (cams, cells, n_strips + 1)), axis=-1)
    x0 = rng.integers(-w // 3, w, (cams, cells, n_strips))
    x1 = x0 + rng.integers(-2, w // 2 + 2, (cams, cells, n_strips))
    strips = np.stack([x0, bands[..., :-1], x1, bands[..., 1:]], -1)
    strips[:, ::7] = 0                      # cells seen by no camera
    strips[0, 1::5] = 0                     # cells behind the first camera only
    return strips.astype(np.int32)


def random_foreground(rng, cams, h, w, kind):
    if kind == "empty":
        return np.zeros((cams, h, w))
    if kind == "full":
        return np.ones((cams, h, w))
    if kind == "binary":
        return (rng.random((cams, h, w)) < 0.3).astype(float)
    return np.clip(rng.random((cams, h, w)) * 1.6 - 0.4, 0, 1)


def test_corner_lists_rebuild_the_strip_counts(rng):
    cams, cells, n_strips, h, w = 3, 17, 4, 13, 19
    strips = random_strips(rng, cams, cells, n_strips, h, w)
    start, cell = corner_lists(strips, h, w)
    assert start[0] == 0 and start[-1] == len(cell) and np.all(np.diff(start) >= 0)
    diff = np.zeros(cams * h * w)
    np.add.at(diff, np.repeat(np.arange(cams * h * w), np.diff(start)), np.sign(cell))
    counts = diff.reshape(cams, h, w).cumsum(axis=2).cumsum(axis=1)
    np.testing.assert_array_equal(counts, cell_regions(strips, h, w).sum(axis=1))
    weights = rng.random(cells)
    diff = np.zeros(cams * h * w)
    np.add.at(diff, np.repeat(np.arange(cams * h * w), np.diff(start)), np.sign(cell) * weights[np.abs(cell) - 1])
    weighted = diff.reshape(cams, h, w).cumsum(axis=2).cumsum(axis=1)
    np.testing.assert_allclose(weighted, np.einsum("k,mkhw->mhw", weights, cell_regions(strips, h, w)),
                               atol=1e-12)


@pytest.mark.parametrize("block", [1, 3, 4, 7])
def test_block_strips_cover_the_silhouette_and_stay_disjoint(block):
    """Silhouette strips in tiles: each strip's tiles hold all its pixels but those within half a
    tile of its band's top or bottom (band edges are rounded to the nearest tile row, so that the
    strips of one cell share no tile: the map multiplies a cell's absence once per pixel)."""
    cams = corner_rig(301, 187)
    cells = floor_grid((0.3, 0.4, 3.7, 3.6), 0.37)
    h, w = -(-187 // block), -(-301 // block)
    for cam in cams:
        full = silhouette_strips(cam, cells, BOX, 5)[0]
        tiles = block_strips(full, block, h, w)
        for k in range(len(cells)):
            covered = np.zeros((h, w), int)
            for x0, y0, x1, y1 in tiles[k]:
                covered[y0:y1, x0:x1] += 1
            assert covered.max() <= 1
            for (x0, y0, x1, y1), (u0, v0, u1, v1) in zip(full[k], tiles[k]):
                rows = np.arange(y0, y1)
                rows = rows[(rows + 0.5 >= y0 + block / 2) & (rows + 0.5 <= y1 - block / 2)]
                if x1 <= x0 or not len(rows):
                    continue
                assert u0 * block <= x0 and u1 * block >= x1
                assert v0 * block <= rows.min() and v1 * block > rows.max()


@pytest.mark.parametrize("cams, H, W, block", [(1, 37, 29, 4), (3, 16, 16, 1), (2, 5, 7, 8), (8, 31, 45, 3)])
def test_block_foreground_matches_numpy(device, rng, cams, H, W, block):
    mask = rng.choice(np.array([0, 127, 255], np.uint8), size=(cams, H, W), p=[0.5, 0.2, 0.3])
    occ = Occupancy(device, cams, H, W)
    occ.integrate(mask)
    h, w = -(-H // block), -(-W // block)
    pom_map = OccupancyMap(device, np.zeros((cams, 1, 1, 4), np.int32), h, w)
    pom_map.foreground_from(occ.integral, H, W, block)
    np.testing.assert_allclose(pom_map.read_foreground(), block_foreground(mask, block), rtol=1e-6)
    with pytest.raises(ValueError, match="tiles"):
        pom_map.foreground_from(occ.integral, H + block, W, block)


@pytest.mark.parametrize("cams, cells, n_strips, h, w, kind", [
    (1, 23, 3, 17, 29, "soft"),
    (3, 41, 6, 23, 31, "binary"),
    (8, 19, 2, 11, 13, "soft"),
    (2, 30, 4, 19, 21, "empty"),
    (2, 30, 4, 19, 21, "full"),
    (1, 1, 1, 1, 1, "soft"),
])
@pytest.mark.parametrize("iterations", [1, 4, 12])
def test_iterations_match_the_reference(device, rng, cams, cells, n_strips, h, w, kind, iterations):
    strips = random_strips(rng, cams, cells, n_strips, h, w)
    foreground = random_foreground(rng, cams, h, w, kind)
    params = PomParams(prior=0.05, sigma=0.05, damping=0.5, noise=0.02)
    initial = rng.uniform(0.01, 0.9, cells)
    pom_map = OccupancyMap(device, strips, h, w, params)
    pom_map.set_foreground(foreground)
    q = pom_map.solve(max_iterations=iterations, tolerance=0.0, batch=5, initial=initial)
    assert pom_map.iterations == iterations
    expected = pom(foreground, strips, iterations, params.prior, params.sigma, params.damping,
                   params.noise, initial=initial)
    np.testing.assert_allclose(q, expected, rtol=2e-3, atol=2e-5)
    moved = np.abs(expected - initial) > 1e-3
    assert moved.any()  # the comparison is not of untouched initial values


def test_views_left_out_give_no_evidence(device, rng):
    cams, cells, h, w = 4, 25, 14, 18
    strips = random_strips(rng, cams, cells, 3, h, w)
    foreground = random_foreground(rng, cams, h, w, "soft")
    views = np.array([True, False, True, False])
    params = PomParams(prior=0.05, sigma=0.05, damping=0.5)
    pom_map = OccupancyMap(device, strips, h, w, params)
    pom_map.set_foreground(foreground)
    q = pom_map.solve(max_iterations=6, tolerance=0.0, views=views)
    expected = pom(foreground, strips, 6, params.prior, params.sigma, params.damping, params.noise, views=views)
    np.testing.assert_allclose(q, expected, rtol=2e-3, atol=2e-5)
    everything = pom(foreground, strips, 6, params.prior, params.sigma, params.damping, params.noise)
    assert np.abs(everything - expected).max() > 1e-2
    assert np.all(pom_map.solve(max_iterations=6, tolerance=0.0, views=np.zeros(cams, bool)) == np.float32(0.05))


def test_fixed_cells_keep_their_occupancy_and_explain_their_pixels(device, rng):
    cams, cells, h, w = 2, 12, 15, 17
    strips = random_strips(rng, cams, cells, 2, h, w)
    strips[:, 3] = strips[:, 4]             # cell 3 sees exactly what cell 4 sees
    foreground = cell_regions(strips, h, w)[:, 4].astype(float)
    fixed = np.zeros(cells, bool)
    fixed[4] = True
    initial = np.full(cells, 0.01)
    initial[4] = 0.999
    pom_map = OccupancyMap(device, strips, h, w, PomParams(prior=0.05, sigma=0.05, damping=0.5))
    pom_map.set_foreground(foreground)
    q = pom_map.solve(max_iterations=30, tolerance=0.0, initial=initial, fixed=fixed)
    assert q[4] == pytest.approx(0.999, abs=1e-6)
    assert q[3] < 0.06  # its pixels are explained by the known person: no evidence beyond the prior
    expected = pom(foreground, strips, 30, 0.05, 0.05, 0.5, PomParams().noise, initial=initial, fixed=fixed)
    np.testing.assert_allclose(q, expected, rtol=2e-3, atol=2e-5)
    free = pom_map.solve(max_iterations=30, tolerance=0.0)
    assert free[3] > 0.2 and free[4] > 0.2  # free, the two compete for the same pixels


def test_bad_arguments_are_refused(device):
    with pytest.raises(ValueError, match="strips"):
        OccupancyMap(device, np.zeros((2, 3, 4), np.int32), 5, 5)
    with pytest.raises(ValueError, match="tile"):
        OccupancyMap(device, np.zeros((1, 1, 1, 4), np.int32), 0, 5)
    with pytest.raises(ValueError, match="prior"):
        PomParams(prior=1.0)
    pom_map = OccupancyMap(device, np.zeros((1, 2, 1, 4), np.int32), 3, 3)
    with pytest.raises(ValueError, match="shape"):
        pom_map.set_foreground(np.zeros((1, 3, 4)))
    with pytest.raises(ValueError, match="finite"):
        pom_map.solve(initial=np.array([0.5, np.nan]))
    with pytest.raises(ValueError, match="views"):
        pom_map.solve(views=np.ones(2, bool))


def corner_rig(width=160, height=100):
    """Four cameras in the corners of a 4 x 4 m room, 2.8 m up, looking at its centre."""
    cams = []
    for i, (x, y) in enumerate([(0, 0), (4, 0), (4, 4), (0, 4)]):
        cams.append(Camera.look_at(f"c{i}", np.array([x, y, 2.8]), np.array([2.0, 2.0, 0.6]),
                                   (width, height), 80.0))
    return cams


def test_people_explain_the_views_and_phantoms_drop_out(device):
    """Masks drawn from the map's own model (the union of the people's boxes): the cells of the
    people end occupied, and the cells that the floor scan's rule would pass, where the people's
    view cones cross, do not."""
    cams = corner_rig()
    cells = floor_grid((0.5, 0.5, 3.5, 3.5), 0.1)
    people = np.array([[1.0, 1.05, 0], [1.0, 2.95, 0], [3.05, 1.95, 0], [2.05, 2.05, 0], [1.55, 1.95, 0]])
    strips = np.stack([silhouette_strips(c, cells, BOX, 4)[0] for c in cams])
    in_view = np.stack([silhouette_strips(c, cells, BOX, 4)[1] for c in cams], axis=1)
    truth = [int(np.argmin(np.linalg.norm(cells[:, :2] - p[:2], axis=1))) for p in people]
    regions = cell_regions(strips, 100, 160)
    foreground = regions[:, truth].any(axis=1).astype(float)
    area = np.maximum((strips[..., 2] - strips[..., 0]).clip(0) * (strips[..., 3] - strips[..., 1]).clip(0), 1)
    fill = np.einsum("mkhw,mhw->km", regions, foreground) / area.sum(axis=2).T
    far = np.min(np.linalg.norm(cells[:, None, :2] - people[None, :, :2], axis=2), axis=1) > 0.5
    phantoms = far & filled_in_view(fill, in_view, 0.4, 3)
    assert phantoms.any()  # the scan's rule alone passes cells where nobody stands
    pom_map = OccupancyMap(device, strips, 100, 160)
    pom_map.set_foreground(foreground)
    q = pom_map.solve(max_iterations=200, tolerance=1e-4)
    assert pom_map.iterations < 200
    assert np.all(q[truth] > 0.9)
    assert np.all(q[phantoms] < 0.1)
    others = np.ones(len(cells), bool)
    others[truth] = False
    assert np.all(q[others & far] < 0.5)
