"""Freshness and health in every interface (issue 25, part 1): each snapshot's capture and
publication times, validity and health; the heartbeat; the deadline."""

import dataclasses
import json
import time
import urllib.request

import pytest

from mhtrack.config import from_dict
from mhtrack.health import Health, camera_state, engine_health
from mhtrack.replay import ReplayEngine
from mhtrack.sources import STOPPED_AFTER, FolderSource
from server_helpers import FakeEngine, client, make_scene, next_targets, record_fake, running, wait_for

pytestmark = pytest.mark.server

DEADLINE_MS, HEARTBEAT_MS, LIFESPAN_MS = 300.0, 100.0, 250.0
CFG = from_dict({"server": {"deadline_ms": DEADLINE_MS, "heartbeat_ms": HEARTBEAT_MS, "lifespan_ms": LIFESPAN_MS}})
# how late a timed message may come on a shared, busy machine (s)
TOLERANCE_S = 0.3


def _dashboard(st) -> dict:
    port = st.server.http_address[1]
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=5) as answer:
        return json.loads(answer.read())


def _next_of(c, kind, timeout=2.0):
    """The next pushed message of ``kind`` ("heartbeat", or an event type), with when it came."""
    while True:
        msg = c.next_update(timeout)
        if msg["type"] == kind or (msg["type"] == "event" and msg["event"]["type"] == kind):
            return time.monotonic(), msg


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


def test_every_interface_carries_capture_publication_and_validity():
    start = time.time()
    with running(FakeEngine(fps=50.0), CFG) as st, client(st) as c:
        c.subscribe(fields=["id"])
        update = next_targets(c)
        answers = {"get_targets": c.request("get_targets"), "get_target": c.request("get_target", target=1),
                   "get_state": c.request("get_state"), "dashboard": _dashboard(st)["snapshot"]}
        _, beat = _next_of(c, "heartbeat")
    got_by = time.time()
    for where, msg in {"update": update, **answers}.items():
        assert start <= msg["capture_time"] <= msg["publish_time"] <= got_by, where
        assert msg["valid_until"] == pytest.approx(msg["capture_time"] + LIFESPAN_MS / 1e3, abs=1e-9), where
        assert msg["latency_ms"] == pytest.approx(1e3 * (msg["publish_time"] - msg["capture_time"]), abs=1e-3), where
        assert msg["health"]["ok"] and msg["health"]["lag_ms"] == pytest.approx(msg["latency_ms"], abs=1e-3), where
    for where in ("get_targets", "get_target", "get_state"):  # age: from the capture to the answer
        msg = answers[where]
        assert msg["age_ms"] >= msg["latency_ms"] and msg["age_ms"] <= 1e3 * (got_by - msg["capture_time"]), where
    assert beat["health"]["ok"] and beat["capture_time"] <= beat["time"] <= got_by
    assert beat["valid_until"] == pytest.approx(beat["capture_time"] + LIFESPAN_MS / 1e3, abs=1e-9)


def test_a_capture_time_the_engine_gives_is_kept_and_a_late_frame_set_is_not_ok():
    engine = FakeEngine(fps=50.0)
    original = engine.step
    engine.step = lambda: dataclasses.replace(original(), capture_time=time.time() - 1.0)  # 1 s old
    with running(engine, CFG) as st, client(st) as c:
        c.subscribe(fields=["id"])
        update = next_targets(c)
    assert update["latency_ms"] >= 1000.0 and update["valid_until"] < update["publish_time"]
    assert not update["health"]["ok"] and update["health"]["lag_ms"] == pytest.approx(update["latency_ms"], abs=1e-3)
    assert update["health"]["problems"][0].startswith("processing lag")


def test_a_stopped_camera_reaches_every_interface():
    engine = FakeEngine(fps=50.0)
    engine.health = Health(cameras={"cam0": "up", "cam1": "stopped"}, detection_paused=("cam1",))
    with running(engine, CFG) as st, client(st) as c:
        c.subscribe(fields=["id"])
        for msg in (next_targets(c), _next_of(c, "heartbeat")[1], c.request("get_state"), _dashboard(st)["state"]):
            assert not msg["health"]["ok"] and msg["health"]["cameras"] == {"cam0": "up", "cam1": "stopped"}
            assert msg["health"]["problems"] == ["camera cam1 stopped", "detection paused in cam1"]


def test_positions_past_their_lifespan_are_not_ok_before_the_deadline():
    engine = FakeEngine(fps=50.0)
    cfg = from_dict({"server": {"deadline_ms": 2000.0, "lifespan_ms": 150.0}})
    with running(engine, cfg) as st, client(st) as c:
        assert wait_for(lambda: c.request("get_state")["health"]["ok"])
        engine.gate.clear()  # the source delivers nothing from now on
        try:
            state = c.request("get_state")
            while state["age_ms"] <= 150.0:
                if state["age_ms"] < 140.0:
                    assert state["health"]["ok"], state
                time.sleep(0.01)
                state = c.request("get_state")
            assert not state["health"]["ok"] and state["health"]["expired"] and state["age_ms"] < 2000.0
            assert state["health"]["problems"] == ["positions expired: older than their lifespan"]
        finally:
            engine.gate.set()


def test_a_stopped_tracker_says_so_in_its_last_update_and_misses_no_deadline():
    with running(FakeEngine(fps=50.0), CFG) as st, client(st) as c:
        c.subscribe(fields=["id"])
        next_targets(c)
        c.request("stop")
        update = next_targets(c)
        while update["targets"]:  # frame sets published before the stop took effect
            update = next_targets(c)
        assert update["state"] == "stopped" and update["health"]["state"] == "stopped"
        assert "tracker stopped: positions not updated" in update["health"]["problems"]
        time.sleep(2 * DEADLINE_MS / 1e3)
        state = c.request("get_state")
        assert not state["health"]["ok"] and not state["health"]["deadline_missed"]
        assert "deadline_missed" not in [e["type"] for e in c.request("get_events")["events"]]


def test_heartbeats_come_without_targets_and_without_frames():
    with running(FakeEngine(n_targets=0, fps=50.0), CFG) as st, client(st) as c:
        c.subscribe(events=False)
        first, _ = _next_of(c, "heartbeat")
        beats = [_next_of(c, "heartbeat") for _ in range(10)]
    gaps = [b[0] - a[0] for a, b in zip([(first, None)] + beats, beats)]
    assert sum(gaps) / len(gaps) == pytest.approx(HEARTBEAT_MS / 1e3, abs=0.03)
    assert all(msg["health"]["ok"] and msg["frame"] >= 0 for _, msg in beats)
    # standby: no frame set ever processed, nothing new to say, and still a heartbeat each period
    with running(FakeEngine(fps=50.0), CFG, state="standby") as st, client(st) as c:
        c.subscribe()
        beats = [_next_of(c, "heartbeat") for _ in range(5)]
        assert c.request("get_events")["events"] == []  # no deadline while it does not run
    assert (beats[-1][0] - beats[0][0]) / 4 == pytest.approx(HEARTBEAT_MS / 1e3, abs=0.03)
    for _, msg in beats:
        assert msg["frame"] == -1 and msg["capture_time"] is None and msg["state"] == "standby"
        assert msg["health"]["problems"] == ["tracker standby: positions not updated", "no frame set processed yet"]


def test_a_stalled_source_misses_the_deadline_on_every_interface_until_frames_flow():
    engine = FakeEngine(fps=50.0)
    with running(engine, CFG) as st, client(st) as c:
        try:
            c.subscribe(fields=["id"])
            update = next_targets(c)
            last_frame, last_at = update["frame"], time.monotonic()
            assert update["health"]["ok"]
            engine.gate.clear()  # the source delivers nothing from now on
            while True:
                msg = c.next_update(timeout=2.0)
                got = time.monotonic()
                if msg["type"] == "targets":
                    last_frame, last_at = msg["frame"], got
                elif msg["type"] == "event" and msg["event"]["type"] == "deadline_missed":
                    missed, missed_at = msg["event"], got
                    break
            assert missed == {"type": "deadline_missed", "frame": last_frame, "deadline_ms": DEADLINE_MS}
            assert DEADLINE_MS / 1e3 - 0.05 <= missed_at - last_at <= DEADLINE_MS / 1e3 + TOLERANCE_S
            beats = [_next_of(c, "heartbeat") for _ in range(4)]
            assert beats[0][0] - missed_at < TOLERANCE_S  # at once: the health changed
            for _, beat in beats:  # the heartbeat goes on, not ok, with the last frame set's times
                assert beat["frame"] == last_frame and not beat["health"]["ok"]
                assert beat["health"]["deadline_missed"] and beat["age_ms"] > DEADLINE_MS
            assert (beats[-1][0] - beats[0][0]) / 3 == pytest.approx(HEARTBEAT_MS / 1e3, abs=0.05)
            for state in (c.request("get_state"), _dashboard(st)["state"]):
                assert not state["health"]["ok"] and state["health"]["deadline_missed"]
            dashboard = _dashboard(st)
            assert not dashboard["snapshot"]["health"]["ok"] and missed in dashboard["events"]
            assert c.request("get_targets")["health"]["deadline_missed"]
        finally:
            engine.gate.set()
        _, resumed = _next_of(c, "frames_resumed")
        assert resumed["event"]["frame"] == last_frame + 1 and resumed["event"]["stalled_ms"] > DEADLINE_MS
        # the frame set the stalled step returns counts as read before the stall, so too late;
        # the next is on time
        assert next_targets(c)["frame"] == last_frame + 1 and next_targets(c)["health"]["ok"]
        assert c.request("get_state")["health"]["ok"]
        kinds = [e["type"] for e in c.request("get_events")["events"]]
        assert kinds.count("deadline_missed") == 1 and kinds.count("frames_resumed") == 1
