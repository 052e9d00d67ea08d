"""Python client of the target server (``mhtrack client`` on the command line).

    from mhtrack.client import Client
    with Client("127.0.0.1", 7700, token="secret") as c:
        print(c.request("get_state"))
        c.subscribe(every_ms=100, fields=["id", "position"])
        for msg in c.updates(count=10):  # updates, events and heartbeats
            if msg["type"] != "event" and not msg["health"]["ok"]:
                print("treat the workspace as occupied:", msg["health"]["problems"])
            elif msg["type"] == "targets":
                print(msg["frame"], msg["targets"])

``request`` returns the answer's ``result`` or raises :class:`ClientError` with the server's error
code; pushed updates that arrive while waiting for an answer are kept for ``next_update``. The
server closes a connection whose first request does not come within its idle timeout ([server]
idle_timeout_s, 10 s by default), so connect when there is something to ask.
"""

from __future__ import annotations

import collections
import json
import reprlib
import socket
import time

MAX_LINE_BYTES = 64 * 1024 * 1024


class ClientError(Exception):
    """An error answer (``code``, ``message``) or a broken connection (code ``connection``)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class Client:
    """A blocking connection to the target server.

    Args:
        host, port: the server's address.
        token: sent with every request (control commands need it: the server always has one).
        timeout: seconds to wait for the connection and for each answer.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 7700, token: str | None = None, timeout: float = 5.0):
        self.token = token
        self.timeout = timeout
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise ClientError("connection", f"cannot connect to {host}:{port} ({exc.strerror or exc})") from None
        except UnicodeError:  # the resolver's IDNA encoding refuses the name (a label over 63 characters)
            raise ClientError("connection", f"cannot connect: {reprlib.repr(host)} is not a host name") from None
        self._buf = b""
        self._next_id = 1
        self.pending: collections.deque = collections.deque()

    def send(self, message: dict) -> None:
        """Send one raw request object."""
        try:
            self.sock.sendall((json.dumps(message) + "\n").encode())
        except OSError as exc:  # the server closed meanwhile (e.g. refusing a client too many)
            raise ClientError("connection", f"the connection broke ({exc.strerror or exc})") from None

    def request(self, cmd, **args):
        """Send ``cmd`` (name or number) with ``args`` and return the answer's result."""
        rid = self._next_id
        self._next_id += 1
        message = {"id": rid, "cmd": cmd, **args}
        if self.token is not None:
            message["token"] = self.token
        self.send(message)
        deadline = time.monotonic() + self.timeout
        while True:
            msg = self._read(deadline)
            if "type" in msg and "id" not in msg:
                self.pending.append(msg)
                continue
            if msg.get("id") != rid:
                if msg.get("ok") is False:  # an error about no request of ours (e.g. too many clients)
                    raise ClientError(msg["error"]["code"], msg["error"]["message"])
                continue
            if msg.get("ok"):
                return msg.get("result")
            raise ClientError(msg["error"]["code"], msg["error"]["message"])

    def subscribe(self, **args) -> int:
        """Start a subscription (``every_ms``, ``ids``, ``fields``, ``zone``, ``events``); returns its number."""
        return self.request("subscribe", **args)["sub"]

    def next_update(self, timeout: float | None = None) -> dict:
        """The next pushed message: ``{"type": "targets", ...}``, ``{"type": "event", ...}`` or
        ``{"type": "heartbeat", ...}`` (docs/protocol.md)."""
        if self.pending:
            return self.pending.popleft()
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            msg = self._read(deadline)
            if "type" in msg and "id" not in msg:
                return msg

    def updates(self, count: int, timeout: float | None = None):
        """Yield ``count`` pushed messages."""
        for _ in range(count):
            yield self.next_update(timeout)

    def _read(self, deadline: float) -> dict:
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no message from the server in time")
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                raise TimeoutError("no message from the server in time") from None
            except OSError as exc:
                raise ClientError("connection", f"the connection broke ({exc.strerror or exc})") from None
            if not chunk:
                raise ClientError("connection", "the server closed the connection")
            self._buf += chunk
            if len(self._buf) > MAX_LINE_BYTES:
                raise ClientError("connection", "message longer than the client accepts")
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            msg = json.loads(line)
        except ValueError:  # not JSON, not UTF-8 or an integer past 4300 digits
            msg = None
        if not isinstance(msg, dict):
            raise ClientError("connection", "not an mhtrack target server: it answered "
                              f"{reprlib.repr(line.decode('utf-8', 'replace'))}")
        return msg

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
