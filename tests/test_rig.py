"""The rig drives the tracker: areas from the input, coverage counts and the warning at start."""

import numpy as np
import pytest

from mhtrack.camera import Camera
from mhtrack.config import from_dict, load_config
from mhtrack.rig import (DETECTION_INSET_M, PERSON_TOP_M, Areas, RigError, check_views, coverage, coverage_warning,
                         crossing_angles, crossing_warning, resolve_areas, room_tracking_area, seen_floor)


def _down(name, x, y, z=3.0, hfov=90.0):
    """A camera straight above (x, y) on a square image: at head height it sees |dx|, |dy| < z - 1.7."""
    return Camera.look_at(name, (x, y, z), (x, y, 0.0), (400, 400), hfov)


def test_coverage_of_a_camera_looking_straight_down_is_its_footprint_at_head_height():
    cam = _down("top", 3.0, 3.0)
    counts = coverage([cam, cam], (0.0, 0.0, 6.0, 6.0), step_m=0.1)
    xs = np.arange(0.05, 6.0, 0.1)
    half = 3.0 - PERSON_TOP_M
    near = np.abs(xs - 3.0)
    inside = (near < half - 0.02)[None, :] & (near < half - 0.02)[:, None]
    outside = (near > half + 0.02)[None, :] | (near > half + 0.02)[:, None]
    assert np.all(counts[inside] == 2) and np.all(counts[outside] == 0)


def test_seen_floor_is_where_two_footprints_overlap():
    half = 3.0 - PERSON_TOP_M
    area = seen_floor([_down("a", 2.0, 3.0), _down("b", 3.0, 3.0)])
    np.testing.assert_allclose(area, (3.0 - half, 3.0 - half, 2.0 + half, 3.0 + half), atol=0.11)
    with pytest.raises(RigError, match="no floor point is seen by 2"):
        seen_floor([_down("a", 0.0, 0.0), _down("b", 9.0, 0.0)])


def test_seen_floor_is_not_lost_to_a_camera_kilometres_away():
    """A calibration that puts a camera 1e30 m away once set the search grid's size, so that no
    cell was seen twice; that camera is now left for check_views to name."""
    cams = [_down("a", 2.0, 3.0), _down("b", 3.0, 3.0)]
    far = Camera("far", cams[0].K, None, cams[0].R, cams[0].t - cams[0].R @ [1e30, 0.0, 0.0], 400, 400)
    assert seen_floor(cams + [far]) == seen_floor(cams)


def test_check_views_refuses_calibrations_under_which_a_camera_cannot_watch_the_area():
    areas = Areas((1.0, 1.0, 4.0, 4.0), (1.25, 1.25, 3.75, 3.75), "the configuration")
    good = [_down("a", 2.0, 3.0), _down("b", 3.0, 3.0)]
    # a camera that sees part of the area passes, even a part between the area's sample points
    corner = Camera.look_at("corner", (0.0, 0.0, 3.0), (0.5, 0.5, 0.0), (400, 300), 40.0)
    check_views(good + [corner], areas)
    hall = Areas((0.0, 0.0, 300.0, 300.0), (1.0, 1.0, 299.0, 299.0), "the configuration")
    check_views([Camera.look_at("patch", (151.3, 150.4, 1.0), (151.5, 150.4, 0.0), (400, 300), 10.0)], hall)
    K, R, t = good[0].K, good[0].R, good[0].t
    tiny = K.copy()
    tiny[0, 0] = tiny[1, 1] = 1e-9
    bad = {"fx = fy = 1e-9": Camera("bad", tiny, None, R, t, 400, 400),
           "a camera 1e30 m away": Camera("bad", K, None, R, t * 1e30, 400, 400)}
    for why, cam in bad.items():
        with pytest.raises(RigError, match=r"camera bad: its calibration \(fx .* projects all of the tracking "
                                           r"area \[1.0, 1.0, 4.0, 4.0\] \(from the configuration\) into "
                                           r".* px² of its image"):
            check_views(good + [cam], areas)
            pytest.fail(why)
    up = Camera.look_at("bad", (2.0, 3.0, 3.0), (2.0, 3.0, 9.0), (400, 400), 90.0)
    with pytest.raises(RigError, match="camera bad: the tracking area .* lies wholly behind it"):
        check_views(good + [up], areas)
    away = Camera.look_at("bad", (2.5, 2.5, 3.0), (2.5, 30.0, 3.0), (400, 300), 30.0)
    with pytest.raises(RigError, match=r"camera bad: none of the tracking area .* falls in its 400x300 image"):
        check_views(good + [away], areas)


def test_areas_come_from_the_configuration_else_the_room_else_the_seen_floor():
    cams = [_down("a", 2.0, 3.0), _down("b", 3.0, 3.0)]
    given = resolve_areas((1.0, 1.0, 4.0, 4.0), (), (0.5, 0.5, 8.5, 6.5), cams)
    assert given.tracking == (1.0, 1.0, 4.0, 4.0) and given.origin == "the configuration"
    assert given.detection == pytest.approx((1.0 + DETECTION_INSET_M, 1.0 + DETECTION_INSET_M,
                                             4.0 - DETECTION_INSET_M, 4.0 - DETECTION_INSET_M))
    room = resolve_areas((), (), (0.5, 0.5, 8.5, 6.5), cams)
    assert room.tracking == (0.5, 0.5, 8.5, 6.5) and "scenario.toml" in room.origin
    assert room.detection == (0.75, 0.75, 8.25, 6.25)
    seen = resolve_areas((), (), None, cams)
    assert seen.tracking == seen_floor(cams) and "cameras see" in seen.origin
    with pytest.raises(RigError, match="inside the tracking area"):
        resolve_areas((), (0.0, 0.0, 9.0, 9.0), (0.5, 0.5, 8.5, 6.5), cams)


def test_the_room_is_read_beside_the_source(tmp_path):
    assert room_tracking_area(tmp_path) is None
    (tmp_path / "scenario.toml").write_text("[room]\nsize = [9.0, 7.0, 3.0]\ntracking_area = [0.5, 0.6, 8.5, 6.4]\n")
    assert room_tracking_area(tmp_path) == (0.5, 0.6, 8.5, 6.4)
    (tmp_path / "scenario.toml").write_text("[room]\ntracking_area = [3, 1, 2]\n")
    with pytest.raises(RigError, match="tracking_area"):
        room_tracking_area(tmp_path)


def test_coverage_warning_gives_the_share_seen_by_too_few_cameras():
    cams = [_down("a", 2.0, 3.0), _down("b", 3.0, 3.0)]
    half = 3.0 - PERSON_TOP_M
    both = (3.0 - half, 3.0 - half, 2.0 + half, 3.0 + half)
    assert coverage_warning(cams, both) is None
    # twice as wide: the half beyond camera b's footprint is seen by one camera or none
    wide = (both[0], both[1], both[2] + (both[2] - both[0]), both[3])
    text = coverage_warning(cams, wide)
    share = int(text.split("%")[0])
    assert 45 <= share <= 55 and "fewer than 2 of the 2 cameras" in text


def test_crossing_angles_against_the_angle_between_floor_directions(rng):
    """At each floor point two cameras see, the angle between the lines from the cameras' feet
    through it (arccos of the unit directions' |dot product|), the widest over the pairs; NaN where
    fewer than two see it."""
    cams = [Camera.look_at(f"c{i}", (x, y, 6.0), (2.0, 1.5, 0.0), (320, 240), 120.0)
            for i, (x, y) in enumerate(rng.uniform(-1.0, 5.0, (3, 2)))]
    area = (0.13, -0.4, 4.37, 3.31)
    widest = crossing_angles(cams, area, 0.2)
    x = np.arange(area[0] + 0.1, area[2], 0.2)
    y = np.arange(area[1] + 0.1, area[3], 0.2)
    seen = [coverage([c], area, 0.2) == 1 for c in cams]
    for j, yy in enumerate(y):
        for i, xx in enumerate(x):
            want = []
            for a in range(3):
                for b in range(a + 1, 3):
                    if seen[a][j, i] and seen[b][j, i]:
                        u, v = (np.array([xx, yy]) - cams[k].centre[:2] for k in (a, b))
                        cos = abs(u @ v) / np.linalg.norm(u) / np.linalg.norm(v)
                        want.append(np.degrees(np.arccos(min(cos, 1.0))))
            if want:
                assert widest[j, i] == pytest.approx(max(want), abs=1e-6)
            else:
                assert np.isnan(widest[j, i])
    assert np.isfinite(widest).mean() > 0.5


def test_crossing_warning_for_cameras_that_look_from_one_side_only():
    area = (1.0, 1.0, 5.0, 4.0)
    side_by_side = [Camera.look_at(n, (x, 0.1, 3.6), (3.0, 2.5, 0.0), (640, 400), 90.0)
                    for n, x in (("a", 2.7), ("b", 3.3))]
    text = crossing_warning(side_by_side, area)
    assert text is not None and "less than 20° apart" in text and int(text.split("%")[0]) > 50
    corners = [Camera.look_at(n, p, (3.0, 2.5, 0.0), (640, 400), 90.0)
               for n, p in (("a", (0.1, 0.1, 3.6)), ("b", (5.9, 0.1, 3.6)), ("c", (3.0, 4.9, 3.6)))]
    assert crossing_warning(corners, area) is None


def test_empty_areas_validate_and_given_ones_are_checked():
    assert load_config(None).areas.tracking_area == ()
    assert from_dict({"areas": {"tracking_area": [0, 0, 3, 3]}}).areas.detection_area == ()
    with pytest.raises(ValueError, match="inside areas.tracking_area"):
        from_dict({"areas": {"tracking_area": [0, 0, 3, 3], "detection_area": [0, 0, 4, 4]}})
    with pytest.raises(ValueError, match="4 values"):
        from_dict({"areas": {"tracking_area": [0, 0, 3]}})


@pytest.mark.render
def test_track_takes_the_room_from_the_input_and_warns_where_few_cameras_see(tmp_path, capsys):
    from mhtrack.apps import track
    from mhtrack.simulator.scenario import loads_scenario
    from mhtrack.simulator.writer import simulate
    from test_simulator import tiny
    # a 7 x 4 m room, two cameras watching its west half only
    text = tiny().replace("size = [4.0, 4.0, 3.0]", "size = [7.0, 4.0, 3.0]").replace(
        "tracking_area = [0.5, 0.5, 3.5, 3.5]", "tracking_area = [0.5, 0.5, 6.5, 3.5]")
    sim = simulate(loads_scenario(text), tmp_path / "sim", 3, progress=False)
    cfg = from_dict({"flow": {"enabled": False}, "lighting": {"enabled": False}})
    track.run(sim, cfg, tmp_path / "run", progress=False)
    err = capsys.readouterr().err
    assert "warning:" in err and "of the tracking area [0.5, 0.5, 6.5, 3.5] is seen whole by fewer than 2" in err
    ran = load_config(tmp_path / "run" / "config.toml").areas
    assert ran.tracking_area == (0.5, 0.5, 6.5, 3.5) and ran.detection_area == (0.75, 0.75, 6.25, 3.25)


def test_a_person_too_small_in_the_image_is_not_seen():
    """Far along the optical axis a person shrinks below MIN_PERSON_PX: that floor is not covered."""
    from mhtrack.rig import MIN_PERSON_PX
    cam = Camera.look_at("far", (0.0, 0.0, 3.0), (10.0, 0.0, 0.85), (200, 150), 60.0)
    f = cam.K[0, 0]
    x_limit = f * PERSON_TOP_M / MIN_PERSON_PX  # where a person stands MIN_PERSON_PX tall, roughly
    counts = coverage([cam], (1.0, -0.5, 3 * x_limit, 0.5), step_m=0.5)[0]
    xs = np.arange(1.25, 3 * x_limit, 0.5)
    assert counts[xs > 1.3 * x_limit].sum() == 0 and counts[(xs > 6) & (xs < 0.7 * x_limit)].all()
