"""The issue's robustness check: 50 subscribers, a stalled client, 1 MB of garbage and bad commands
at once; the engine keeps its frame rate and every well-formed client gets every answer and update."""

import asyncio
import json
import socket
import time

import numpy as np
import pytest

from mhtrack.config import from_dict
from server_helpers import FakeEngine, running

pytestmark = pytest.mark.server

FPS = 40.0
RUN_S = 3.0
N_SUBSCRIBERS = 50
REQUESTS_EACH = 5
SUBSCRIPTIONS = 16  # of the stalled client: [server] max_subscriptions


async def _subscriber(port, k, stop_at):
    """Subscribes, asks REQUESTS_EACH questions while updates stream, reads until stop_at."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(json.dumps({"id": f"{k}-sub", "cmd": "subscribe", "fields": ["id", "position"]}).encode() + b"\n")
    answers, frames, dropped = {}, [], []
    sent = 0
    next_request = time.monotonic()
    while time.monotonic() < stop_at:
        if sent < REQUESTS_EACH and time.monotonic() >= next_request:
            writer.write(json.dumps({"id": f"{k}-{sent}", "cmd": "get_targets", "ids": [1]}).encode() + b"\n")
            sent += 1
            next_request += 0.3
        try:
            line = await asyncio.wait_for(reader.readline(), 0.5)
        except asyncio.TimeoutError:
            continue
        if not line:
            break
        msg = json.loads(line)
        if msg.get("type") == "targets":
            frames.append(msg["frame"])
            dropped.append(msg["dropped"])
        elif "ok" in msg:
            answers[msg["id"]] = msg
    writer.close()
    return answers, frames, dropped


async def _garbage(port, rng):
    """1 MB of random bytes (newlines included) in 64 KB writes, reading whatever comes back."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    data = rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    errors = []

    async def read():
        while True:
            line = await reader.readline()
            if not line:
                return
            errors.append(json.loads(line)["error"]["code"])

    reading = asyncio.create_task(read())
    for i in range(0, len(data), 65536):
        writer.write(data[i:i + 65536])
        await writer.drain()
    writer.write(b'\n{"id": "g", "cmd": "ping"}\n')
    await writer.drain()
    for _ in range(200):  # until the ping is answered, bounded
        if reading.done():
            break
        await asyncio.sleep(0.02)
    reading.cancel()
    writer.close()
    return errors


async def _bad_commands(port, stop_at):
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    bad = [b"{", b"[]", b'{"cmd": "nope"}', b'{"cmd": "get_targets", "ids": "x"}', b'{"cmd": 77}',
           b'{"cmd": "standby", "token": "wrong"}', b'{"cmd": "set_param", "key": "x.y", "value": 1, "token": "t"}']
    codes = []
    while time.monotonic() < stop_at - 0.5:
        for line in bad:
            writer.write(line + b"\n")
            codes.append(json.loads(await asyncio.wait_for(reader.readline(), 5))["error"]["code"])
        await asyncio.sleep(0.05)
    writer.close()
    return codes


async def _load(port, rng):
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect(("127.0.0.1", port))
    for n in range(SUBSCRIPTIONS):  # as many subscriptions as allowed, every field: lots it never reads
        stalled.sendall(json.dumps({"id": n, "cmd": "subscribe"}).encode() + b"\n")
    start = time.monotonic()
    stop_at = start + RUN_S
    results = await asyncio.gather(*[_subscriber(port, k, stop_at) for k in range(N_SUBSCRIBERS)],
                                   _garbage(port, rng), _bad_commands(port, stop_at))
    return stalled, start, results


@pytest.mark.slow
def test_fifty_subscribers_a_stalled_client_and_garbage(rng):
    cfg = from_dict({"server": {"token": "t", "queue_length": 16, "max_clients": 64,
                                "max_subscriptions": SUBSCRIPTIONS}})
    engine = FakeEngine(n_targets=5, fps=FPS)
    with running(engine, cfg) as st:
        service = st.server.service
        port = st.server.tcp_address[1]
        stalled, start, results = asyncio.run(_load(port, rng))
        end = time.monotonic()
        *subscribers, garbage_errors, bad_codes = results
        published = [t for t in service.publish_times if start + 0.5 <= t <= end - 0.2]
        rate = (len(published) - 1) / (published[-1] - published[0])
        stalled_session = next(s for s in service.sessions if len(s.subscriptions) == SUBSCRIPTIONS)
        stalled_dropped = stalled_session.dropped
        stalled.close()

    print(f"engine rate under load: {rate:.2f} fps (source {FPS}); stalled client dropped {stalled_dropped}")
    assert abs(rate - FPS) <= 0.1 * FPS, f"engine ran at {rate:.2f} fps under load, source {FPS}"
    for k, (answers, frames, dropped) in enumerate(subscribers):
        expected = {f"{k}-sub"} | {f"{k}-{i}" for i in range(REQUESTS_EACH)}
        assert set(answers) == expected, f"client {k} missed answers {expected - set(answers)}"
        assert all(a["ok"] for a in answers.values())
        assert len(frames) >= 0.8 * FPS * (RUN_S - 1.0), f"client {k}: {len(frames)} updates"
        assert frames == list(range(frames[0], frames[0] + len(frames))), f"client {k} missed frames"
        assert max(dropped) == 0
    assert stalled_dropped > 0  # the stalled client's queue overflowed: the oldest were dropped, counted
    assert garbage_errors and set(garbage_errors) <= {"bad_json", "bad_request", "line_too_long"}
    assert bad_codes and set(bad_codes) == {"bad_json", "bad_request", "unknown_command", "bad_argument",
                                            "unauthorized", "invalid_value"}
