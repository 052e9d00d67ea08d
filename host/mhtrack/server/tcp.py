"""The TCP target server (asyncio): newline-delimited JSON requests and answers, pushed updates.

Per client, answers and pushed updates are queued separately: answers are never dropped (a client
that sends requests without reading the answers is simply not read from once ``ANSWER_BACKLOG``
answers wait), pushed updates sit in a bounded queue whose oldest entries are dropped and counted
when the client does not keep up. Each client has its own writer task, so a stalled client delays
nobody else, and the engine runs in its own thread. A client's requests are handled one per turn
of the loop, so that a flooding client takes its share of the loop, not all of it.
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
READ_CHUNK = 65536


class Connection:
    """One client: reads request lines, answers them in order, forwards its subscriptions."""

    def __init__(self, service: Service, reader, writer, limits: ServerConfig):
        self.service = service
        self.reader = reader
        self.writer = writer
        self.max_line_bytes = limits.max_line_bytes
        self.answers: collections.deque = collections.deque()
        self.updates: collections.deque = collections.deque(maxlen=limits.queue_length)
        self.session = Session(push=self.push)
        self._wake = asyncio.Event()
        self._room = asyncio.Event()
        self._room.set()
        self.closed = False

    def push(self, message: bytes) -> None:
        """Queue a pushed update; when the queue is full the oldest is dropped and counted."""
        if self.closed:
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
            while not self.closed:
                chunk = await self.reader.read(READ_CHUNK)
                if not chunk:
                    return
                *lines, rest = chunk.split(b"\n")
                if lines:
                    lines[0] = b"" if skipping else bytes(partial) + lines[0]
                    partial, skipping = bytearray(), False
                if not skipping:
                    partial += rest
                for line in lines:
                    if self.closed:
                        return
                    await self._handle_line(line)
                    await asyncio.sleep(0)  # one request per turn: a flood shares the loop with the others
                if not skipping and len(partial) > self.max_line_bytes:
                    self._answer(self._too_long())
                    partial, skipping = bytearray(), True
        except (ConnectionError, OSError):
            return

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
            result = await self.service.execute(request, self.session)
            self._answer(P.answer(request.id, result))
        except P.ProtocolError as exc:
            self._answer(P.error(exc.request_id, exc.code, exc.message))
        except Exception as exc:  # a bug must not take the server or the connection down
            log.exception("command failed")
            rid = request.id if request is not None else None
            self._answer(P.error(rid, P.INTERNAL, f"{type(exc).__name__}: {exc}"))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._wake.set()
        self._room.set()
        self.writer.transport.abort()


class TcpServer:
    """Accepts clients (at most [server] max_clients of ``limits``) and runs a :class:`Connection` for each."""

    def __init__(self, service: Service, host: str, port: int, limits: ServerConfig):
        self.service = service
        self.host, self.port = host, port
        self.limits = limits
        self.connections: set[Connection] = set()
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

    async def _serve_client(self, reader, writer) -> None:
        if len(self.connections) >= self.limits.max_clients:
            try:
                writer.write(P.error(None, P.TOO_MANY_CLIENTS, f"the server takes {self.limits.max_clients} clients"))
                writer.close()  # a FIN after the answer, so that the client reads it
                await asyncio.wait_for(writer.wait_closed(), 1.0)
            except (ConnectionError, OSError, asyncio.TimeoutError):
                writer.transport.abort()
            return
        conn = Connection(self.service, reader, writer, self.limits)
        self.connections.add(conn)
        self.service.sessions.add(conn.session)
        writer_task = asyncio.create_task(conn.write_loop())
        try:
            await conn.read_loop()
            # the client closed its side: give the answers already queued up to a second to go out
            for _ in range(100):
                if conn.closed or not (conn.answers or writer.transport.get_write_buffer_size()):
                    break
                await asyncio.sleep(0.01)
        finally:
            self.service.sessions.discard(conn.session)
            self.connections.discard(conn)
            conn.close()
            writer_task.cancel()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for conn in list(self.connections):
            conn.close()
        if self._handlers:
            await asyncio.wait(list(self._handlers), timeout=2.0)
        if self._server is not None:
            await self._server.wait_closed()
