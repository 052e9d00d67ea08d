"""The web dashboard: a small HTTP/1.1 server on the same asyncio loop as the target server.

Routes: ``GET /`` the page; ``GET /static/NAME`` its script and style; ``GET /api/state`` the state
(with the health now), the latest snapshot, the latest events, zones and areas as JSON; ``GET /api/image?key=KEY``
the latest image of a camera ("cam0") or processing stage ("cam0:foreground") as JPEG;
``POST /api/command`` one request of the TCP protocol (the same JSON object, token included) and
its answer; ``POST /api/login`` ``{"login": NONCE}``, the nonce of the one-time login link,
answered once with the token. One request per connection; bodies and headers are bounded.

Other web pages the operator's browser shows must not reach it: every request's ``Host`` must name
the address the request came in on (or localhost on loopback, or a [server] allowed_hosts name),
which a DNS-rebinding page cannot; ``POST /api/command`` takes only ``application/json``, which a
cross-site form or "simple" fetch cannot send without the browser asking first (and this server
answers no CORS preflight), and refuses an ``Origin`` other than the dashboard's own; so does
``POST /api/login``. The page keeps the token in sessionStorage, which other origins cannot read
(a cookie would go to every port of the host, and with every request, wherever it came from).
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
import secrets
import time
import urllib.parse
from importlib import resources

from mhtrack.server import protocol as P
from mhtrack.server.service import Service

log = logging.getLogger("mhtrack.server")

MAX_HEADER_BYTES = 16384
MAX_BODY_BYTES = 65536
JPEG_QUALITY = 80
READ_TIMEOUT_S = 10.0
_STATUS = {200: "OK", 400: "Bad Request", 403: "Forbidden", 404: "Not Found", 405: "Method Not Allowed",
           413: "Payload Too Large", 415: "Unsupported Media Type", 421: "Misdirected Request",
           500: "Internal Server Error"}
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8"}
_ERROR_STATUS = {P.UNAUTHORIZED: 403, P.NOT_FOUND: 404}
EVENTS_SHOWN = 30  # the latest events in the state, those raised between frames (deadline_missed) too
LOGIN_TTL_S = 300.0  # long enough to open the link, short enough that an old log's is no use


def _static_files() -> dict[str, bytes]:
    folder = resources.files("mhtrack.server") / "static"
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name.rsplit(".", 1)[-1] in ("html", "js", "css")}


def _own_names(local_address: str) -> set[str]:
    """The host names that mean this server for a request that came in on ``local_address``."""
    ip = ipaddress.ip_address(local_address)
    ip = getattr(ip, "ipv4_mapped", None) or ip  # a dual-stack socket shows IPv4 clients mapped
    return {str(ip)} | (set(LOOPBACK_NAMES) if ip.is_loopback else set())


class OneTimeLogin:
    """The nonce of the dashboard's login link (``/?login=NONCE``), which the page exchanges for
    the token once, within ``ttl_s`` of its issue: the link logs a browser in without the token
    itself in the address bar and the history."""

    def __init__(self, ttl_s: float = LOGIN_TTL_S):
        self.ttl_s = ttl_s
        self._nonce: str | None = None
        self._expires = 0.0

    def issue(self) -> str:
        """A new nonce; the one before it no longer works."""
        self._nonce = secrets.token_urlsafe(16)
        self._expires = time.monotonic() + self.ttl_s
        return self._nonce

    def redeem(self, nonce: str) -> bool:
        """Whether ``nonce`` is the one issued, unused and in time; it is used up then."""
        # a JSON string may hold lone surrogates, which a plain encode() refuses
        ok = (self._nonce is not None and time.monotonic() < self._expires
              and hmac.compare_digest(nonce.encode("utf-8", "surrogatepass"), self._nonce.encode()))
        if ok:
            self._nonce = None
        return ok


class DashboardServer:
    """The dashboard on ``host``:``port``; ``allowed_hosts``: other names it answers to (see above);
    ``login``: the nonce of its login link."""

    def __init__(self, service: Service, host: str, port: int, allowed_hosts=()):
        self.service = service
        self.host, self.port = host, port
        self.allowed_hosts = frozenset(h.lower() for h in allowed_hosts)
        self.login = OneTimeLogin()
        self.static = _static_files()
        self._jpeg_cache: dict[str, tuple[int, bytes]] = {}
        self._server: asyncio.AbstractServer | None = None

    async def start(self) -> tuple[str, int]:
        self._server = await asyncio.start_server(self._handle, self.host, self.port, limit=MAX_HEADER_BYTES)
        host, port = self._server.sockets[0].getsockname()[:2]
        self.port = port
        return host, port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def _handle(self, reader, writer) -> None:
        try:
            local_address = writer.get_extra_info("sockname")[0]
            status, ctype, body = await asyncio.wait_for(self._respond(reader, local_address), READ_TIMEOUT_S)
        except (asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError,
                ConnectionError):
            status, ctype, body = 400, "text/plain", b"bad request\n"
        except Exception:  # a bug must not stop the dashboard; its details go to the log only
            log.exception("dashboard request failed")
            status, ctype, body = 500, "text/plain", b"internal error (the server's log has the details)\n"
        head = (f"HTTP/1.1 {status} {_STATUS[status]}\r\nContent-Type: {ctype}\r\n"
                f"Content-Length: {len(body)}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n")
        try:
            writer.write(head.encode() + body)
            await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    async def _respond(self, reader, local_address: str):
        request_line = await reader.readline()
        parts = request_line.decode("latin-1").split()
        if len(parts) != 3:
            return 400, "text/plain", b"bad request line\n"
        method, target, _ = parts
        headers = {}
        total = len(request_line)
        while True:
            line = await reader.readline()
            total += len(line)
            if total > MAX_HEADER_BYTES:
                return 413, "text/plain", b"headers too long\n"
            if line in (b"\r\n", b"\n", b""):
                break
            name, _, value = line.decode("latin-1").partition(":")
            name = name.strip().lower()
            if name in headers and name in ("host", "origin", "content-length", "content-type"):
                return 400, "text/plain", f"{name} given twice\n".encode()  # which one would count?
            headers[name] = value.strip()
        length = int(headers.get("content-length", "0"))
        if length < 0 or length > MAX_BODY_BYTES:
            return 413, "text/plain", b"body too long\n"
        body = await reader.readexactly(length) if length else b""
        if "host" not in headers:
            return 400, "text/plain", b"no Host header\n"
        if not self._host_ok(headers["host"], local_address):
            return 421, "text/plain", b"the Host header does not name this server ([server] allowed_hosts)\n"
        url = urllib.parse.urlsplit(target)
        query = urllib.parse.parse_qs(url.query)
        if method == "GET" and url.path in ("/", "/index.html"):
            return 200, _TYPES[".html"], self.static["index.html"]
        if method == "GET" and url.path.startswith("/static/"):
            name = url.path[len("/static/"):]
            if name in self.static:
                return 200, _TYPES["." + name.rsplit(".", 1)[-1]], self.static[name]
            return 404, "text/plain", b"not found\n"
        if method == "GET" and url.path == "/api/state":
            return 200, "application/json", json.dumps(await self.dashboard_state()).encode()
        if method == "GET" and url.path == "/api/image":
            jpeg = await self._image(query.get("key", [""])[0])
            if jpeg is None:
                return 404, "text/plain", b"no such image\n"
            return 200, "image/jpeg", jpeg
        if method == "POST" and url.path in ("/api/command", "/api/login"):
            if not self._origin_ok(headers.get("origin"), headers["host"]):
                return 403, "text/plain", b"commands are taken from the dashboard's own page only\n"
            if headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
                return 415, "text/plain", b"a command is a JSON body: Content-Type: application/json\n"
            return await self._command(body) if url.path == "/api/command" else self._login(body)
        if url.path in ("/", "/api/state", "/api/image", "/api/command", "/api/login"):
            return 405, "text/plain", b"method not allowed\n"
        return 404, "text/plain", b"not found\n"

    def _host_ok(self, host: str, local_address: str) -> bool:
        """Whether ``Host`` names this server: the address and port the request came in on (a
        loopback one also as localhost), or any port of an allowed name."""
        url = urllib.parse.urlsplit("//" + host)
        if url.netloc != host or "@" in host:  # a path or user name in it: no browser sends that
            return False
        name, port = url.hostname or "", url.port or 80
        return (name in _own_names(local_address) and port == self.port) or name in self.allowed_hosts

    def _origin_ok(self, origin: str | None, host: str) -> bool:
        """Whether a POST may come from ``Origin``: none (not a browser), the page this server
        serves at ``host``, or an allowed name (behind a proxy, say)."""
        if origin is None:
            return True
        url = urllib.parse.urlsplit(origin)
        own = url.scheme == "http" and url.netloc.lower() == host.lower()
        return own or url.hostname in self.allowed_hosts

    async def _command(self, body: bytes):
        request = None
        try:
            request = P.parse_request(body)
            result = await self.service.execute(request, None)
            return 200, "application/json", P.answer(request.id, result)
        except P.ProtocolError as exc:
            return _ERROR_STATUS.get(exc.code, 400), "application/json", P.error(exc.request_id, exc.code, exc.message)
        except Exception:  # a bug: answered as over TCP, with the id and without the exception's text
            log.exception("command failed")
            return 500, "application/json", P.internal_error(request.id if request is not None else None)

    def _login(self, body: bytes):
        """The token for ``{"login": NONCE}`` with the login link's nonce, once."""
        try:
            request = json.loads(body)
        except (ValueError, RecursionError):
            request = None
        nonce = request.get("login") if isinstance(request, dict) else None
        if not isinstance(nonce, str):
            return 400, "application/json", P.error(None, P.BAD_REQUEST, 'a login is {"login": NONCE}')
        if not self.login.redeem(nonce):
            return 403, "application/json", P.error(
                None, P.UNAUTHORIZED, f"this login link was used already or is more than "
                f"{self.login.ttl_s / 60:g} minutes old; type the token into the token field")
        return 200, "application/json", P.answer(None, {"token": self.service.token})

    async def dashboard_state(self) -> dict:
        s = self.service
        images = await asyncio.to_thread(s.engine.latest_images)
        engine_cfg = getattr(s.engine, "cfg", None)  # a tracker engine holds the areas of its rig
        areas = engine_cfg.areas if engine_cfg is not None else s.areas
        # the health now, not the last snapshot's: a stalled tracker must not look healthy
        return {"state": s.state_dict(), "snapshot": {**s.latest.to_dict(), "health": s.health().to_dict()},
                "events": list(s.events)[-EVENTS_SHOWN:],
                "zones": [z.to_json() for z in s.zones.zones()],
                "intruding": [{"zone": z, "id": i} for z, i in s.zones.intruding()],
                "areas": {"tracking": list(areas.tracking_area), "detection": list(areas.detection_area)},
                "images": {k: [int(v.shape[1]), int(v.shape[0])] for k, v in images.items()}}

    async def _image(self, key: str) -> bytes | None:
        frame = self.service.latest.frame
        cached = self._jpeg_cache.get(key)
        if cached is not None and cached[0] == frame:
            return cached[1]

        def encode():
            import cv2
            image = self.service.engine.latest_images().get(key)
            if image is None:
                return None
            ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            return data.tobytes() if ok else None

        jpeg = await asyncio.to_thread(encode)
        if jpeg is not None:
            self._jpeg_cache[key] = (frame, jpeg)
        return jpeg
