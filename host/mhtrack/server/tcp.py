"""The TCP target server (asyncio): newline-delimited JSON requests and answers, pushed updates.

Per client, answers and pushed updates are queued separately: answers are never dropped (a client
that sends requests without reading the answers is simply not read from once ``ANSWER_BACKLOG``
answers wait), pushed updates sit in a bounded queue whose oldest entries are dropped and counted
when the client does not keep up. Each client has its own writer task, so a stalled client delays
nobody else, and the engine runs in its own thread. A client's requests are handled 16 per turn
of the loop, so that a flooding client takes its share of the loop, not all of it, and their
answers leave in one write.

Places are bounded ([server] max_clients in all, max_clients_per_peer from one address), and a
connection that sends no valid request within idle_timeout_s is closed, so that connections that
only hold a place give it back. One more place is kept for a connection whose first request
carries the server's token: an operator still gets in to stop the cell while others hold every
place.
"""

from __future__ import annotations

import asyncio
import collections
import logging

from mhtrack.config import ServerConfig
from mhtrack.server import protocol as P
from mhtrack.server.service import Service, Session

log = logging.getLogger("mhtrack.server")

ANSWER_BACKLOG = 64     # answers waiting before the client's requests are no longer read
WRITE_BATCH = 64        # messages written per drain
# requests handled before a connection yields to the loop: their answers then leave in one write,
# where one write per answer cost a flood more than the requests themselves
REQUESTS_PER_TURN = 16
READ_CHUNK = 65536
FAREWELL_S = 1.0        # how long a closing connection's last answers may take to go out


class Connection:
    """One client: reads request lines, answers them in order, forwards its subscriptions.

    ``reserved``: why it got no ordinary place (None: it has one); it then holds the place kept for
    the token, so its first request must carry it.
    """

    def __init__(self, service: Service, reader, writer, limits: ServerConfig, reserved: str | None = None):
        self.service = service
        self.reader = reader
        self.writer = writer
        self.max_line_bytes = limits.max_line_bytes
        self.idle_timeout_s = limits.idle_timeout_s
        self.reserved = reserved
        self.answers: collections.deque = collections.deque()
        self.updates: collections.deque = collections.deque(maxlen=limits.queue_length)
        self.session = Session(push=self.push)
        self._idle_deadline = asyncio.get_running_loop().time() + limits.idle_timeout_s
        self._wake = asyncio.Event()
        self._room = asyncio.Event()
        self._room.set()
        self.active = False   # it has sent a valid request: a client, however quiet from now on
        self.closing = False  # refused: nothing more is read, it closes once its answers are out
        self.closed = False

    def push(self, message: bytes) -> None:
        """Queue a pushed update; when the queue is full the oldest is dropped and counted."""
        if self.closed or self.closing:
            return
        if len(self.updates) == self.updates.maxlen:
            self.session.dropped += 1
        self.updates.append(message)
        self._wake.set()

    def _answer(self, message: bytes) -> None:
        self.answers.append(message)
        if len(self.answers) >= ANSWER_BACKLOG:
            self._room.clear()
        self._wake.set()

    def refuse(self, request_id, code: str, message: str) -> None:
        """Answer one last error and close: the answers queued before it still go out, updates
        no longer, and nothing more is read."""
        self._answer(P.error(request_id, code, message))
        self.updates.clear()
        self.closing = True

    async def write_loop(self) -> None:
        try:
            while not self.closed:
                await self._wake.wait()
                self._wake.clear()
                while self.answers or self.updates:
                    batch = []
                    while (self.answers or self.updates) and len(batch) < WRITE_BATCH:
                        batch.append(self.answers.popleft() if self.answers else self.updates.popleft())
                    if len(self.answers) < ANSWER_BACKLOG:
                        self._room.set()
                    self.writer.write(b"".join(batch))
                    await self.writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            self.close()

    async def read_loop(self) -> None:
        partial = bytearray()  # the start of the next line: appended to, not copied anew at each read
        skipping = False       # inside an over-long line: the rest of it is dropped
        try:
            while not (self.closed or self.closing):
                chunk = await self._read()
                if not chunk:
                    return
                *lines, rest = chunk.split(b"\n")
                if lines:
                    lines[0] = b"" if skipping else bytes(partial) + lines[0]
                    partial, skipping = bytearray(), False
                if not skipping:
                    partial += rest
                for n, line in enumerate(lines, 1):
                    if self.closed or self.closing:
                        return
                    await self._handle_line(line)
                    if n % REQUESTS_PER_TURN == 0:  # a flood shares the loop with the others
                        await asyncio.sleep(0)
                if not skipping and len(partial) > self.max_line_bytes:
                    self._answer(self._too_long())
                    partial, skipping = bytearray(), True
        except (ConnectionError, OSError):
            return

    async def _read(self) -> bytes:
        """The next bytes (b"" at the end); until its first valid request only up to the idle deadline."""
        if self.active:
            return await self.reader.read(READ_CHUNK)
        left = self._idle_deadline - asyncio.get_running_loop().time()
        try:
            return await asyncio.wait_for(self.reader.read(READ_CHUNK), max(left, 0.0))
        except asyncio.TimeoutError:
            self.refuse(None, P.IDLE_TIMEOUT, f"no valid request within {self.idle_timeout_s:g} s")
            return b""

    def _too_long(self) -> bytes:
        return P.error(None, P.LINE_TOO_LONG, f"request line longer than {self.max_line_bytes} bytes")

    async def _handle_line(self, line: bytes) -> None:
        await self._room.wait()
        if len(line) > self.max_line_bytes:
            self._answer(self._too_long())
            return
        line = line.strip()
        if not line:
            return
        request = None
        try:
            request = P.parse_request(line)
            if self.active or self._admit(request):
                self._answer(P.answer(request.id, await self.service.execute(request, self.session)))
        except P.ProtocolError as exc:
            if self.reserved and not self.active:
                self._refuse_place(exc.request_id)
            else:
                self._answer(P.error(exc.request_id, exc.code, exc.message))
        except Exception:  # a bug must not take the server or the connection down
            log.exception("command failed")
            rid = request.id if request is not None else None
            self._answer(P.internal_error(rid))

    def _admit(self, request: P.Request) -> bool:
        """A first valid request makes the connection a client; in the reserved place only one
        with the token, else the connection is closed."""
        if self.reserved and not self.service.token_ok(request.token):
            self._refuse_place(request.id)
            return False
        self.active = True
        return True

    def _refuse_place(self, request_id) -> None:
        self.refuse(request_id, P.TOO_MANY_CLIENTS,
                    f"{self.reserved}; the place kept for the operator needs the server's token with "
                    "the first request")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._wake.set()
        self._room.set()
        self.writer.transport.abort()


def _peer(writer) -> str:
    """The client's address (without its port): what max_clients_per_peer counts."""
    name = writer.get_extra_info("peername")
    return str(name[0]) if name else "?"


async def _turn_away(writer, message: str) -> None:
    """Tell a connection that gets no place why, then close it."""
    try:
        writer.write(P.error(None, P.TOO_MANY_CLIENTS, message))
        writer.close()  # a FIN after the answer, so that the client reads it
        await asyncio.wait_for(writer.wait_closed(), FAREWELL_S)
    except (ConnectionError, OSError, asyncio.TimeoutError):
        writer.transport.abort()


class TcpServer:
    """Accepts clients within the [server] limits of ``limits`` and runs a :class:`Connection` for each."""

    def __init__(self, service: Service, host: str, port: int, limits: ServerConfig):
        self.service = service
        self.host, self.port = host, port
        self.limits = limits
        self.connections: set[Connection] = set()
        self.per_peer: collections.Counter = collections.Counter()
        self.reserved: Connection | None = None  # the connection in the place kept for the token
        self._handlers: set[asyncio.Task] = set()
        self._server: asyncio.AbstractServer | None = None

    async def start(self) -> tuple[str, int]:
        """Bind and listen; returns the bound (host, port) (port 0 picks a free one)."""
        self._server = await asyncio.start_server(self._handle, self.host, self.port, limit=READ_CHUNK)
        host, port = self._server.sockets[0].getsockname()[:2]
        self.port = port
        return host, port

    async def _handle(self, reader, writer) -> None:
        task = asyncio.current_task()
        self._handlers.add(task)
        try:
            await self._serve_client(reader, writer)
        finally:
            self._handlers.discard(task)

    def _no_place(self, peer: str) -> str | None:
        """Why a new connection from ``peer`` gets no ordinary place (None: it gets one)."""
        ordinary = len(self.connections) - (self.reserved is not None)
        if ordinary >= self.limits.max_clients:
            return f"the server takes {self.limits.max_clients} clients"
        if self.per_peer[peer] >= self.limits.max_clients_per_peer:
            return f"the server takes {self.limits.max_clients_per_peer} clients from {peer}"
        return None

    async def _serve_client(self, reader, writer) -> None:
        peer = _peer(writer)
        why = self._no_place(peer)
        if why is not None and self.reserved is not None:
            await _turn_away(writer, why)
            return
        conn = Connection(self.service, reader, writer, self.limits, reserved=why)
        self._add(conn, peer)
        writer_task = asyncio.create_task(conn.write_loop())
        try:
            await conn.read_loop()
            # the client closed its side or was refused: its queued answers get a second to go out
            for _ in range(int(FAREWELL_S * 100)):
                if conn.closed or not (conn.answers or writer.transport.get_write_buffer_size()):
                    break
                await asyncio.sleep(0.01)
        finally:
            self._remove(conn, peer)
            conn.close()
            writer_task.cancel()

    def _add(self, conn: Connection, peer: str) -> None:
        self.connections.add(conn)
        self.per_peer[peer] += 1
        if conn.reserved:
            self.reserved = conn
        self.service.sessions.add(conn.session)

    def _remove(self, conn: Connection, peer: str) -> None:
        self.service.sessions.discard(conn.session)
        if self.reserved is conn:
            self.reserved = None
        self.per_peer[peer] -= 1
        if not self.per_peer[peer]:
            del self.per_peer[peer]
        self.connections.discard(conn)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for conn in list(self.connections):
            conn.close()
        if self._handlers:
            await asyncio.wait(list(self._handlers), timeout=2.0)
        if self._server is not None:
            await self._server.wait_closed()
