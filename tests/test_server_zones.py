"""Zones: geometry against OpenCV's pointPolygonTest, events along known paths."""

import math

import cv2
import numpy as np
import pytest

from mhtrack.config import ConfigError, from_dict
from mhtrack.server.zones import Zone, ZoneError, ZoneMonitor
from mhtrack.snapshot import TargetState

pytestmark = pytest.mark.server


def _random_polygon(rng, n):
    """A star-shaped (simple, possibly concave) polygon around a random centre."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(0.3, 2.0, n)
    c = rng.uniform(1, 5, 2)
    return [(float(c[0] + r * math.cos(a)), float(c[1] + r * math.sin(a))) for a, r in zip(angles, radii)]


def test_inside_and_distance_agree_with_opencv(rng):
    for n in (3, 4, 7, 12):
        poly = _random_polygon(rng, n)
        zone = Zone("z", tuple(poly), 0.5)
        contour = np.array(poly, dtype=np.float32).reshape(-1, 1, 2)
        for x, y in rng.uniform(-1, 7, (300, 2)):
            signed = cv2.pointPolygonTest(contour, (float(x), float(y)), True)  # > 0 inside
            if abs(signed) < 1e-4:
                continue  # on the border: float32 contour vs float64 geometry
            assert zone.contains(x, y) == (signed > 0), (poly, x, y)
            assert zone.distance(x, y) == pytest.approx(max(0.0, -signed), abs=1e-4)
            assert zone.relevant(x, y) == (max(0.0, -signed) <= 0.5)


def test_border_points_are_inside():
    zone = Zone("sq", ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))
    assert zone.contains(0.5, 0.0) and zone.contains(1.0, 1.0) and zone.contains(0.0, 0.3)
    assert not zone.contains(1.0001, 0.5)


def _walk(monitor, xs, target_id=1, y=0.5):
    events = []
    for frame, x in enumerate(xs):
        events += monitor.update(frame, [TargetState(target_id, (float(x), y, 0.0))])
    return events


def test_enter_leave_and_intrusion_along_a_path():
    robot = Zone("robot", ((2.0, 0.0), (3.0, 0.0), (3.0, 1.0), (2.0, 1.0)), safety_distance=0.5)
    monitor = ZoneMonitor([robot])
    xs = np.arange(0.0, 5.01, 0.1)  # walks along y = 0.5 through the zone: inside for 2 <= x <= 3
    events = _walk(monitor, xs)
    frames = {(e["type"]): e["frame"] for e in events}
    first_inside = int(np.argmax(xs >= 2.0 - 1e-9))
    first_outside = int(np.argmax(xs > 3.0 + 1e-9))
    first_near = int(np.argmax(xs >= 1.5 - 1e-9))
    first_far = int(np.argmax(xs > 3.5 + 1e-9))
    assert frames == {"zone_enter": first_inside, "zone_leave": first_outside, "intrusion": first_near,
                      "intrusion_cleared": first_far}
    intrusion = next(e for e in events if e["type"] == "intrusion")
    assert intrusion["distance"] == pytest.approx(2.0 - xs[first_near], abs=1e-4) and intrusion["zone"] == "robot"
    assert monitor.intruding() == []


def test_a_target_that_vanishes_inside_is_reported_gone():
    monitor = ZoneMonitor([Zone("robot", ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)), 0.3)])
    assert [e["type"] for e in monitor.update(0, [TargetState(4, (0.5, 0.5, 0.0))])] == ["zone_enter", "intrusion"]
    assert monitor.intruding() == [("robot", 4)]
    gone = monitor.update(1, [])
    assert {(e["type"], e["reason"], e["id"]) for e in gone} == {("zone_leave", "target_gone", 4),
                                                                 ("intrusion_cleared", "target_gone", 4)}
    assert monitor.update(2, []) == []


def test_plain_zone_raises_no_intrusion():
    monitor = ZoneMonitor([Zone("desk", ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)))])
    assert [e["type"] for e in _walk(monitor, [-1.0, 0.2, 0.3, 2.0], y=0.2)] == ["zone_enter", "zone_leave"]


@pytest.mark.parametrize("data, message", [
    ({"name": "a", "polygon": [[0, 0], [1, 0]]}, "at least 3"),
    ({"name": "", "polygon": [[0, 0], [1, 0], [1, 1]]}, "non-empty string"),
    ({"name": "a", "polygon": [[0, 0], [1, "x"], [1, 1]]}, "polygon must be"),
    ({"name": "a", "polygon": [[0, 0], [1, 0], [1, 1]], "safety_distance": -1}, "safety_distance must be"),
    ({"name": "a", "polygon": [[0, 0], [1, 0], [1, 1]], "radius": 1}, "unknown key"),
    ([1, 2], "must be an object"),
])
def test_bad_zones_are_refused(data, message):
    with pytest.raises(ZoneError, match=message):
        Zone.from_json(data)


def test_zones_from_the_config():
    cfg = from_dict({"server": {"zone": [{"name": "cell", "polygon": [0, 0, 2, 0, 2, 1], "safety_distance": 0.4}]}})
    zone = Zone.from_config(cfg.server.zone[0])
    assert zone.polygon == ((0, 0), (2, 0), (2, 1)) and zone.safety_distance == 0.4
    with pytest.raises(ConfigError, match="server.zone.0..polygon: needs x, y pairs"):
        from_dict({"server": {"zone": [{"name": "c", "polygon": [0, 0, 1, 0, 1]}]}})
    with pytest.raises(ConfigError, match="defined twice"):
        from_dict({"server": {"zone": [{"name": "c", "polygon": [0, 0, 1, 0, 1, 1]},
                                       {"name": "c", "polygon": [0, 0, 1, 0, 1, 1]}]}})
