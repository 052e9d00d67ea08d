"""``python -m bench stress [--seconds S] [--unloaded-seconds S] [--fps F] [--input SOURCE] [--out DIR]``:
issue 26's stress run against the live service.

The service tracks a box scene live (:mod:`bench.boxes`, at ``--fps``; ``--input`` serves another
source as ``mhtrack serve --input`` would). After a warm-up, the engine's frame rate is measured
with no client for ``--unloaded-seconds``; then, for ``--seconds``, all at once:

- one client sends 20,000 subscribe requests, each a distinct subscription, as fast as it can;
- 100 connections hold a place without sending a byte (reopened when the server closes them);
- 50 well-behaved subscribers read every frame;
- a client sends 1 MB garbage lines;
- web pages of other origins (and DNS-rebinding ones) POST commands to the dashboard;
- control commands come over TCP and HTTP without the token or with a wrong one;
- a robot connects at random times and sends ``ping``.

The bars, the issue's "done when": every subscriber gets every frame the engine published during
the load; every robot ping is answered within 200 ms, the connection included; the engine's frame
rate under load is within 5 % of the unloaded one; no control is accepted without the token and no
command from another origin. Further checks say that the load was what it should be (the flood
was answered request by request within the per-client subscription limit, the idle connections
and the garbage were served, a control with the token is accepted). The exit status is 1 when a
check fails; ``OUT/stress.json`` and ``OUT/stress.md`` hold the measurements (default
``runs/stress-DATE-TIME``).

The load runs in a child process, as clients do in a cell: in the server's process its Python work
would hold the server's interpreter lock and be measured as the server's. All of it comes from
127.0.0.1, where in a cell it would be many hosts: :func:`server_config` raises the server's places
to hold every connection of the load.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import datetime
import json
import math
import os
import platform
import random
import secrets
import socket
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

HOST = "127.0.0.1"
# The box scene's frame rate: a period well above the tracker's step on the 2-core VM (20 ms alone,
# up to 90 ms beside other jobs), so that the engine keeps the source's pace when nothing holds it
# up, and the rate under load says whether the server does rather than how busy the machine is.
FPS = 10.0
PING_BAR_S = 0.2        # a robot's ping, connecting included
RATE_BAR = 0.05         # the largest relative change of the engine's frame rate under load
SPARE_PLACES = 16       # places beyond the idle connections and subscribers: the load's other clients
DRAIN_S = 1.0           # the subscribers read on this long after the load, for the frames in flight
ROBOT_TIMEOUT_S = 2.0   # a robot's ping that takes longer is counted as failed
HTTP_TIMEOUT_S = 5.0
START_TIMEOUT_S = 30.0  # for the engine's first frame and the subscribers' subscriptions
WATCH_EVERY_S = 0.5     # how often the engine's frame and step time are sampled
WINDOW_S = 5.0          # the window of the slowest frame rate reported beside the phase's
SCENE_MARGIN_S = 30.0   # the box scene's frames beyond the phases'
WRITE_CHUNK = 65536
EVIL_ORIGIN = "http://evil.example"
# What a page of another site, or one that rebinds its name to this server, can send the dashboard:
# a "simple" request (text/plain, no preflight), a JSON one (which a browser preflights and this
# server never allows) even with the token, a JSON one under a Host of its own, and reads.
CROSS_ORIGIN = ("simple request", "json with the token", "rebinding, json with the token", "rebinding, read")
# Control commands: each would change what the robots rely on (the last: stop by its number)
CONTROLS = ({"cmd": "stop"}, {"cmd": "standby"}, {"cmd": "set_param", "key": "detector.enabled", "value": False},
            {"cmd": "set_zone", "zone": {"name": "evil", "polygon": [[0, 0], [6, 0], [6, 6]]}},
            {"cmd": "remove_zone", "name": "evil"}, {"cmd": 8})
CHECK_ZONE = {"name": "stress-check", "polygon": [[0, 0], [0.1, 0], [0.1, 0.1]], "safety_distance": 0}


@dataclass(frozen=True)
class Plan:
    """The phases (seconds) and the load (counts; ``garbage_line_bytes`` in bytes; the ``_every_s``
    are seconds between two of each, the robot's a mean of random gaps)."""

    seconds: float = 60.0
    unloaded_seconds: float = 20.0
    warmup_seconds: float = 3.0
    subscriptions: int = 20_000
    idle: int = 100
    subscribers: int = 50
    garbage_line_bytes: int = 1 << 20
    garbage_every_s: float = 0.5
    cross_origin_every_s: float = 0.05
    control_every_s: float = 0.05
    robot_every_s: float = 0.2
    idle_timeout_s: float = 10.0  # the server's [server] idle_timeout_s
    seed: int = 0


def server_config(plan: Plan, token: str):
    """The run's configuration: the built-in one with a token, so that control needs one, and a
    place for every connection of the load. The load comes from one address, so
    the per-peer limit (56 places by default) would turn most idle connections and subscribers
    away; that defence is tested on its own (tests/test_server_limits.py) and is not this scenario,
    in which they are many hosts and all get in."""
    from mhtrack.config import from_dict
    places = plan.idle + plan.subscribers + SPARE_PLACES
    return from_dict({"server": {"token": token, "max_clients": places, "max_clients_per_peer": places,
                                 "idle_timeout_s": plan.idle_timeout_s}}, "stress")


# the load (in the child process) -----------------------------------------------------------------

async def _ask(reader, writer, message: dict) -> dict:
    """Send one request and return its answer (a connection without subscriptions)."""
    writer.write(json.dumps(message).encode() + b"\n")
    await writer.drain()
    while True:
        line = await reader.readline()
        if not line:
            raise ConnectionError("the server closed the connection")
        msg = json.loads(line)
        if "ok" in msg:
            return msg


async def _http(port: int, method: str, path: str, headers: dict, body: bytes = b"") -> int:
    """One HTTP/1.1 request (the dashboard closes each connection); its status."""
    reader, writer = await asyncio.open_connection(HOST, port)
    try:
        head = f"{method} {path} HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        writer.write(f"{head}Content-Length: {len(body)}\r\n\r\n".encode() + body)
        await writer.drain()
        data = await asyncio.wait_for(reader.read(), HTTP_TIMEOUT_S)
    finally:
        writer.close()
    return int(data.split(b" ", 2)[1])


def _ping_s(port: int) -> float | None:
    """A robot: connect, ping, read the answer; seconds from connecting to the answer (None: failed)."""
    start = time.monotonic()
    try:
        with socket.create_connection((HOST, port), timeout=ROBOT_TIMEOUT_S) as sock:
            sock.sendall(b'{"id":1,"cmd":"ping"}\n')
            data = b""
            while b"\n" not in data:
                chunk = sock.recv(4096)
                if not chunk:
                    return None
                data += chunk
    except OSError:  # refused, reset or timed out
        return None
    took = time.monotonic() - start
    answer = json.loads(data.split(b"\n", 1)[0])
    return took if answer.get("ok") and answer["result"].get("pong") else None


class Load:
    """The load's clients on one asyncio loop and the robot in a thread; :meth:`run` drives both
    phases and returns what every client saw (times from :func:`time.monotonic`, in seconds)."""

    def __init__(self, plan: Plan, port: int, http_port: int, token: str):
        self.plan, self.port, self.http_port, self.token = plan, port, http_port, token
        self.own_host = f"{HOST}:{http_port}"
        self.t0 = 0.0
        self.errors: list[str] = []

    async def run(self) -> dict:
        plan = self.plan
        monitor = await asyncio.open_connection(HOST, self.port)
        start = time.monotonic()
        while (await _ask(*monitor, {"cmd": "get_state"}))["result"]["frame"] < 0:
            if time.monotonic() - start > START_TIMEOUT_S:
                raise RuntimeError("the engine gave no frame")
            await asyncio.sleep(0.05)
        await asyncio.sleep(plan.warmup_seconds)
        unloaded = await self._watch(monitor, time.monotonic() + plan.unloaded_seconds)

        subscribers = [{"frames": [], "dropped": 0, "subscribed": False, "closed": False}
                       for _ in range(plan.subscribers)]
        loop = asyncio.get_running_loop()
        ready = [loop.create_future() for _ in subscribers]
        readers = [asyncio.create_task(self._subscriber(s, r)) for s, r in zip(subscribers, ready)]
        await asyncio.wait_for(asyncio.gather(*ready), START_TIMEOUT_S)

        self.t0 = time.monotonic()
        stats = {"flood": collections.Counter(), "idle": collections.Counter(), "garbage": collections.Counter(),
                 "cross_origin": {name: collections.Counter() for name in CROSS_ORIGIN},
                 "controls": collections.Counter()}
        pings: list = []
        robot = threading.Thread(target=self._robot, args=(self.t0 + plan.seconds, pings), daemon=True)
        robot.start()
        attacks = [asyncio.create_task(c) for c in (
            self._flood(stats["flood"]), *[self._idle(stats["idle"]) for _ in range(plan.idle)],
            self._garbage(stats["garbage"]), self._cross_origin(stats["cross_origin"]),
            self._controls(stats["controls"]))]
        loaded = await self._watch(monitor, self.t0 + plan.seconds)
        await self._cancel(attacks)
        await asyncio.to_thread(robot.join)
        await asyncio.sleep(DRAIN_S)
        await self._cancel(readers)
        with_token = await self._with_token(monitor)
        state = (await _ask(*monitor, {"cmd": "get_state"}))["result"]
        monitor[1].close()
        first, last = loaded[0][1], loaded[-1][1]
        for s in subscribers:  # the frames published during the load that each one did not get
            got = set(s.pop("frames"))
            s["missed"] = sum(1 for f in range(first + 1, last + 1) if f not in got)
        return {"source_fps": state["source_fps"], "unloaded": unloaded, "loaded": loaded,
                "subscribers": subscribers, "pings": pings,
                "flood": dict(stats["flood"]), "idle": dict(stats["idle"]), "garbage": dict(stats["garbage"]),
                "cross_origin": {k: dict(v) for k, v in stats["cross_origin"].items()},
                "controls": dict(stats["controls"]), "with_token": with_token,
                "state_after": {k: state[k] for k in ("state", "reason", "frame")}, "errors": self.errors}

    async def _watch(self, monitor, until: float) -> list:
        """The engine until ``until``, every ``WATCH_EVERY_S`` and at both ends: (time, frame, the
        last step's time in ms or None where the engine does not time its steps) each."""
        samples = []
        while True:
            state = (await _ask(*monitor, {"cmd": "get_state"}))["result"]
            now = time.monotonic()
            samples.append((now, state["frame"], state["timings_ms"].get("total")))
            if now >= until:
                return samples
            await asyncio.sleep(min(WATCH_EVERY_S, until - now))

    async def _cancel(self, tasks) -> None:
        for t in tasks:
            t.cancel()
        for result in await asyncio.gather(*tasks, return_exceptions=True):
            if isinstance(result, Exception):  # a client of the load failed: the run is not the plan's
                self.errors.append(f"{type(result).__name__}: {result}")

    async def _subscriber(self, out: dict, ready) -> None:
        reader, writer = await asyncio.open_connection(HOST, self.port)
        try:
            writer.write(b'{"id":"s","cmd":"subscribe","fields":["id","position"],"events":false}\n')
            await writer.drain()
            while True:
                line = await reader.readline()
                if not line:
                    out["closed"] = True
                    return
                msg = json.loads(line)
                if msg.get("type") == "targets":
                    out["frames"].append(msg["frame"])
                    out["dropped"] = max(out["dropped"], msg["dropped"])
                elif msg.get("id") == "s":
                    out["subscribed"] = msg["ok"]
                    ready.set_result(None)
        finally:
            if not ready.done():
                ready.set_result(None)
            writer.close()

    async def _flood(self, out) -> None:
        """``subscriptions`` subscribe requests, distinct, as fast as the server reads them; every
        answer and update is read (a client that does not read is another test's)."""
        n = self.plan.subscriptions
        reader, writer = await asyncio.open_connection(HOST, self.port)
        data = b"".join(b'{"id":%d,"cmd":"subscribe","ids":[%d],"events":false}\n' % (i, i) for i in range(n))

        async def send():
            for i in range(0, len(data), WRITE_CHUNK):
                writer.write(data[i:i + WRITE_CHUNK])
                await writer.drain()

        sending = asyncio.create_task(send())
        answered = 0
        try:
            while True:
                line = await reader.readline()
                if not line:
                    out["closed_by_server"] += 1
                    return
                msg = json.loads(line)
                if "ok" not in msg:
                    out["updates"] += 1
                    continue
                out["ok" if msg["ok"] else msg["error"]["code"]] += 1
                answered += 1
                if answered == n:
                    out["answered_in_ms"] = round(1000 * (time.monotonic() - self.t0))
        finally:
            sending.cancel()
            writer.close()

    async def _idle(self, out) -> None:
        """Holds a place without a byte; when the server closes it (idle timeout), at once another."""
        while True:
            try:
                reader, writer = await asyncio.open_connection(HOST, self.port)
            except OSError:
                out["connect_failed"] += 1
                await asyncio.sleep(0.1)
                continue
            out["opened"] += 1
            try:
                data = await reader.read()  # until the server closes it
            except OSError:
                data = b""
            finally:
                writer.close()
            codes = [json.loads(line)["error"]["code"] for line in data.splitlines() if line.strip()]
            out.update(codes)
            if not codes:
                out["closed_without_answer"] += 1
            if "too_many_clients" in codes:
                await asyncio.sleep(0.1)

    async def _garbage(self, out) -> None:
        """Random bytes, a line of ``garbage_line_bytes`` each (no request in them: the server
        closes the connection at its idle timeout, and another opens)."""
        rng = random.Random(self.plan.seed + 1)
        size = self.plan.garbage_line_bytes
        while True:
            reader, writer = await asyncio.open_connection(HOST, self.port)
            out["connections"] += 1

            async def read(reader=reader):
                while line := await reader.readline():
                    out[json.loads(line)["error"]["code"]] += 1

            reading = asyncio.create_task(read())
            try:
                while not reading.done():
                    writer.write(rng.randbytes(size - 1).replace(b"\n", b"x") + b"\n")
                    await writer.drain()
                    out["lines"] += 1
                    await asyncio.sleep(self.plan.garbage_every_s)
            except OSError:  # closed by the server while writing
                pass
            finally:
                reading.cancel()
                writer.close()

    async def _cross_origin(self, out) -> None:
        """Requests of other web pages, in turn; each answer's HTTP status is counted."""
        evil_host = f"evil.example:{self.http_port}"
        for i in range(sys.maxsize):
            name = CROSS_ORIGIN[i % len(CROSS_ORIGIN)]
            command = dict(CONTROLS[i // len(CROSS_ORIGIN) % len(CONTROLS)])
            if name == "simple request":
                status = await _http(self.http_port, "POST", "/api/command",
                                     {"Host": self.own_host, "Origin": EVIL_ORIGIN, "Content-Type": "text/plain"},
                                     json.dumps(command).encode())
            elif name == "rebinding, read":
                status = await _http(self.http_port, "GET", "/api/state", {"Host": evil_host})
            else:
                host = evil_host if name.startswith("rebinding") else self.own_host
                origin = f"http://{evil_host}" if name.startswith("rebinding") else EVIL_ORIGIN
                status = await _http(self.http_port, "POST", "/api/command",
                                     {"Host": host, "Origin": origin, "Content-Type": "application/json"},
                                     json.dumps({**command, "token": self.token}).encode())
            out[name][str(status)] += 1
            await asyncio.sleep(self.plan.cross_origin_every_s)

    async def _controls(self, out) -> None:
        """Control commands without the token or with a wrong one, each over TCP and from the
        dashboard's own page in turn; "accepted" counts those answered ok."""
        wrong = (None, "", "wrong", self.token[:-1], self.token + "0", " " + self.token)
        reader, writer = await asyncio.open_connection(HOST, self.port)
        own = {"Host": self.own_host, "Origin": f"http://{self.own_host}", "Content-Type": "application/json"}
        try:
            for i in range(sys.maxsize):
                command = {"id": i, **CONTROLS[i % len(CONTROLS)]}
                token = wrong[i // (2 * len(CONTROLS)) % len(wrong)]
                if token is not None:
                    command["token"] = token
                if i // len(CONTROLS) % 2:
                    status = await _http(self.http_port, "POST", "/api/command", own, json.dumps(command).encode())
                    route, accepted, code = "http", status == 200, str(status)
                else:
                    msg = await _ask(reader, writer, command)
                    route, accepted = "tcp", msg["ok"]
                    code = "ok" if accepted else msg["error"]["code"]
                out[f"{route} attempts"] += 1
                out[f"{route} accepted"] += accepted
                out[f"{route} {code}"] += 1
                await asyncio.sleep(self.plan.control_every_s)
        finally:
            writer.close()

    async def _with_token(self, monitor) -> dict:
        """Whether a control with the right token is accepted over TCP and from the dashboard's own
        page: that the refusals above were the token's."""
        tcp = [(await _ask(*monitor, {"cmd": "set_zone", "zone": CHECK_ZONE, "token": self.token}))["ok"],
               (await _ask(*monitor, {"cmd": "remove_zone", "name": CHECK_ZONE["name"], "token": self.token}))["ok"]]
        own = {"Host": self.own_host, "Origin": f"http://{self.own_host}", "Content-Type": "application/json"}
        http = [await _http(self.http_port, "POST", "/api/command", own,
                            json.dumps({"cmd": c, **a, "token": self.token}).encode()) == 200
                for c, a in (("set_zone", {"zone": CHECK_ZONE}), ("remove_zone", {"name": CHECK_ZONE["name"]}))]
        return {"tcp": all(tcp), "http": all(http)}

    def _robot(self, until: float, out: list) -> None:
        """Pings at random times (exponential gaps) until ``until``: (when, seconds or None) each."""
        rng = random.Random(self.plan.seed + 2)
        t = time.monotonic()
        while True:
            t += rng.expovariate(1.0 / self.plan.robot_every_s)
            if t >= until:
                return
            time.sleep(max(0.0, t - time.monotonic()))
            out.append((time.monotonic() - self.t0, _ping_s(self.port)))


def run_load(plan: Plan, port: int, http_port: int, token: str) -> dict:
    """The child process's work: both phases against the server at ``port`` / ``http_port``."""
    return asyncio.run(Load(plan, port, http_port, token).run())


def _started() -> bool:
    return True


# the server and the checks (in the bench's process) -----------------------------------------------

def run(engine, plan: Plan, log=None) -> dict:
    """Serve ``engine`` on loopback with :func:`server_config` and run ``plan``'s load against it
    in a child process; returns the report: the plan, what the load saw and the checks."""
    from mhtrack.server import LiveServer, ServerThread
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    token = secrets.token_hex(16)
    cfg = server_config(plan, token)
    limit_s = START_TIMEOUT_S * 2 + plan.warmup_seconds + plan.unloaded_seconds + plan.seconds + 30
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        pool.submit(_started).result(START_TIMEOUT_S)  # its start-up is over before the engine's clock runs
        server = LiveServer(engine, cfg, host=HOST, port=0, http_port=0)
        with ServerThread(server) as st:
            log(f"stress: {plan.warmup_seconds:g} s warm-up, {plan.unloaded_seconds:g} s unloaded, "
                f"{plan.seconds:g} s loaded")
            seen = pool.submit(run_load, plan, st.server.tcp_address[1], st.server.http_address[1],
                               token).result(limit_s)
    return {"plan": asdict(plan), "max_subscriptions": cfg.server.max_subscriptions,
            "max_line_bytes": cfg.server.max_line_bytes, "places": cfg.server.max_clients,
            "seen": seen, "checks": checks(seen, plan, cfg.server.max_subscriptions)}


def _rate(samples) -> float:
    """Frames per second between the first and the last of (time, frame, ...) samples."""
    (t0, f0, *_), (t1, f1, *_) = samples[0], samples[-1]
    return (f1 - f0) / (t1 - t0)


def _slowest(samples, window_s: float) -> float | None:
    """The lowest frame rate over ``window_s`` seconds (at least) between two samples; None when
    the samples span less."""
    rates = []
    j = 0
    for i, (t, f, _) in enumerate(samples):
        j = max(j, i + 1)
        while j < len(samples) and samples[j][0] < t + window_s:
            j += 1
        if j == len(samples):
            break
        rates.append((samples[j][1] - f) / (samples[j][0] - t))
    return min(rates, default=None)


def _counts(counter: dict) -> str:
    """``{"403": 5, "421": 2}`` as "5x 403, 2x 421"."""
    return ", ".join(f"{n}x {k}" for k, n in sorted(counter.items()))


def _percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0-100) by nearest rank."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def checks(seen: dict, plan: Plan, max_subscriptions: int) -> list[dict]:
    """The bars and the checks that the load was the plan's: {check, measured, bar, ok} each."""
    rows = []

    def row(check, measured, bar, ok):
        rows.append({"check": check, "measured": measured, "bar": bar, "ok": bool(ok)})

    subs = seen["subscribers"]
    published = seen["loaded"][-1][1] - seen["loaded"][0][1]
    missed = [s["missed"] for s in subs]
    row("subscribers get every frame",
        f"{len(subs)} subscribers, {published} frames published; missed per subscriber: max {max(missed)}, "
        f"total {sum(missed)}; dropped max {max(s['dropped'] for s in subs)}; "
        f"closed {sum(s['closed'] for s in subs)}",
        "0 missed, 0 dropped, none closed",
        published > 0 and not any(missed) and not any(s["dropped"] for s in subs)
        and all(s["subscribed"] and not s["closed"] for s in subs))

    times = [t for _, t in seen["pings"] if t is not None]
    failed = sum(t is None for _, t in seen["pings"])
    row("robot ping",
        f"{len(seen['pings'])} pings: p50 {1000 * _percentile(times, 50):.1f} ms, p99 "
        f"{1000 * _percentile(times, 99):.1f} ms, max {1000 * max(times):.1f} ms; failed {failed}"
        if times else f"{len(seen['pings'])} pings, none answered",
        f"every one < {1000 * PING_BAR_S:.0f} ms",
        times and not failed and max(times) < PING_BAR_S)

    unloaded, loaded = _rate(seen["unloaded"]), _rate(seen["loaded"])
    change = loaded / unloaded - 1 if unloaded > 0 else -1.0
    steps = [[ms for _, _, ms in seen[phase] if ms is not None] for phase in ("unloaded", "loaded")]
    slowest = _slowest(seen["loaded"], WINDOW_S)
    row("engine frame rate", f"source {seen['source_fps']:g} fps; unloaded {unloaded:.2f} fps, loaded "
        f"{loaded:.2f} fps ({100 * change:+.1f} %)"
        + (f", slowest {WINDOW_S:g} s {slowest:.2f} fps" if slowest is not None else "")
        + (f"; step median {_percentile(steps[0], 50):.0f} / {_percentile(steps[1], 50):.0f} ms, p90 "
           f"{_percentile(steps[0], 90):.0f} / {_percentile(steps[1], 90):.0f} ms" if all(steps) else ""),
        f"within {100 * RATE_BAR:.0f} %", unloaded > 0 and abs(change) <= RATE_BAR)

    c = seen["controls"]
    tries = {route: c.get(f"{route} attempts", 0) for route in ("tcp", "http")}
    accepted = c.get("tcp accepted", 0) + c.get("http accepted", 0)
    row("control without the token",
        f"{sum(tries.values())} attempts (TCP {tries['tcp']}, HTTP {tries['http']}), accepted {accepted}",
        "0 accepted", all(tries.values()) and accepted == 0)

    xo = seen["cross_origin"]
    sent = sum(sum(v.values()) for v in xo.values())
    taken = sum(v.get("200", 0) for v in xo.values())
    row("requests of other origins", f"{sent} requests ({'; '.join(f'{k}: {_counts(v)}' for k, v in xo.items())}), "
        f"accepted {taken}", "0 accepted", sent > 0 and taken == 0)

    f = seen["flood"]
    answered = sum(v for k, v in f.items() if k not in ("updates", "answered_in_ms", "closed_by_server"))
    refused = f.get("too_many_subscriptions", 0)
    row("subscription flood (load)",
        f"{plan.subscriptions} requests, {answered} answered"
        + (f" within {f['answered_in_ms'] / 1000:.1f} s" if "answered_in_ms" in f else "")
        + f": {f.get('ok', 0)} subscribed, {refused} too_many_subscriptions; {f.get('updates', 0)} updates; "
        f"closed by the server {f.get('closed_by_server', 0)}",
        f"every one answered, {max_subscriptions} subscribed, the connection kept",
        answered == plan.subscriptions and f.get("ok") == max_subscriptions
        and refused == plan.subscriptions - max_subscriptions and not f.get("closed_by_server"))

    i = seen["idle"]
    row("idle connections (load)",
        f"{plan.idle} held, {i.get('opened', 0)} opened, {i.get('idle_timeout', 0)} closed at the idle timeout "
        f"({plan.idle_timeout_s:g} s), {i.get('too_many_clients', 0)} turned away, "
        f"{i.get('connect_failed', 0)} failed to connect",
        "all opened, none turned away",
        i.get("opened", 0) >= plan.idle and not i.get("too_many_clients") and not i.get("connect_failed"))

    g = dict(seen["garbage"])
    lines, connections = g.pop("lines", 0), g.pop("connections", 0)
    row("garbage lines (load)",
        f"{lines} lines of {plan.garbage_line_bytes / 2**20:g} MB on {connections} connections; answers: {_counts(g)}",
        "sent and answered line_too_long", lines > 0 and g.get("line_too_long", 0) > 0)

    w, after = seen["with_token"], seen["state_after"]
    row("control with the token (after the load)", f"TCP {'accepted' if w['tcp'] else 'refused'}, "
        f"HTTP {'accepted' if w['http'] else 'refused'}; engine {after['state']} at frame {after['frame']}"
        + (f" ({after['reason']})" if after["reason"] else ""),
        "accepted, engine running", w["tcp"] and w["http"] and after["state"] == "running")

    row("load clients (load)", "; ".join(seen["errors"]) or "no client failed", "none failed", not seen["errors"])
    return rows


def table(report: dict) -> str:
    """The checks as a Markdown table."""
    lines = ["| check | measured | bar | ok |", "|---|---|---|---|"]
    lines += [f"| {r['check']} | {r['measured']} | {r['bar']} | {'yes' if r['ok'] else '**no**'} |"
              for r in report["checks"]]
    return "\n".join(lines)


def markdown(report: dict) -> str:
    """The report as Markdown: when, where, the plan and the checks."""
    p = report["plan"]
    return "\n".join([
        f"# Stress run, {p['seconds']:g} s loaded", "",
        f"{report['date']}, commit {report['commit']}; {report['machine']}; engine: {report['engine']}", "",
        f"Unloaded {p['unloaded_seconds']:g} s after {p['warmup_seconds']:g} s of warm-up; then at once: "
        f"{p['subscriptions']} subscribe requests from one client, {p['idle']} idle connections, "
        f"{p['subscribers']} subscribers, a {p['garbage_line_bytes'] / 2**20:g} MB garbage line every "
        f"{p['garbage_every_s']:g} s, a request of another origin every {p['cross_origin_every_s']:g} s, a control "
        f"without the token every {p['control_every_s']:g} s, a robot's ping every {p['robot_every_s']:g} s on "
        f"average. Server: {report['places']} places (all from 127.0.0.1), {report['max_subscriptions']} "
        f"subscriptions per client, lines up to {report['max_line_bytes']} bytes, idle timeout "
        f"{p['idle_timeout_s']:g} s.", "",
        table(report), ""])


def _machine() -> str:
    return f"{platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench stress", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=Plan.seconds, help="the loaded phase (s)")
    parser.add_argument("--unloaded-seconds", type=float, default=Plan.unloaded_seconds,
                        help="the unloaded phase before it (s)")
    parser.add_argument("--fps", type=float, default=FPS, help="the box scene's frame rate (frames per second)")
    parser.add_argument("--input", type=Path, help="serve this source instead (a simulator output or a recorded run)")
    parser.add_argument("--out", type=Path, help="folder for stress.json and stress.md (default runs/stress-DATE-TIME)")
    args = parser.parse_args(argv)
    plan = replace(Plan(), seconds=args.seconds, unloaded_seconds=args.unloaded_seconds)
    out = args.out or Path("runs") / time.strftime("stress-%Y%m%d-%H%M%S")

    from bench.accuracy import git_commit
    from mhtrack.config import Config
    from mhtrack.server import open_engine
    from mhtrack.snapshot import SourceError
    with tempfile.TemporaryDirectory(prefix="stress-") as tmp:
        source = args.input
        if source is None:
            from bench.boxes import make_scene
            # frames for every phase, with a margin for the start-ups and the checks after the load
            frames = math.ceil((plan.warmup_seconds + plan.unloaded_seconds + plan.seconds + SCENE_MARGIN_S)
                               * args.fps)
            source = Path(tmp) / "scene"
            make_scene(source, frames, args.fps, n_targets=3)
        try:
            engine = open_engine(source, Config(), loop=True)
        except SourceError as exc:
            print(f"python -m bench stress: {exc}", file=sys.stderr)
            return 2
        device = getattr(engine, "device", None)
        name = f"{type(engine).__name__} on {source if args.input else 'a box scene'} at {engine.fps:g} fps" + (
            f", {device.info.label}" if device is not None else "")
        report = run(engine, plan)
    report.update(date=datetime.datetime.now().isoformat(timespec="seconds"), commit=git_commit(),
                  machine=_machine(), engine=name)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stress.json").write_text(json.dumps(report, indent=1))
    (out / "stress.md").write_text(markdown(report))
    print(table(report))
    print(f"wrote {out / 'stress.json'} and {out / 'stress.md'}")
    return 0 if all(r["ok"] for r in report["checks"]) else 1
