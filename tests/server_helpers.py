"""A fake engine with analytic target paths, for the server tests (the tracker is not needed).

The paths and the box scene drawn from them are :mod:`bench.boxes`'s, which the stress bench
tracks too; they are named here as well, where the tests import them."""

import contextlib
import json
import socket
import threading
import time

import numpy as np

from bench.boxes import fake_position, make_scene  # noqa: F401 (the tests import them from here)
from mhtrack.config import Config
from mhtrack.health import Health
from mhtrack.snapshot import OnlineParams, Snapshot, TargetState


class FakeEngine:
    """Follows the engine protocol: ``n_targets`` targets on :func:`fake_position`, ``frames`` frames
    (None = endless), camera images and a foreground stage of (h, w) pixels. Each snapshot carries
    :attr:`health`; clearing :attr:`gate` stalls ``step`` (a source that delivers nothing) until it
    is set again."""

    def __init__(self, n_targets=3, fps=25.0, frames=None, cameras=("cam0", "cam1"), size=(48, 64), config=None,
                 omega=0.5):
        self.n_targets, self.fps, self.frames, self.omega = n_targets, fps, frames, omega
        self.cameras = tuple(cameras)
        self.size = size
        self.params = OnlineParams(config or Config())
        self.frame = -1
        self.steps = 0
        self.resets = 0
        self.step_thread = None
        self.health = Health()
        self.gate = threading.Event()
        self.gate.set()
        self._images = {}
        self._lock = threading.Lock()

    def step(self):
        self.step_thread = threading.get_ident()
        self.gate.wait()
        if self.frames is not None and self.frame + 1 >= self.frames:
            return None
        self.frame += 1
        self.steps += 1
        f = self.frame
        targets = []
        for i in range(1, self.n_targets + 1):
            p = fake_position(i, f, self.fps, self.omega)
            q = fake_position(i, f - 1, self.fps, self.omega)
            v = tuple((a - b) * self.fps for a, b in zip(p, q))
            regions = {c: (4.0 + i, 5.0, 14.0 + i, 30.0) for c in self.cameras}
            targets.append(TargetState(id=i, position=p, velocity=v, views=self.cameras, weights=(0.8, 0.2),
                                       trajectory=tuple(fake_position(i, k, self.fps, self.omega)[:2]
                                                        for k in range(max(0, f - 4), f + 1)),
                                       regions=regions))
        h, w = self.size
        images = {}
        for c in self.cameras:
            img = np.full((h, w, 3), (f * 7) % 255, np.uint8)
            images[c] = img
            images[f"{c}:foreground"] = 255 - img
        with self._lock:
            self._images = images
        events = ({"type": "target_registered", "frame": f, "id": 1},) if f == 0 else ()
        return Snapshot(frame=f, timestamp=f / self.fps, targets=tuple(targets),
                        lighting={c: "good" for c in self.cameras}, background_update="idle",
                        timings_ms={"bgsub": 1.5, "filters": 2.0}, events=events, health=self.health)

    def latest_images(self):
        with self._lock:
            return self._images

    def get_params(self):
        return self.params.get()

    def set_param(self, key, value):
        self.params.set(key, value)

    def reset(self):
        self.resets += 1
        self.frame = -1


def record_fake(run_dir, engine, frames):
    """Record ``frames`` frames of ``engine`` with the Recorder; returns the snapshots."""
    from mhtrack.recorder import Recorder
    snaps = []
    with Recorder(run_dir, meta={"fps": engine.fps, "cameras": list(engine.cameras)}) as rec:
        for _ in range(frames):
            snaps.append(engine.step())
            rec.write(snaps[-1])
    return snaps


@contextlib.contextmanager
def running(engine, config=None, **kw):
    """A LiveServer on ephemeral 127.0.0.1 ports in a background thread."""
    from mhtrack.server import LiveServer, ServerThread
    server = LiveServer(engine, config or Config(), host="127.0.0.1", port=0, http_port=0, **kw)
    with ServerThread(server) as st:
        yield st


def client(st, **kw):
    """A :class:`~mhtrack.client.Client` of the server that :func:`running` started, with its token
    (generated where the config has none), as an operator who holds the token file connects."""
    from mhtrack.client import Client
    return Client(port=st.server.tcp_address[1], token=st.server.service.token, **kw)


def wait_for(predicate, timeout_s=10.0, step_s=0.02):
    """Poll ``predicate`` until true (bounded in time); returns its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(step_s)


def next_targets(c, timeout=None) -> dict:
    """The next pushed targets update of :class:`~mhtrack.client.Client` ``c``: heartbeats and
    events between are skipped (``timeout``: seconds for each message)."""
    while True:
        msg = c.next_update(timeout)
        if msg["type"] == "targets":
            return msg


class RawClient:
    """Bytes in, parsed lines out, for the malformed-input tests."""

    def __init__(self, port, timeout=5.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.buf = b""

    def send(self, data: bytes):
        self.sock.sendall(data)

    def line(self) -> dict:
        while b"\n" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def answer(self) -> dict:
        """The next line that is an answer (skips pushed updates)."""
        while True:
            msg = self.line()
            if "ok" in msg:
                return msg

    def close(self):
        self.sock.close()
