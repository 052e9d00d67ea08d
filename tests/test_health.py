"""Freshness and health in every interface (issue 25, part 1): each snapshot's capture and
publication times, validity and health; the heartbeat; the deadline."""

import pytest

from mhtrack.config import from_dict
from mhtrack.health import Health, camera_state, engine_health
from mhtrack.replay import ReplayEngine
from mhtrack.sources import STOPPED_AFTER, FolderSource
from server_helpers import FakeEngine, make_scene, record_fake


def test_health_names_every_condition_that_makes_positions_unreliable():
    assert Health().ok and Health().to_dict() == {
        "ok": True, "problems": [], "cameras": {}, "background_updating": [], "detection_paused": [],
        "lag_ms": 0.0, "deadline_missed": False, "expired": False, "state": "running"}
    # a background model being rebuilt alone leaves the positions usable: its views detect again
    assert Health(cameras={"cam0": "up"}, background_updating=("cam0",)).ok
    bad = Health(cameras={"cam0": "up", "cam1": "lagging", "cam2": "stopped"}, detection_paused=("cam2",),
                 lag_ms=700.0, lag_limit_ms=500.0, deadline_missed=True, expired=True, state="standby",
                 notes=("a replay",))
    assert not bad.ok
    assert bad.problems == ("camera cam1 lagging", "camera cam2 stopped", "detection paused in cam2",
                            "processing lag 700 ms, over 500 ms", "deadline missed: no frame set processed in time",
                            "positions expired: older than their lifespan", "tracker standby: positions not updated",
                            "a replay")
    assert [camera_state(n, 5) for n in (0, 1, 4, 5, 9)] == ["up", "lagging", "lagging", "stopped", "stopped"]
    cams = ("cam0", "cam1")
    assert engine_health(cams, ["up", "up"], [1], [True, False], True) == Health(
        cameras={"cam0": "up", "cam1": "up"}, background_updating=("cam1",), detection_paused=("cam1",))
    assert engine_health(cams, ["up", "up"], [], None, False).detection_paused == cams  # detection off


def test_a_camera_that_stops_is_lagging_then_stopped_then_up_again(tmp_path):
    make_scene(tmp_path, 12, 25.0, n_targets=1, size=(64, 48))
    for i in range(3, 3 + STOPPED_AFTER + 1):
        (tmp_path / "cam1" / f"{i:06d}.png").unlink()
    source = FolderSource(tmp_path)
    states = []
    for i in range(12):
        source.read(i)
        states.append(source.camera_states())
    assert [s[0] for s in states] == ["up"] * 12
    assert [s[1] for s in states] == (["up"] * 3 + ["lagging"] * (STOPPED_AFTER - 1) + ["stopped"] * 2
                                      + ["up"] * (12 - 4 - STOPPED_AFTER))


@pytest.mark.slow
def test_the_tracker_reports_a_stopped_camera_and_its_view_out_of_detection(tmp_path):
    from mhtrack.pipeline import TrackerEngine
    make_scene(tmp_path, 12, 25.0, n_targets=2, size=(96, 72))
    for i in range(3, 12):
        (tmp_path / "cam1" / f"{i:06d}.png").unlink()
    cfg = from_dict({"flow": {"enabled": False}, "lighting": {"enabled": False},
                     "tracker": {"particle_budget": 200, "min_views": 1}})
    engine = TrackerEngine(FolderSource(tmp_path), cfg)
    health = [engine.step().health for _ in range(12)]
    assert all(h.ok and h.cameras == {"cam0": "up", "cam1": "up"} for h in health[:3])
    for h in health[3:]:
        assert not h.ok and h.detection_paused == ("cam1",)
    assert [h.cameras["cam1"] for h in health[3:]] == ["lagging"] * (STOPPED_AFTER - 1) + ["stopped"] * 5
    assert "camera cam1 stopped" in health[-1].problems


def test_a_replay_is_never_ok(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(fps=50.0), 3)
    health = ReplayEngine(tmp_path / "run").step().health
    assert not health.ok and health.problems == ("replay of a recording: the positions are not of the room now",)
