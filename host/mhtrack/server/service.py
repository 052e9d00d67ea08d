"""The live service's core: the engine thread, the state machine, the data bank and the function
mapper that both the TCP server and the dashboard call.

The engine runs in its own thread, paced to the source's frame rate, so that no client can delay
it: each frame's snapshot gets its zone events, is recorded, then handed to the asyncio loop, which
stamps it with its publication time, validity and health, updates the data bank (the latest
snapshot) and queues updates for the subscribers. Everything that touches the engine (state
changes, parameter changes) runs in the engine thread between frames. :meth:`Service.watch`, on
the loop, sends the heartbeats and raises ``deadline_missed`` when frame sets stop coming.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import dataclasses
import hmac
import json
import logging
import math
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field

from mhtrack.config import AreasConfig, ConfigError, ServerConfig
from mhtrack.health import Health
from mhtrack.server import protocol as P
from mhtrack.server.zones import Zone, ZoneError, ZoneMonitor
from mhtrack.snapshot import Snapshot

log = logging.getLogger("mhtrack.server")

RUNNING, STANDBY, STOPPED = "running", "standby", "stopped"
EVENT_HISTORY = 1000
ENGINE_CALL_TIMEOUT_S = 10.0
# An engine that fails this many frames in a row, recovering after each, fails for good (a device
# lost, a source gone): it stops visibly rather than reset the tracking at every frame.
FAILED_FRAMES_TO_STOP = 3
NO_FRAME_YET = "no frame set processed yet"


@dataclass
class Subscription:
    """One subscription of a client: what it wants and when it last got an update."""

    number: int
    every_s: float = 0.0
    ids: tuple[int, ...] | None = None
    fields: tuple[str, ...] | None = None
    zone: str | None = None
    events: bool = True
    last_sent: float = -math.inf

    def key(self):
        return (self.ids, self.fields, self.zone)


class _UpdateBodies:
    """One frame's update bodies, shared by every subscriber: each target is serialised once per
    distinct field set and each body once per distinct selection (ids, fields, zone), so that the
    cost of a frame grows with what the subscribers ask for, not with how many ask it."""

    def __init__(self, service: Service, snapshot: Snapshot):
        self.service = service
        self.snapshot = snapshot
        head = json.dumps({**snapshot.freshness(), "state": service.state}, separators=(",", ":"))
        self.head = head[1:-1].encode() + b',"targets":['
        self._targets: dict = {}  # fields -> {target id: its JSON}
        self._bodies: dict = {}   # Subscription.key() -> body

    def body(self, sub: Subscription) -> bytes:
        """The update's JSON after ``{"type":...,"sub":...,"dropped":...,`` (with its newline)."""
        body = self._bodies.get(sub.key())
        if body is None:
            body = self._bodies[sub.key()] = self._build(sub)
        return body

    def _build(self, sub: Subscription) -> bytes:
        texts = self._targets.setdefault(sub.fields, {})
        parts = []
        for t in self.service.select(self.snapshot, sub.ids, sub.zone):
            text = texts.get(t.id)
            if text is None:
                text = texts[t.id] = json.dumps(t.to_dict(sub.fields), separators=(",", ":")).encode()
            parts.append(text)
        return self.head + b",".join(parts) + b"]}\n"


@dataclass(eq=False)
class Session:
    """A client's subscriptions; the transport gives ``push`` (bounded, drops the oldest)."""

    push: object
    subscriptions: dict = field(default_factory=dict)
    next_number: int = 1
    dropped: int = 0


class Service:
    """Runs an engine and answers commands.

    Args:
        engine: an object following :class:`mhtrack.snapshot.Engine`.
        settings: the [server] section (token, zones, max_subscriptions); without a token one is
            generated (``token_generated``), which control then needs.
        areas: the [areas] the dashboard draws where the engine holds none of its own (default: none).
        recorder: optional :class:`mhtrack.recorder.Recorder` that gets every snapshot and event.
        state: the state to begin in (running, standby or stopped).
    """

    def __init__(self, engine, settings: ServerConfig, areas: AreasConfig | None = None, recorder=None,
                 state: str = RUNNING):
        if state not in (RUNNING, STANDBY, STOPPED):
            raise ValueError(f"state must be running, standby or stopped, got {state!r}")
        self.engine = engine
        self.settings = settings
        self.areas = areas or AreasConfig()
        self.recorder = recorder
        self.zones = ZoneMonitor(Zone.from_config(z) for z in settings.zone)
        # never open to whoever can connect: without a token configured, a random one, which
        # serve() prints and writes to a file only the user can read
        self.token_generated = not settings.token
        self.token = settings.token or secrets.token_urlsafe(32)
        self.latest = Snapshot(frame=-1, timestamp=0.0, health=Health(notes=(NO_FRAME_YET,)))
        self.events = collections.deque(maxlen=EVENT_HISTORY)
        self.sessions: set[Session] = set()
        self._engine_latest = self.latest  # the engine thread's own view of the last frame
        self.publish_times = collections.deque(maxlen=4096)
        self._state = state
        self._reason: str | None = None
        self._stopped_before = state == STOPPED
        self._failed_frames = 0  # frames in a row whose step raised
        # monotonic time of the last frame set processed, or of the last start: the deadline runs from it
        self._progress_at = time.monotonic()
        self._deadline_missed = False  # loop thread's
        self._cond = threading.Condition()
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._shutdown = False
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handlers = {name: getattr(self, f"_cmd_{name}") for name in P.COMMANDS}

    # engine thread ------------------------------------------------------------------------

    @property
    def state(self) -> str:
        return self._state

    def start_engine(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start the engine thread; its snapshots are published on ``loop``."""
        self._loop = loop
        self._thread = threading.Thread(target=self._run, name="mhtrack-engine", daemon=True)
        self._thread.start()

    def shutdown(self, timeout_s: float = 5.0) -> None:
        with self._cond:
            self._shutdown = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
        close = getattr(self.engine, "close", None)
        if close is not None:
            close()

    def call_in_engine(self, fn) -> concurrent.futures.Future:
        """Run ``fn()`` in the engine thread between two frames."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._calls.put((fn, future))
        with self._cond:
            self._cond.notify_all()
        return future

    def _run_calls(self) -> None:
        while True:
            try:
                fn, future = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                future.set_result(fn())
            except Exception as exc:  # handed to the caller, who turns it into an error answer
                future.set_exception(exc)

    def _run(self) -> None:
        fps = float(getattr(self.engine, "fps", 0.0) or 0.0)
        period = 1.0 / fps if fps > 0 else 0.0
        next_t = None
        while True:
            self._run_calls()
            with self._cond:
                if self._shutdown:
                    return
                if self._state != RUNNING:
                    next_t = None
                    self._cond.wait(0.1)
                    continue
                now = time.monotonic()
                if next_t is not None and now < next_t:
                    self._cond.wait(next_t - now)  # a state change or call wakes it early
                    continue
            base = next_t if next_t is not None else time.monotonic()
            try:
                self._one_frame()
                self._failed_frames = 0
            except Exception as exc:
                log.exception("frame failed")
                # its text may show paths, configuration or data: clients get its kind, the log the rest
                self._frame_failed(f"engine error: {type(exc).__name__}")
                continue
            next_t = base + period
            if next_t < time.monotonic() - period:
                next_t = None  # far behind (a slow frame): no burst to catch up

    def _frame_failed(self, reason: str) -> None:
        """Engine thread: a frame raised. An engine with ``recover`` starts its tracking afresh from
        the next frame, the source's position and the background model kept, and a
        ``tracker_reset`` event says so; one without, or after ``FAILED_FRAMES_TO_STOP`` failed
        frames in a row, stops visibly (clients see the reason) rather than hang."""
        self._failed_frames += 1
        recover = getattr(self.engine, "recover", None)
        if recover is not None and self._failed_frames < FAILED_FRAMES_TO_STOP:
            try:
                recover()
            except Exception:
                log.exception("recovery failed")
            else:
                self._emit({"type": "tracker_reset", "frame": self._engine_latest.frame, "reason": reason})
                return
        self._failed_frames = 0
        self._change_state(STOPPED, reason)

    def _one_frame(self) -> None:
        read_at = time.time()  # the engine reads the frame set first: its capture time, unless it knows better
        snapshot = self.engine.step()
        if snapshot is None:
            self._emit({"type": "source_ended", "frame": self._engine_latest.frame})
            self._change_state(STOPPED, "source ended")
            return
        if snapshot.capture_time is None:
            snapshot = dataclasses.replace(snapshot, capture_time=read_at)
        snapshot = self.zones.process(snapshot)
        if self.recorder is not None:
            self.recorder.write(snapshot)
        self._engine_latest = snapshot
        self._to_loop(self._publish, snapshot, time.monotonic())

    def _to_loop(self, fn, *args) -> None:
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(fn, *args)
            except RuntimeError:  # the loop closed meanwhile: nobody listens any more
                pass

    def _emit(self, event: dict) -> None:
        if self.recorder is not None:
            self.recorder.write_event(event)
        self._to_loop(self._publish_events, [event])

    def _emit_here(self, event: dict) -> None:
        """Loop thread: record and publish an event the loop raises, at once."""
        if self.recorder is not None:
            self.recorder.write_event(event)
        self._publish_events([event])

    def _change_state(self, state: str, reason: str | None = None) -> dict:
        """Engine thread: apply a state change."""
        before = self._state
        if state == RUNNING and before != RUNNING:
            if self._stopped_before and hasattr(self.engine, "reset"):
                self.engine.reset()
            self._stopped_before = False
        empty = None
        if state == STOPPED and before != STOPPED:
            self._stopped_before = True
            last = self._engine_latest
            gone = self.zones.update(last.frame, ())
            empty = Snapshot(frame=last.frame, timestamp=last.timestamp, lighting=last.lighting,
                             background_update=last.background_update, capture_time=last.capture_time,
                             health=last.health)
            for e in gone:
                self._emit(e)
        with self._cond:
            if state == RUNNING and before != RUNNING:
                self._progress_at = time.monotonic()  # no frame set was due while it did not run
            self._state = state
            self._reason = reason
            self._cond.notify_all()
        if empty is not None:  # after the state, which its health shows
            self._to_loop(self._publish, empty, None)
        if before != state:
            self._emit({"type": "state", "frame": self._engine_latest.frame, "state": state, "reason": reason})
        return {"state": state, "previous": before}

    # loop thread --------------------------------------------------------------------------

    def _publish(self, snapshot: Snapshot, published_at: float | None) -> None:
        """Publish a snapshot: a frame set the engine processed at monotonic time ``published_at``,
        or (None) the empty one of a stop."""
        if published_at is not None:
            self.publish_times.append(published_at)
            if self._deadline_missed:
                self._deadline_missed = False
                self._emit_here({"type": "frames_resumed", "frame": snapshot.frame,
                                 "stalled_ms": round(1e3 * (published_at - self._progress_at), 1)})
            self._progress_at = published_at
        snapshot = self._stamped(snapshot, published_at is not None)
        self.latest = snapshot
        now = time.monotonic()
        bodies = _UpdateBodies(self, snapshot)
        for session in list(self.sessions):
            for sub in list(session.subscriptions.values()):
                if published_at is not None and now - sub.last_sent < sub.every_s - 1e-3:
                    continue
                sub.last_sent = now
                session.push(b'{"type":"targets","sub":%d,"dropped":%d,%s'
                             % (sub.number, session.dropped, bodies.body(sub)))
        self._publish_events(snapshot.events)

    def _stamped(self, snapshot: Snapshot, frame_set: bool) -> Snapshot:
        """``snapshot`` with its publication time, validity and the service's part of its health;
        ``frame_set``: it is a frame set's (else the empty one of a stop, which keeps the last lag)."""
        now = time.time()
        capture = snapshot.capture_time
        if not frame_set:
            lag_ms = self.latest.health.lag_ms
        else:
            lag_ms = 0.0 if capture is None else max(0.0, 1e3 * (now - capture))
        valid_until = None if capture is None else capture + self.settings.lifespan_ms / 1e3
        health = self._service_health(snapshot.health, valid_until, now, lag_ms=lag_ms,
                                      lag_limit_ms=self.settings.deadline_ms)
        return dataclasses.replace(snapshot, publish_time=now, valid_until=valid_until, health=health)

    def health(self) -> Health:
        """The health now: the last frame set's, with the service's state, the deadline and whether
        its positions have expired."""
        return self._service_health(self.latest.health, self.latest.valid_until, time.time())

    def _service_health(self, health: Health, valid_until: float | None, now: float, **more) -> Health:
        """``health`` with the service's part at Unix time ``now``: its state, the deadline, and
        whether positions valid until ``valid_until`` have expired; ``more`` fields replaced too."""
        return dataclasses.replace(health, state=self._state, deadline_missed=self._deadline_missed,
                                   expired=valid_until is not None and now > valid_until, **more)

    def freshness(self) -> dict:
        """The freshness fields of the latest snapshot (docs/protocol.md), with the health now and
        ``age_ms``, milliseconds since its capture: what every answer about it carries."""
        s = self.latest
        age = None if s.capture_time is None else round(1e3 * (time.time() - s.capture_time), 3)
        return {**s.freshness(), "age_ms": age, "health": self.health().to_dict()}

    async def watch(self) -> None:
        """Loop thread, until cancelled: a heartbeat every [server] heartbeat_ms to every client
        holding a subscription, and ``deadline_missed`` once no frame set has been processed
        within [server] deadline_ms while running (the health is not ok until one is)."""
        beat_s, deadline_s = self.settings.heartbeat_ms / 1e3, self.settings.deadline_ms / 1e3
        next_beat = time.monotonic() + beat_s
        while True:
            now = time.monotonic()
            watching = self._state == RUNNING and not self._deadline_missed
            if watching and now >= self._progress_at + deadline_s:
                self._deadline_missed = True
                self._emit_here({"type": "deadline_missed", "frame": self.latest.frame,
                                 "deadline_ms": self.settings.deadline_ms})
                next_beat = now  # the health changed: the subscribers hear it at once
            if now >= next_beat:
                self._heartbeat()
                next_beat += beat_s
                if next_beat <= now:  # the loop was held up: no burst to catch up
                    next_beat = now + beat_s
            wake = next_beat
            if self._state == RUNNING and not self._deadline_missed:
                wake = min(wake, self._progress_at + deadline_s)
            await asyncio.sleep(max(0.0, wake - time.monotonic()))

    def _heartbeat(self) -> None:
        """Loop thread: one heartbeat to each client holding a subscription (one per client, not
        per subscription: it is about the tracker, not about a selection of its targets)."""
        listening = [session for session in self.sessions if session.subscriptions]
        if not listening:
            return
        body = json.dumps({"time": time.time(), **self.freshness(), "state": self._state},
                          separators=(",", ":"))[1:].encode() + b"\n"
        for session in listening:
            session.push(b'{"type":"heartbeat","dropped":%d,%s' % (session.dropped, body))

    def _publish_events(self, events) -> None:
        if not events:
            return
        self.events.extend(events)
        texts = [json.dumps(e, default=str).encode() for e in events]  # once, whoever subscribes
        for session in list(self.sessions):
            for sub in list(session.subscriptions.values()):
                if sub.events:
                    for text in texts:
                        session.push(b'{"type":"event","sub":%d,"event":%s}\n' % (sub.number, text))

    def select(self, snapshot: Snapshot, ids, zone_name):
        """The targets of ``snapshot`` with an id in ``ids`` (None = all) relevant to the zone."""
        targets = snapshot.targets
        if ids is not None:
            wanted = set(ids)
            targets = [t for t in targets if t.id in wanted]
        if zone_name is not None:
            zone = self.zones.get(zone_name)
            targets = [t for t in targets if zone is not None and zone.relevant(t.position[0], t.position[1])]
        return list(targets)

    def measured_fps(self, window_s: float = 2.0) -> float:
        """Frames per second over the last ``window_s`` seconds of published frames."""
        times = self.publish_times
        if len(times) < 2 or time.monotonic() - times[-1] > 1.0:
            return 0.0
        recent = [t for t in times if t >= times[-1] - window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    async def execute(self, request: P.Request, session: Session | None):
        """Run one request (the function mapper); raises :class:`ProtocolError` for an error answer."""
        cmd = request.command
        if cmd.control and not self.token_ok(request.token):
            raise P.ProtocolError(P.UNAUTHORIZED, f"{cmd.name} needs the server's token", request.id)
        try:
            return await self._handlers[cmd.name](request.args, session)
        except P.ProtocolError as exc:
            exc.request_id = request.id
            raise

    def token_ok(self, token: str | None) -> bool:
        """Whether ``token`` is the server's (compared in constant time). A JSON string may hold
        lone surrogates, which a plain encode() refuses; the server's own token cannot."""
        return hmac.compare_digest((token or "").encode("utf-8", "surrogatepass"), self.token.encode())

    async def _in_engine(self, fn):
        return await asyncio.wait_for(asyncio.wrap_future(self.call_in_engine(fn)), ENGINE_CALL_TIMEOUT_S)

    # the commands ----------------------------------------------------------------------------

    async def _cmd_ping(self, args, session):
        return {"pong": True, "time": time.time()}

    def state_dict(self, session: Session | None = None) -> dict:
        s = self.latest
        return {"state": self._state, "reason": self._reason, **self.freshness(),
                "fps": round(self.measured_fps(), 3) if self._state == RUNNING else 0.0,
                "source_fps": float(getattr(self.engine, "fps", 0.0) or 0.0),
                "cameras": list(self.engine.cameras), "lighting": dict(s.lighting),
                "background_update": s.background_update, "timings_ms": dict(s.timings_ms),
                "targets": len(s.targets), "clients": len(self.sessions),
                "dropped": session.dropped if session is not None else 0,
                "recording": str(self.recorder.run_dir) if self.recorder is not None else None}

    async def _cmd_get_state(self, args, session):
        return self.state_dict(session)

    async def _cmd_get_targets(self, args, session):
        s = self.latest
        targets = self.select(s, args.get("ids"), args.get("zone"))
        if "zone" in args and self.zones.get(args["zone"]) is None:
            raise P.ProtocolError(P.NOT_FOUND, f"no zone named {args['zone']!r}")
        return {**self.freshness(), "targets": [t.to_dict(args.get("fields")) for t in targets]}

    async def _cmd_get_target(self, args, session):
        t = self.latest.target(args["target"])
        if t is None:
            raise P.ProtocolError(P.NOT_FOUND, f"no target {args['target']} in frame {self.latest.frame}")
        return {**self.freshness(), "target": t.to_dict(args.get("fields"))}

    async def _cmd_subscribe(self, args, session):
        if session is None:
            raise P.ProtocolError(P.BAD_REQUEST, "subscribe needs a TCP connection")
        if "zone" in args and self.zones.get(args["zone"]) is None:
            raise P.ProtocolError(P.NOT_FOUND, f"no zone named {args['zone']!r}")
        limit = self.settings.max_subscriptions
        if len(session.subscriptions) >= limit:  # each one costs every frame: bounded per client
            raise P.ProtocolError(P.TOO_MANY_SUBSCRIPTIONS, f"a client may hold {limit} subscriptions; "
                                  "unsubscribe one first")
        sub = Subscription(number=session.next_number, every_s=float(args.get("every_ms", 0.0)) / 1000.0,
                           ids=tuple(args["ids"]) if "ids" in args else None,
                           fields=tuple(args["fields"]) if "fields" in args else None,
                           zone=args.get("zone"), events=args.get("events", True))
        session.next_number += 1
        session.subscriptions[sub.number] = sub
        return {"sub": sub.number}

    async def _cmd_unsubscribe(self, args, session):
        if session is None:
            raise P.ProtocolError(P.BAD_REQUEST, "unsubscribe needs a TCP connection")
        if "sub" in args:
            if session.subscriptions.pop(args["sub"], None) is None:
                raise P.ProtocolError(P.NOT_FOUND, f"no subscription {args['sub']}")
            return {"removed": [args["sub"]]}
        removed = sorted(session.subscriptions)
        session.subscriptions.clear()
        return {"removed": removed}

    async def _cmd_start(self, args, session):
        return await self._in_engine(lambda: self._change_state(RUNNING))

    async def _cmd_stop(self, args, session):
        return await self._in_engine(lambda: self._change_state(STOPPED, "stopped by a client"))

    async def _cmd_standby(self, args, session):
        return await self._in_engine(lambda: self._change_state(STANDBY, "standby by a client"))

    async def _cmd_get_params(self, args, session):
        return self.engine.get_params()

    async def _cmd_set_param(self, args, session):
        key, value = args["key"], args["value"]
        try:
            await self._in_engine(lambda: self.engine.set_param(key, value))
        except ConfigError as exc:  # one line, whatever the number of problems
            raise P.ProtocolError(P.INVALID_VALUE, "; ".join(exc.problems)) from None
        return {"key": key, "value": self.engine.get_params().get(key, value)}

    async def _cmd_get_zones(self, args, session):
        return {"zones": [z.to_json() for z in self.zones.zones()],
                "intruding": [{"zone": z, "id": i} for z, i in self.zones.intruding()]}

    async def _cmd_set_zone(self, args, session):
        try:
            zone = Zone.from_json(args["zone"])
        except ZoneError as exc:
            raise P.ProtocolError(P.INVALID_VALUE, str(exc)) from None
        self.zones.set_zone(zone)
        return zone.to_json()

    async def _cmd_remove_zone(self, args, session):
        if not self.zones.remove_zone(args["name"]):
            raise P.ProtocolError(P.NOT_FOUND, f"no zone named {args['name']!r}")
        return {"removed": args["name"]}

    async def _cmd_get_events(self, args, session):
        since = args.get("since")
        events = [e for e in self.events if since is None or e.get("frame", -1) > since]
        return {"frame": self.latest.frame, "events": events}

    async def _cmd_commands(self, args, session):
        return {"commands": P.command_table()}
