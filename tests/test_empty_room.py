"""The empty room's first background (mhtrack.robustness.empty_room): surface points against the
cameras' own projection, the views' disagreement and the restored background against the
simulator's exact labels and its rendering of the same room without the people."""

import dataclasses

import numpy as np
import pytest

from mhtrack.camera import Camera
from mhtrack.pipeline import tile_shares
from mhtrack.robustness import empty_room as er
from mhtrack.tracking.detection import silhouette_strips

ROOM = (6.0, 5.0, 3.0)


def _camera(position, target, res=(97, 61)):
    return Camera.look_at("c", position, target, res, 80.0)


@pytest.mark.parametrize("room", [ROOM, None])
def test_surface_points_lie_on_the_room_and_project_back_to_their_pixels(room):
    cam = _camera((0.3, 0.2, 2.7), (4.0, 3.5, 1.0))
    # a distorted lens: the rays must undo it
    cam = dataclasses.replace(cam, dist=np.array([-0.08, 0.01, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0]))
    points, hit = er.surface_points(cam, room)
    assert points.shape == (61, 97, 3) and hit.shape == (61, 97)
    assert 0.3 < hit.mean() < 1.0  # the walls (or the floor only) from below the ceiling
    ys, xs = np.nonzero(hit)
    px, front = cam.project(points[hit])
    assert front.all()
    np.testing.assert_allclose(px, np.column_stack([xs, ys]), atol=1e-5)
    p = points[hit]
    if room is None:
        np.testing.assert_allclose(p[:, 2], 0.0, atol=1e-9)
        return
    size = np.array(room)
    # on the floor or a wall (a point of the box's boundary on a ray from inside is where the
    # ray leaves it), never on the ceiling
    to_face = np.column_stack([p[:, 2], p[:, 0], size[0] - p[:, 0], p[:, 1], size[1] - p[:, 1]])
    assert np.all(to_face >= -1e-6) and np.all(np.abs(to_face).min(axis=1) < 1e-6)
    assert np.all(p[:, 2] < size[2] - 1e-6)


def test_surface_maps_send_each_sampled_pixel_to_the_same_surface_point_in_the_other_view():
    cams = [_camera((0.3, 0.2, 2.7), (4.0, 3.5, 0.5), res=(701, 433)),
            _camera((5.6, 4.7, 2.9), (2.0, 1.5, 0.5), res=(701, 433))]
    maps = er.SurfaceMaps(cams, ROOM)
    assert maps.stride == 701 // er.SAMPLED_WIDTH == 2
    points, hit = er.surface_points(cams[0], ROOM, maps.stride)
    mx, my, seen = maps.maps[0, 1]
    assert mx.shape == hit.shape == (217, 351) and 0.2 < seen.mean() < hit.mean()
    # where camera 1 sees camera 0's surface point, its own ray through that pixel meets the room there
    theirs, their_hit = er.surface_at(cams[1], np.stack([mx, my], axis=-1)[seen], ROOM)
    assert their_hit.all()
    np.testing.assert_allclose(theirs, points[seen], atol=1e-4)  # float32 maps: 0.1 mm
    assert np.all(mx[~seen] == -1) and np.all(my[~seen] == -1)


def test_tile_shares_are_the_mean_of_each_tile():
    rng = np.random.default_rng(4)
    masks = rng.random((2, 23, 37)) < 0.3
    block = 5
    got = tile_shares(masks, block)
    assert got.shape == (2, 5, 8)
    for c in range(2):
        for i in range(5):
            for j in range(8):
                tile = masks[c, i * block:(i + 1) * block, j * block:(j + 1) * block]
                assert got[c, i, j] == pytest.approx(tile.mean(), abs=1e-6)


def test_mask_fill_counts_the_set_pixels_in_the_silhouettes():
    rng = np.random.default_rng(5)
    cams = [_camera((0.2, 0.2, 2.8), (3, 2.5, 0.8)), _camera((5.8, 4.8, 3.2), (3, 2.5, 0.8))]
    masks = rng.random((2, 61, 97)) < 0.4
    positions = np.column_stack([rng.uniform(1, 5, 7), rng.uniform(1, 4, 7), np.zeros(7)])
    box = (0.5, 0.5, 1.75)
    fill, in_view = er.MaskFill(masks, cams, box).occupancy(positions)
    for m, cam in enumerate(cams):
        rects, whole = silhouette_strips(cam, positions, box, 6)
        np.testing.assert_array_equal(in_view[:, m], whole)
        for n in range(len(positions)):
            inside = np.zeros(masks.shape[1:], bool)
            for x0, y0, x1, y1 in rects[n]:
                inside[y0:max(y1, y0), x0:max(x1, x0)] = True
            expected = masks[m][inside].mean() if inside.any() else 0.0
            assert fill[n, m] == pytest.approx(expected, abs=1e-9)


def _room_scene(people: bool):
    from mhtrack.simulator.scenario import from_dict
    cams = [{"name": f"cam{i}", "resolution": [224, 144], "position": p, "look_at": [3.0, 2.5, 0.8],
             "hfov_deg": 80.0}
            for i, p in enumerate([[0.1, 0.1, 2.9], [5.9, 0.1, 2.7], [5.9, 4.9, 2.9], [0.1, 4.9, 2.8]])]
    targets = [{"id": 1, "shirt": [200, 40, 40], "trousers": [40, 40, 140], "height": 1.75, "path": [[0, 2.2, 2.0]]},
               {"id": 2, "shirt": [40, 160, 60], "trousers": [60, 60, 60], "height": 1.7, "path": [[0, 3.9, 3.1]]}]
    return from_dict({"scenario": {"name": "room", "frames": 1, "fps": 25, "seed": 2, "noise_gain": 1.0},
                      "room": {"size": list(ROOM), "tracking_area": [0.5, 0.5, 5.5, 4.5], "furniture": False},
                      "camera": cams, "light": [{"position": [3.0, 2.5, 2.95], "schedule": [[0, 1.0]]}],
                      "target": targets if people else []})


@pytest.fixture(scope="module")
def room_frames():
    """The first frame set of a room with two people standing, its labels, the same room rendered
    without them, and the cameras."""
    from mhtrack.simulator.render import Renderer
    with_people, empty = _room_scene(True), _room_scene(False)
    with Renderer(with_people) as r:
        fs = r.render(0, labels=True)
        cameras = r.cameras
    with Renderer(empty) as r:
        bare = r.render(0)
    return np.stack(fs.images), np.stack(fs.labels), np.stack(bare.images), cameras


@pytest.mark.render
def test_the_views_disagree_on_the_people_not_on_the_floor(room_frames):
    frames, labels, _, cameras = room_frames
    differs, _ = er.disagreement(frames, er.SurfaceMaps(cameras, ROOM))
    person = labels > 0
    seen = np.stack([er.surface_points(c, ROOM)[1] for c in cameras])
    # the people's pixels whose surface point another view sees: most disagree
    assert differs[person & seen].mean() > 0.8
    # elsewhere the views agree, but where the others' rays to a surface point pass through a
    # person (the patches the map explains away) and at a few edge pixels
    assert differs[~person & seen].mean() < 0.04


@pytest.mark.render
def test_the_empty_room_restores_what_the_people_hide(room_frames):
    frames, labels, bare, cameras = room_frames
    maps = er.SurfaceMaps(cameras, ROOM)
    differs, gains = er.disagreement(frames, maps)
    positions = np.array([[2.2, 2.0, 0.0], [3.9, 3.1, 0.0]])
    people = er.person_masks(cameras, positions, (0.5, 0.5, 1.75), *frames.shape[1:3], margin_px=4)
    background, replaced = er.empty_room(frames, maps, differs, gains, people)
    person = labels > 0
    assert replaced[person].mean() > 0.65  # not where the two people hide each other
    assert not replaced[~people].any()
    error_before = np.abs(frames.astype(int) - bare).max(axis=-1)[replaced & person]
    error_after = np.abs(background.astype(int) - bare).max(axis=-1)[replaced & person]
    assert np.median(error_before) > 40
    assert np.median(error_after) < 12
    np.testing.assert_array_equal(background[~replaced], frames[~replaced])


@pytest.mark.render
def test_first_background_finds_the_people_standing_and_starts_the_model_without_them(room_frames, device):
    from mhtrack.config import from_dict
    from mhtrack.pipeline import FrameProcessor
    from mhtrack.tracking.detection import floor_grid, grid_shape
    frames, labels, bare, cameras = room_frames
    cfg = from_dict({"flow": {"enabled": False}})
    processor = FrameProcessor(device, cameras, cfg)
    processor.process(frames, {})
    area, step = (0.5, 0.5, 5.5, 4.5), cfg.detector.grid_step
    found = er.first_background(processor, frames, er.SurfaceMaps(cameras, ROOM), floor_grid(area, step),
                                grid_shape(area, step), cfg.detector, cfg.tracker.box_size, cfg.background.freeze_margin_px)
    truth = np.array([[2.2, 2.0], [3.9, 3.1]])
    assert len(found) == 2
    assert np.all(np.linalg.norm(found[:, None, :2] - truth[None], axis=2).min(axis=0) < 0.2)
    # the next frame set, the same: the people are foreground, the floor and walls are not
    processor.process(frames, {})
    mask = processor.bgsub.read_mask() == 255
    person = labels > 0
    assert mask[person].mean() > 0.6
    assert mask[~person].mean() < 0.01


@pytest.mark.render
def test_a_map_of_other_masks_leaves_the_frame_sets_map_as_it_was(room_frames, device):
    from mhtrack.config import from_dict
    from mhtrack.pipeline import FrameProcessor
    from mhtrack.tracking.detection import floor_grid
    frames, labels, _, cameras = room_frames
    cfg = from_dict({"flow": {"enabled": False}})
    cells, views = floor_grid((0.5, 0.5, 5.5, 4.5), cfg.detector.grid_step), np.ones(len(cameras), bool)
    masks = np.random.default_rng(6).random(labels.shape) < 0.2
    maps = []
    for other in (False, True):
        processor = FrameProcessor(device, cameras, cfg)
        processor.process(frames, {})
        processor.occupancy_map(cells, views, iterations=3)
        if other:
            processor.occupancy_map(cells, views, foreground=masks, iterations=20)
        maps.append(processor.occupancy_map(cells, views, iterations=3))
    np.testing.assert_array_equal(maps[1], maps[0])
