"""The reliability issue's attacks on the target server, all on 127.0.0.1: a subscription flood.
Each stops by itself within seconds, and the service must stay prompt for everyone else."""

import socket
import threading
import time

import pytest

from mhtrack.client import Client, ClientError
from mhtrack.config import from_dict
from mhtrack.server.service import Service, Session, Subscription
from mhtrack.snapshot import TargetState
from server_helpers import FakeEngine, running

pytestmark = pytest.mark.server

FPS = 25.0
FLOOD = 20000            # subscribe requests of the flooding client
WINDOW_S = 4.0           # how long the well-behaved clients are watched during the flood
PROMPT_S = 0.2           # a ping must be answered within this


def _port(st):
    return st.server.tcp_address[1]


def _ping_s(port) -> float:
    """Seconds from connecting a new client to its ping's answer (inf when it timed out)."""
    start = time.monotonic()
    try:
        with Client(port=port, timeout=2.0) as c:
            c.request("ping")
    except (TimeoutError, ClientError):
        return float("inf")
    return time.monotonic() - start


class Flooder:
    """Sends FLOOD subscribe requests with distinct ids in 64 KB writes and reads (and discards)
    everything it gets, in two threads, until ``stop``."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=0.5)
        self.received = 0
        self.done = threading.Event()
        self.threads = [threading.Thread(target=self._send, daemon=True),
                        threading.Thread(target=self._read, daemon=True)]
        for t in self.threads:
            t.start()

    def _send(self):
        data = b"".join(b'{"id":%d,"cmd":"subscribe","ids":[%d]}\n' % (n, n) for n in range(FLOOD))
        view = memoryview(data)
        while view and not self.done.is_set():
            try:
                sent = self.sock.send(view[:65536])
            except socket.timeout:
                continue
            except OSError:
                return
            view = view[sent:]

    def _read(self):
        while not self.done.is_set():
            try:
                chunk = self.sock.recv(1 << 20)
            except socket.timeout:
                continue
            except OSError:
                return
            if not chunk:
                return
            self.received += len(chunk)

    def stop(self):
        self.done.set()
        for t in self.threads:
            t.join(2.0)
        self.sock.close()


def test_subscriptions_per_client_are_bounded():
    cfg = from_dict({"server": {"max_subscriptions": 3}})
    with running(FakeEngine(fps=FPS), cfg) as st, Client(port=_port(st)) as c:
        subs = [c.subscribe(fields=["id"], events=False) for _ in range(3)]
        with pytest.raises(ClientError) as info:
            c.subscribe(fields=["id"])
        assert info.value.code == "too_many_subscriptions" and "3" in info.value.message
        c.request("unsubscribe", sub=subs[0])
        assert c.subscribe(fields=["id"]) == subs[-1] + 1  # a freed place takes a new one (a new number)
        assert c.request("ping")["pong"]  # the refusal did not close the connection


def test_an_update_is_serialised_once_per_distinct_field_set(monkeypatch):
    calls = []
    to_dict = TargetState.to_dict
    monkeypatch.setattr(TargetState, "to_dict",
                        lambda self, fields=None: calls.append(fields) or to_dict(self, fields))
    engine = FakeEngine(n_targets=5)
    service = Service(engine, from_dict({}))
    got = []
    for _ in range(40):
        session = Session(push=got.append)
        for ids in ((1,), (1, 2), (2, 3), None):
            for fields in (("id",), ("id", "position")):
                number = len(session.subscriptions) + 1
                session.subscriptions[number] = Subscription(number, ids=ids, fields=fields, events=False)
        service.sessions.add(session)
    service._publish(engine.step(), time.monotonic())
    assert len(got) == 40 * 8
    assert sorted(calls, key=len) == [("id",)] * 5 + [("id", "position")] * 5  # each target once per field set


@pytest.mark.slow
def test_a_subscription_flood_freezes_nobody():
    with running(FakeEngine(n_targets=3, fps=FPS)) as st:
        port = _port(st)
        with Client(port=port, timeout=2.0) as good:
            good.subscribe(fields=["id", "position"], events=False)
            good.next_update()
            flooder = Flooder(port)
            try:
                frames, pings = [], []
                start = time.monotonic()
                next_ping = start
                while time.monotonic() - start < WINDOW_S:
                    if time.monotonic() >= next_ping:
                        pings.append(_ping_s(port))
                        next_ping += 0.25
                    try:
                        frames.append((time.monotonic(), good.next_update(timeout=0.5)["frame"]))
                    except TimeoutError:
                        pass
                flooded = flooder.received
                subscribed = max(len(s.subscriptions) for s in st.server.service.sessions)
            finally:
                flooder.stop()
    print(f"flood: {flooded} bytes back, {subscribed} subscriptions held; {len(frames)} updates in "
          f"{WINDOW_S} s; pings {', '.join(f'{p * 1000:.0f}' for p in pings)} ms")
    assert subscribed == 16
    assert len(frames) >= 0.8 * FPS * WINDOW_S, f"{len(frames)} updates in {WINDOW_S} s at {FPS} fps"
    gaps = [b[0] - a[0] for a, b in zip(frames, frames[1:])]
    assert max(gaps) < 0.5, f"the subscriber waited {max(gaps):.2f} s for an update"
    numbers = [f for _, f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # no frame missed
    assert max(pings) < PROMPT_S, f"pings took {pings} s"
    assert flooded > 1e6  # the flood was answered (errors after the 16th), not ignored
