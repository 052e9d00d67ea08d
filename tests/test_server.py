"""The target server over real sockets on 127.0.0.1: commands, errors, token, states, zones."""

import dataclasses
import json
import socket
import struct
import threading
import time
import urllib.error
import urllib.request

import pytest

from mhtrack.client import Client, ClientError
from mhtrack.config import Config, from_dict
from mhtrack.server import open_engine
from mhtrack.server.protocol import COMMANDS, COMMANDS_BY_ID
from mhtrack.snapshot import ONLINE_PARAMS, ONLINE_RANGES, TARGET_FIELDS, SourceError
from server_helpers import (FakeEngine, RawClient, client, fake_position, next_targets, record_fake, running,
                            wait_for)

pytestmark = pytest.mark.server


def _port(st):
    return st.server.tcp_address[1]


def _frame_at_least(client, n):
    return wait_for(lambda: client.request("get_state")["frame"] >= n)


def test_targets_are_the_engines(rng):
    fps = 50.0
    engine = FakeEngine(n_targets=4, fps=fps)
    with running(engine) as st, Client(port=_port(st)) as c:
        assert _frame_at_least(c, 3)
        for _ in range(3):
            got = c.request("get_targets")
            assert [t["id"] for t in got["targets"]] == [1, 2, 3, 4]
            for t in got["targets"]:
                assert t["position"] == pytest.approx(fake_position(t["id"], got["frame"], fps), abs=1e-9)
                assert set(t) == set(TARGET_FIELDS)
            ids = sorted(rng.choice([1, 2, 3, 4], size=2, replace=False).tolist())
            some = c.request(3, ids=ids, fields=["id", "velocity"])  # the numeric id of get_targets
            assert [t["id"] for t in some["targets"]] == ids and all(set(t) == {"id", "velocity"}
                                                                     for t in some["targets"])
        one = c.request("get_target", target=2, fields=["position"])
        assert one["target"]["position"] == pytest.approx(fake_position(2, one["frame"], fps), abs=1e-9)
        with pytest.raises(ClientError, match="not_found"):
            c.request("get_target", target=99)
        state = c.request("get_state")
        assert state["state"] == "running" and state["cameras"] == ["cam0", "cam1"]
        assert state["lighting"] == {"cam0": "good", "cam1": "good"} and state["background_update"] == "idle"
        assert state["timings_ms"] == {"bgsub": 1.5, "filters": 2.0} and state["source_fps"] == fps
        assert c.request("ping")["pong"] is True


def test_every_command_has_a_number_and_answers_by_it():
    assert sorted(c.id for c in COMMANDS.values()) == list(range(1, len(COMMANDS) + 1))
    engine = FakeEngine()
    with running(engine) as st, Client(port=_port(st)) as c:
        table = c.request("commands")["commands"]
        assert {row["name"]: row["id"] for row in table} == {n: cmd.id for n, cmd in COMMANDS.items()}
        assert c.request(COMMANDS["ping"].id)["pong"] is True
        assert c.request(COMMANDS["get_state"].id)["state"] == "running"
        assert set(c.request(COMMANDS["get_params"].id)) == set(ONLINE_PARAMS)
        assert COMMANDS_BY_ID[COMMANDS["standby"].id].control


BAD = [
    (b"{not json}\n", "bad_json", None),
    (b"\xff\xfe\x00garbage\n", "bad_json", None),
    (b"[1, 2, 3]\n", "bad_request", None),
    (b'"ping"\n', "bad_request", None),
    (b'{"id": 5}\n', "bad_request", 5),
    (b'{"id": 6, "cmd": 3.5}\n', "bad_request", 6),
    (b'{"id": 7, "cmd": ["ping"]}\n', "bad_request", 7),
    (b'{"id": {"a": 1}, "cmd": "ping"}\n', "bad_request", None),
    (b'{"id": 8, "cmd": "ping", "token": 12}\n', "bad_request", 8),
    (b'{"id": 9, "cmd": "teleport"}\n', "unknown_command", 9),
    (b'{"id": 10, "cmd": 999}\n', "unknown_command", 10),
    (b'{"id": 11, "cmd": "get_targets", "ids": "1,2"}\n', "bad_argument", 11),
    (b'{"id": 12, "cmd": "get_targets", "ids": [1, true]}\n', "bad_argument", 12),
    (b'{"id": 13, "cmd": "get_targets", "fields": ["id", "colour"]}\n', "bad_argument", 13),
    (b'{"id": 14, "cmd": "get_targets", "fields": []}\n', "bad_argument", 14),
    (b'{"id": 15, "cmd": "get_target"}\n', "bad_argument", 15),
    (b'{"id": 16, "cmd": "get_target", "target": true}\n', "bad_argument", 16),
    (b'{"id": 17, "cmd": "get_target", "target": 1.5}\n', "bad_argument", 17),
    (b'{"id": 18, "cmd": "subscribe", "every_ms": -5}\n', "bad_argument", 18),
    (b'{"id": 19, "cmd": "subscribe", "every_ms": "fast"}\n', "bad_argument", 19),
    (b'{"id": 20, "cmd": "subscribe", "events": 1}\n', "bad_argument", 20),
    (b'{"id": 21, "cmd": "ping", "verbose": true}\n', "bad_argument", 21),
    (b'{"id": 22, "cmd": "set_param", "token": "t", "key": "tracker.particle_budget"}\n', "bad_argument", 22),
    (b'{"id": 23, "cmd": "set_param", "token": "t", "key": "tracker.particle_budget", "value": -3}\n',
     "invalid_value", 23),
    (b'{"id": 24, "cmd": "set_param", "token": "t", "key": "tracker.particle_budget", "value": "many"}\n',
     "invalid_value", 24),
    (b'{"id": 25, "cmd": "set_param", "token": "t", "key": "tracker.box_size", "value": [1, 1, 1]}\n',
     "invalid_value", 25),
    (b'{"id": 26, "cmd": "set_param", "token": "t", "key": 7, "value": 1}\n', "bad_argument", 26),
    (b'{"id": 27, "cmd": "set_zone", "token": "t", "zone": {"name": "a", "polygon": [[0, 0]]}}\n',
     "invalid_value", 27),
    (b'{"id": 28, "cmd": "set_zone", "token": "t", "zone": "robot"}\n', "bad_argument", 28),
    (b'{"id": 29, "cmd": "remove_zone", "token": "t", "name": "nowhere"}\n', "not_found", 29),
    (b'{"id": 30, "cmd": "get_targets", "zone": "nowhere"}\n', "not_found", 30),
    (b'{"id": 31, "cmd": "unsubscribe", "sub": 42}\n', "not_found", 31),
    (b'{"id": 32, "cmd": "get_events", "since": "yesterday"}\n', "bad_argument", 32),
    (b'{"id": 33, "cmd": "get_target", "target": 1e400}\n', "bad_argument", 33),
    (b'{"id": "s", "cmd": "subscribe", "every_ms": NaN}\n', "bad_argument", "s"),
    (b"[" * 30000 + b"]" * 30000 + b"\n", "bad_json", None),
]


def test_bad_requests_get_error_answers_and_the_connection_survives():
    engine = FakeEngine()
    with running(engine, from_dict({"server": {"token": "t"}})) as st:  # the control lines carry it
        raw = RawClient(_port(st))
        for line, code, rid in BAD:
            raw.send(line)
            answer = raw.answer()
            assert answer["ok"] is False and answer["error"]["code"] == code, (line, answer)
            assert answer["id"] == rid and answer["error"]["message"]
        raw.send(b'\n   \n{"id": "after", "cmd": "ping"}\n')  # blank lines are ignored
        assert raw.answer() == {"id": "after", "ok": True, "result": raw_result_ping(raw)}
        raw.close()


def raw_result_ping(raw):
    return {"pong": True, "time": pytest.approx(time.time(), abs=30)}


HUGE = b"1" + b"0" * 400     # 10**400: beyond a float, so math.isfinite raised OverflowError
LONGEST = b"9" * 5000        # more digits than Python converts: json.loads raised ValueError
OUT_OF_RANGE = [  # (request, code, id): every integer of a request is 64-bit
    (b'{"id": 40, "cmd": "subscribe", "every_ms": %s}\n' % HUGE, "bad_argument", 40),
    (b'{"id": 41, "cmd": "get_target", "target": %s}\n' % HUGE, "bad_argument", 41),
    (b'{"id": 42, "cmd": "get_target", "target": %s}\n' % LONGEST, "bad_argument", 42),
    (b'{"id": 43, "cmd": "get_targets", "ids": [1, -%s]}\n' % LONGEST, "bad_argument", 43),
    (b'{"id": 44, "cmd": "get_events", "since": 9223372036854775808}\n', "bad_argument", 44),
    (b'{"id": 45, "cmd": "set_param", "key": "tracker.position_noise", "value": %s}\n' % HUGE,
     "bad_argument", 45),
    (b'{"id": 46, "cmd": "set_zone", "zone": {"name": "z", "polygon": [[0, 0], [%s, 0], [0, 1]]}}\n' % LONGEST,
     "bad_argument", 46),
    (b'{"id": "s", "cmd": %s}\n' % HUGE, "bad_argument", "s"),
    (b'{"id": %s, "cmd": "ping"}\n' % HUGE, "bad_request", None),   # the id itself cannot be echoed
    (b'{"id": %s, "cmd": "ping"}\n' % LONGEST, "bad_request", None),
    (b'%s\n' % LONGEST, "bad_request", None),
]


def test_huge_integers_are_bad_arguments_and_keep_the_id():
    with running(FakeEngine()) as st:
        raw = RawClient(_port(st))
        for line, code, rid in OUT_OF_RANGE:
            raw.send(line)
            answer = raw.answer()
            assert answer["ok"] is False and answer["error"]["code"] == code, (line[:60], answer)
            assert answer["id"] == rid, (line[:60], answer)
            assert len(answer["error"]["message"]) < 200 and "Error" not in answer["error"]["message"]
        raw.send(b'{"id": 47, "cmd": "get_events", "since": 9223372036854775807}\n')  # the largest is fine
        answer = raw.answer()
        assert answer["id"] == 47 and answer["ok"] is True and answer["result"]["events"] == []
        raw.close()


def test_an_internal_error_keeps_the_id_and_tells_no_exception_text():
    engine = FakeEngine()

    def broken():
        raise RuntimeError("secret detail of the server")

    engine.get_params = broken
    with running(engine) as st:
        raw = RawClient(_port(st))
        raw.send(b'{"id": 7, "cmd": "get_params"}\n')
        answer = raw.answer()
        assert answer["id"] == 7 and answer["error"]["code"] == "internal"
        assert "secret" not in answer["error"]["message"] and "RuntimeError" not in answer["error"]["message"]
        raw.send(b'{"id": 8, "cmd": "ping"}\n')  # the connection stays usable
        assert raw.answer()["ok"] is True
        raw.close()


def test_over_long_lines_are_refused_and_skipped():
    cfg = from_dict({"server": {"max_line_bytes": 1024}})
    with running(FakeEngine(), cfg) as st:
        raw = RawClient(_port(st))
        raw.send(b'{"id": 1, "cmd": "ping", "pad": "' + b"x" * 5000)  # no newline yet: refused early
        assert raw.answer()["error"]["code"] == "line_too_long"
        raw.send(b'x' * 3000 + b'"}\n{"id": 2, "cmd": "ping"}\n')  # the rest of it is skipped
        assert raw.answer()["id"] == 2
        raw.send(b'{"id": 3, "cmd": "ping", "pad": "' + b"y" * 1100 + b'"}\n{"id": 4, "cmd": "ping"}\n')
        assert raw.answer()["error"]["code"] == "line_too_long"
        assert raw.answer()["id"] == 4
        raw.close()


def test_control_commands_need_the_token():
    cfg = from_dict({"server": {"token": "s3cret"}})
    engine = FakeEngine()
    with running(engine, cfg) as st:
        port = _port(st)
        for token in (None, "wrong", "s3cre", "s3cret!", "\udcff"):  # the last not even UTF-8
            with Client(port=port, token=token) as c:
                for cmd, args in (("standby", {}), ("stop", {}), ("start", {}),
                                  ("set_param", {"key": "tracker.particle_budget", "value": 10}),
                                  ("set_zone", {"zone": {"name": "a", "polygon": [[0, 0], [1, 0], [1, 1]]}}),
                                  ("remove_zone", {"name": "a"})):
                    with pytest.raises(ClientError) as info:
                        c.request(cmd, **args)
                    assert info.value.code == "unauthorized", (token, cmd)
                assert c.request("get_state")["state"] == "running"  # reading needs no token
        assert engine.get_params()["tracker.particle_budget"] == 2000
        with Client(port=port, token="s3cret") as c:
            assert c.request("standby") == {"state": "standby", "previous": "running"}
            assert c.request("get_state")["state"] == "standby"
            assert c.request("set_param", key="tracker.particle_budget", value=10)["value"] == 10
            assert c.request("set_zone", zone={"name": "a", "polygon": [[0, 0], [1, 0], [1, 1]]})["name"] == "a"
            assert c.request("remove_zone", name="a") == {"removed": "a"}
        assert engine.get_params()["tracker.particle_budget"] == 10
        url = f"http://127.0.0.1:{st.server.http_address[1]}/api/command"

        def post(body):
            req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                         headers={"Content-Type": "application/json"})
            try:
                with urllib.request.urlopen(req, timeout=5) as r:
                    return r.status, json.loads(r.read())
            except urllib.error.HTTPError as err:
                return err.code, json.loads(err.read())

        status, answer = post({"id": 1, "cmd": "start"})
        assert status == 403 and answer["error"]["code"] == "unauthorized"
        status, answer = post({"id": 2, "cmd": "start", "token": "s3cret"})
        assert status == 200 and answer["result"]["state"] == "running"


def test_without_a_configured_token_control_needs_a_generated_one():
    """A server with [server] token blank is not open to whoever connects: it makes a token of its
    own (another each time), which control needs over TCP and HTTP; reading and subscribing do not."""
    engine = FakeEngine(fps=50.0)
    with running(engine) as st, running(FakeEngine()) as other:
        service = st.server.service
        assert service.token_generated and len(service.token) >= 40 and service.token != other.server.service.token
        with Client(port=_port(st)) as c:
            for token in (None, "", other.server.service.token):
                c.token = token
                with pytest.raises(ClientError, match="unauthorized"):
                    c.request("standby")
            sub = c.subscribe(fields=["id"], events=False)
            assert next_targets(c)["sub"] == sub
            assert c.request("get_targets")["targets"] and c.request("get_state")["state"] == "running"
        req = urllib.request.Request(f"http://127.0.0.1:{st.server.http_address[1]}/api/command", method="POST",
                                     data=b'{"cmd": "stop"}', headers={"Content-Type": "application/json"})
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(req, timeout=5)
        assert info.value.code == 403 and service.state == "running"
        with client(st) as c:
            assert c.request("standby")["state"] == "standby"


def test_set_param_runs_in_the_engine_thread_and_is_validated():
    engine = FakeEngine()
    calls = []
    original = engine.set_param

    def recording_set_param(key, value):
        calls.append(threading.get_ident())
        original(key, value)

    engine.set_param = recording_set_param
    with running(engine) as st, client(st) as c:
        assert _frame_at_least(c, 1)
        rules = [{"colour": "bad", "flow": "bad", "w_colour": 0.0, "w_flow": 0.0},
                 {"colour": "bad", "flow": "good", "w_colour": 0.0, "w_flow": 1.0},
                 {"colour": "good", "flow": "bad", "w_colour": 1.0, "w_flow": 0.0},
                 {"colour": "good", "flow": "good", "w_colour": 0.6, "w_flow": 0.4}]
        assert c.request("set_param", key="fusion.rule", value=rules)["value"] == rules
        assert c.request("set_param", key="tracker.penalty", value="hard")["value"] == "hard"
        with pytest.raises(ClientError) as info:
            c.request("set_param", key="occlusion.visibility_threshold", value=1.5)
        assert info.value.code == "invalid_value"
        assert info.value.message == "occlusion.visibility_threshold: must be in [0.0, 1.0], got 1.5"
        with pytest.raises(ClientError, match="not a parameter that may change online"):
            c.request("set_param", key="server.port", value=1)
        params = c.request("get_params")
        assert params["tracker.penalty"] == "hard" and params["fusion.rule"] == rules
        assert params["occlusion.visibility_threshold"] == Config().occlusion.visibility_threshold  # the bad value left it
    assert calls and all(t == engine.step_thread for t in calls)


def test_standby_stop_start_and_the_end_of_the_source():
    engine = FakeEngine(fps=50.0, frames=40)
    with running(engine) as st, client(st) as c:
        assert _frame_at_least(c, 5)
        c.request("standby")
        frame = c.request("get_state")["frame"]
        time.sleep(0.2)
        state = c.request("get_state")
        assert state["state"] == "standby" and state["frame"] == frame and state["fps"] == 0.0
        assert len(c.request("get_targets")["targets"]) == 3  # standby keeps the last targets
        c.request("start")
        assert wait_for(lambda: c.request("get_state")["frame"] > frame)
        c.request("stop")
        assert c.request("get_targets")["targets"] == []  # stop empties the list
        assert engine.resets == 0
        c.request("start")  # after a stop, the source starts again
        assert engine.resets == 1
        assert wait_for(lambda: c.request("get_state")["state"] == "stopped", timeout_s=5)
        state = c.request("get_state")
        assert state["reason"] == "source ended" and state["frame"] == 39
        kinds = [e["type"] for e in c.request("get_events")["events"]]
        assert kinds.count("source_ended") == 1 and "state" in kinds
        assert [e for e in c.request("get_events", since=39)["events"]] == []


def test_subscriptions_every_frame_throttled_and_filtered():
    fps = 50.0
    engine = FakeEngine(n_targets=3, fps=fps)
    with running(engine) as st, Client(port=_port(st)) as c:
        every = c.subscribe(ids=[2], fields=["id", "position"])
        slow = c.subscribe(every_ms=100, events=False)
        got = {every: [], slow: []}
        deadline = time.monotonic() + 5
        while len(got[slow]) < 6 and time.monotonic() < deadline:
            msg = c.next_update()
            if msg["type"] == "targets":
                got[msg["sub"]].append((time.monotonic(), msg))
        frames = [m["frame"] for _, m in got[every]]
        assert frames == list(range(frames[0], frames[0] + len(frames)))  # every frame, none missing
        for _, m in got[every]:
            assert m["targets"] == [{"id": 2, "position": pytest.approx(fake_position(2, m["frame"], fps))}]
            assert m["dropped"] == 0
        slow_frames = [m["frame"] for _, m in got[slow]]
        gaps = [b - a for a, b in zip(slow_frames, slow_frames[1:])]
        assert all(g >= 4 for g in gaps), gaps  # 100 ms at 50 fps: 5 frames (one of slack for jitter)
        assert len(got[every]) >= 4 * len(got[slow]) - 5
        assert c.request("unsubscribe") == {"removed": [every, slow]}
        time.sleep(0.1)
        c.pending.clear()
        c.request("ping")
        assert not [m for m in c.pending if m["type"] == "targets"]


def test_zone_events_reach_subscribers():
    fps, omega = 50.0, 2.0
    engine = FakeEngine(n_targets=1, fps=fps, omega=omega)  # target 1 circles (3, 3), radius 1 m, from 72 deg
    west = [[1.5, 2.0], [2.1, 2.0], [2.1, 4.0], [1.5, 4.0]]  # x <= 2.1: from about 154 to 206 deg
    with running(engine) as st, client(st) as c:
        c.request("set_zone", zone={"name": "west", "polygon": west, "safety_distance": 0.2})
        c.subscribe(fields=["id"], zone="west")
        events, in_zone = [], []
        deadline = time.monotonic() + 8
        while not any(e["type"] == "intrusion_cleared" for e in events) and time.monotonic() < deadline:
            msg = c.next_update()
            if msg["type"] == "event":
                events.append(msg["event"])
            elif msg["type"] == "targets":
                in_zone.append((msg["frame"], [t["id"] for t in msg["targets"]]))
        kinds = [e["type"] for e in events]
        assert kinds == ["intrusion", "zone_enter", "zone_leave", "intrusion_cleared"], kinds
        x = lambda f: fake_position(1, f, fps, omega)[0]  # noqa: E731
        by_kind = {e["type"]: e["frame"] for e in events}
        assert x(by_kind["zone_enter"]) <= 2.1 < x(by_kind["zone_enter"] - 1)
        assert x(by_kind["intrusion"]) <= 2.3 < x(by_kind["intrusion"] - 1)
        assert x(by_kind["zone_leave"]) > 2.1 >= x(by_kind["zone_leave"] - 1)
        assert x(by_kind["intrusion_cleared"]) > 2.3 >= x(by_kind["intrusion_cleared"] - 1)
        for frame, ids in in_zone:  # the zone filter: relevant = within the safety distance of the zone
            assert ids == ([1] if x(frame) <= 2.3 else []), (frame, ids)
        assert any(ids for _, ids in in_zone)
        assert c.request("get_zones")["zones"] == [{"name": "west", "polygon": west, "safety_distance": 0.2}]


def test_too_many_clients_and_abrupt_disconnects_are_handled():
    cfg = from_dict({"server": {"max_clients": 3}})
    with running(FakeEngine(fps=50.0), cfg) as st:
        service = st.server.service
        port = _port(st)
        clients = [Client(port=port) for _ in range(3)]
        for c in clients:
            c.subscribe()
        assert wait_for(lambda: len(service.sessions) == 3)
        with pytest.raises(ClientError, match="too_many_clients"):
            with Client(port=port) as extra:
                extra.request("ping")
        for c in clients[:2]:  # reset the connections (RST, no FIN) while updates stream
            c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            c.close()
        assert wait_for(lambda: len(service.sessions) == 1)
        assert clients[2].request("ping")["pong"]
        with Client(port=port) as again:
            assert again.request("get_state")["clients"] == 2
        clients[2].close()
        assert wait_for(lambda: len(service.sessions) == 0)


def test_open_engine_replays_recordings_and_names_what_it_cannot_open(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(), 5)
    engine = open_engine(tmp_path / "run", Config())
    assert engine.step().frame == 0
    (tmp_path / "scene" / "calibration").mkdir(parents=True)
    with pytest.raises(SourceError, match="no .yml, .yaml or .xml calibration files"):
        open_engine(tmp_path / "scene", Config())   # a source folder goes to the tracker
    for source in ("0", "rtsp://127.0.0.1/cam"):
        with pytest.raises(SourceError, match="not a source yet"):
            open_engine(source, Config())
    with pytest.raises(SourceError, match="not found"):
        open_engine(tmp_path / "nothing", Config())


def test_an_engine_or_recording_failure_stops_visibly(caplog):
    engine = FakeEngine(fps=50.0)
    original = engine.step

    def failing_step():
        if engine.frame >= 4:
            raise RuntimeError("cannot read /srv/site-7/cam0.mp4")
        return original()

    engine.step = failing_step
    with running(engine) as st, Client(port=_port(st)) as c:
        assert wait_for(lambda: c.request("get_state")["state"] == "stopped", timeout_s=5)
        state = c.request("get_state")
        assert state["reason"] == "engine error: RuntimeError" and state["frame"] == 4
        assert c.request("get_targets")["targets"] == []
        assert c.request("ping")["pong"]
        assert "/srv/site-7" not in json.dumps(c.request("get_events"))  # the state event's reason too
    assert "/srv/site-7/cam0.mp4" in caplog.text and "Traceback" in caplog.text  # the log has it all


def _failing(engine, fails):
    """``engine`` whose step raises where ``fails(frame about to be made)``, with a ``recover`` that
    skips that frame, as the tracker's does; returns the frames recovered from."""
    original, recovered = engine.step, []

    def step():
        if fails(engine.frame + 1):
            raise FloatingPointError("positions must be finite")
        return original()

    def recover():
        recovered.append(engine.frame + 1)
        engine.frame += 1

    engine.step, engine.recover = step, recover
    return recovered


def test_an_engine_error_resets_the_tracking_and_the_source_goes_on():
    engine = FakeEngine(fps=50.0)
    armed = threading.Event()
    recovered = _failing(engine, lambda frame: armed.is_set() and not recovered)
    with running(engine) as st, Client(port=_port(st)) as c:
        sub = c.subscribe(fields=["id"])
        armed.set()
        reason = "engine error: FloatingPointError"  # not the exception's text: that goes to the log
        msg = c.next_update()
        while not (msg["type"] == "event" and msg["event"]["type"] == "tracker_reset"):
            msg = c.next_update()  # the subscribers are told
        assert msg["sub"] == sub and msg["event"] == {"type": "tracker_reset", "frame": recovered[0] - 1,
                                                      "reason": reason}
        assert _frame_at_least(c, recovered[0] + 5)
        state = c.request("get_state")
        assert state["state"] == "running" and state["reason"] is None
        assert recovered == [msg["event"]["frame"] + 1] and engine.resets == 0  # not played again from 0
        assert [e for e in c.request("get_events")["events"] if e["type"] == "tracker_reset"] == [msg["event"]]


def test_an_engine_that_keeps_failing_stops_visibly():
    engine = FakeEngine(fps=50.0)
    recovered = _failing(engine, lambda frame: frame >= 4)
    with running(engine) as st, Client(port=_port(st)) as c:
        assert wait_for(lambda: c.request("get_state")["state"] == "stopped", timeout_s=5)
        state = c.request("get_state")
        assert state["reason"] == "engine error: FloatingPointError"
        assert state["frame"] == 3 and recovered == [4, 5]  # the third failure in a row stops it
        kinds = [e["type"] for e in c.request("get_events")["events"]]
        assert kinds.count("tracker_reset") == 2 and kinds[-1] == "state"


def _out_of_range(key):
    """A value of the type of online parameter ``key`` beyond its range (a config file's, or the
    narrower one online)."""
    section, name = key.split(".")
    f = next(f for f in dataclasses.fields(type(getattr(Config(), section))) if f.name == name)
    if key in ONLINE_RANGES:
        return ONLINE_RANGES[key][1] * 10
    if f.metadata.get("hi") is not None:
        return f.metadata["hi"] * 10
    if isinstance(f.default, bool):
        return "yes"
    if f.metadata.get("choices"):
        return "no such choice"
    return [{"colour": "purple", "flow": "good", "w_colour": 1.0, "w_flow": 0.0}]  # fusion.rule


@pytest.mark.parametrize("key", ONLINE_PARAMS)
def test_every_online_parameter_refuses_a_value_beyond_its_range(key):
    engine = FakeEngine()
    with running(engine) as st, client(st) as c:
        before = c.request("get_params")[key]
        with pytest.raises(ClientError) as info:
            c.request("set_param", key=key, value=_out_of_range(key))
        assert info.value.code == "invalid_value"
        assert info.value.message.startswith(key) and "\n" not in info.value.message
        assert c.request("get_params")[key] == before


def test_set_param_refuses_what_would_stop_tracking_or_its_frame_rate():
    engine = FakeEngine()
    with running(engine) as st, client(st) as c:
        with pytest.raises(ClientError) as info:
            c.request("set_param", key="tracker.adapt_to_speed", value=1e308)
        assert info.value.message == "tracker.adapt_to_speed: must be in [0.0, 10.0], got 1e+308"
        with pytest.raises(ClientError) as info:
            c.request("set_param", key="tracker.particle_budget", value=1_000_000)  # a config file's most
        assert info.value.code == "invalid_value"
        assert info.value.message == ("tracker.particle_budget: must be in [1, 10000] while the tracker runs "
                                      "(more needs a restart with it in the config file), got 1000000")
        assert c.request("set_param", key="tracker.particle_budget", value=10_000)["value"] == 10_000
        with pytest.raises(ClientError, match="invalid_value"):
            c.request("set_param", key="tracker.likelihood_lambda", value=5e-324)  # overflows d^2 / lambda


def test_answers_reach_a_client_that_closes_its_sending_side():
    with running(FakeEngine()) as st:
        for _ in range(5):
            raw = RawClient(_port(st))
            raw.send(b"".join(b'{"id": %d, "cmd": "get_state"}\n' % i for i in range(50)))
            raw.sock.shutdown(socket.SHUT_WR)  # like `nc -N`: send, then half-close
            assert [raw.answer()["id"] for _ in range(50)] == list(range(50))
            raw.close()


def test_a_server_can_begin_in_standby():
    engine = FakeEngine(fps=50.0)
    with running(engine, state="standby") as st, client(st) as c:
        time.sleep(0.2)
        assert engine.steps == 0 and c.request("get_state")["frame"] == -1
        c.request("start")
        assert _frame_at_least(c, 2) and engine.resets == 0
