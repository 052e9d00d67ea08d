"""The reliability issue's attacks on the target server, all on 127.0.0.1: a subscription flood,
idle connections that fill the client slots, one address that takes them all. Each stops by itself
within seconds, and the service must stay prompt for everyone else."""

import socket
import threading
import time

import pytest

from mhtrack.client import Client, ClientError
from mhtrack.config import ServerConfig, from_dict
from mhtrack.server.service import Service, Session, Subscription
from mhtrack.snapshot import TargetState
from server_helpers import FakeEngine, RawClient, next_targets, running, wait_for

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
    service = Service(engine, ServerConfig())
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
            next_targets(good)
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
                        frames.append((time.monotonic(), next_targets(good, timeout=0.5)["frame"]))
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


def test_the_answers_of_a_burst_leave_in_few_writes():
    """A write per answer made a flood cost the loop more in system calls than in requests."""
    with running(FakeEngine(fps=FPS)) as st:
        raw = RawClient(_port(st))
        raw.send(b'{"id": 0, "cmd": "ping"}\n')
        assert raw.answer()["ok"]
        writer = next(iter(st.server.tcp.connections)).writer
        writes = []
        write = writer.write
        writer.write = lambda data: (writes.append(data), write(data))[-1]
        raw.send(b"".join(b'{"id": %d, "cmd": "ping"}\n' % i for i in range(1, 321)))
        assert [raw.answer()["id"] for _ in range(320)] == list(range(1, 321))
        raw.close()
    assert len(writes) <= 40, f"320 answers in {len(writes)} writes"


def _idle_sockets(port, n, source="127.0.0.1"):
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind((source, 0))
        s.connect(("127.0.0.1", port))
        socks.append(s)
    return socks


def _closed_by_server(sock, timeout_s=5.0) -> bool:
    sock.settimeout(timeout_s)
    try:
        while sock.recv(65536):
            pass
    except socket.timeout:
        return False
    except OSError:
        pass
    return True


def test_idle_connections_are_closed_and_subscribers_are_not_idle():
    cfg = from_dict({"server": {"idle_timeout_s": 0.5, "max_clients_per_peer": 100}})
    with running(FakeEngine(fps=FPS), cfg) as st:
        port = _port(st)
        with Client(port=port) as subscriber:
            subscriber.subscribe(fields=["id"], events=False)
            idle = _idle_sockets(port, 63)  # with the subscriber: all 64 places
            try:
                with pytest.raises(ClientError, match="too_many_clients"):
                    Client(port=port).request("ping")
                start = time.monotonic()
                assert wait_for(lambda: len(st.server.tcp.connections) == 1, timeout_s=5)
                waited = time.monotonic() - start
                with Client(port=port) as newcomer:
                    assert newcomer.request("ping")["pong"]
                assert all(_closed_by_server(s) for s in idle)
            finally:
                for s in idle:
                    s.close()
            time.sleep(0.6)  # past the idle timeout: a subscriber that only reads stays
            subscriber.pending.clear()
            assert next_targets(subscriber, timeout=1.0)["sub"] == 1
    assert waited < 2.0, f"idle connections were closed after {waited:.2f} s (timeout 0.5 s)"


def test_an_idle_connection_is_told_why_it_is_closed():
    cfg = from_dict({"server": {"idle_timeout_s": 0.2}})
    with running(FakeEngine(fps=FPS), cfg) as st:
        raw = RawClient(_port(st))
        raw.send(b'{"cmd": "nope"}\n')  # a complete line, but not a request
        assert raw.answer()["error"]["code"] == "unknown_command"
        answer = raw.answer()
        assert answer["error"]["code"] == "idle_timeout" and "0.2 s" in answer["error"]["message"]
        with pytest.raises(ConnectionError):
            raw.line()
        raw.close()


def test_one_address_cannot_take_every_place():
    cfg = from_dict({"server": {"max_clients": 8, "max_clients_per_peer": 3}})
    with running(FakeEngine(fps=FPS), cfg) as st:
        port = _port(st)
        held = [Client(port=port) for _ in range(3)]
        for c in held:
            c.request("ping")
        with pytest.raises(ClientError) as info:
            Client(port=port).request("ping")
        assert info.value.code == "too_many_clients" and "127.0.0.1" in info.value.message
        other = socket.create_connection(("127.0.0.1", port), timeout=5, source_address=("127.0.0.2", 0))
        raw = RawClient.__new__(RawClient)
        raw.sock, raw.buf = other, b""
        raw.send(b'{"id": 1, "cmd": "ping"}\n')
        assert raw.answer()["ok"]  # another address still gets in
        raw.close()
        held[0].close()
        assert wait_for(lambda: len(st.server.tcp.connections) == 2)
        with Client(port=port) as again:
            assert again.request("ping")["pong"]
        for c in held[1:]:
            c.close()


def test_the_reserved_place_admits_only_a_client_with_the_token():
    cfg = from_dict({"server": {"token": "s3cret", "max_clients": 2, "idle_timeout_s": 5.0}})
    with running(FakeEngine(fps=FPS), cfg) as st:
        port = _port(st)
        full = [Client(port=port) for _ in range(2)]
        for c in full:
            c.request("ping")
        with pytest.raises(ClientError) as info:  # the reserved place: a first request without the token
            Client(port=port).request("ping")
        assert info.value.code == "too_many_clients" and info.value.message == (
            "the server takes 2 clients; the place kept for the operator needs the server's token with the "
            "first request")  # which limit it met, as a client without a token place is told
        assert wait_for(lambda: len(st.server.tcp.connections) == 2)
        with Client(port=port, token="s3cret") as operator:
            assert operator.request("standby")["state"] == "standby"
            assert operator.request("get_state")["clients"] == 3
            with pytest.raises(ClientError, match="too_many_clients"):  # one reserved place only
                Client(port=port, token="s3cret").request("ping")
            assert operator.request("start")["state"] == "running"
        for c in full:
            c.close()
