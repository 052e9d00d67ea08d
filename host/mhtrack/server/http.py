"""The web dashboard: a small HTTP/1.1 server on the same asyncio loop as the target server.

Routes: ``GET /`` the page; ``GET /static/NAME`` its script and style; ``GET /api/state`` the state,
the latest snapshot, zones and areas as JSON; ``GET /api/image?key=KEY`` the latest image of a
camera ("cam0") or processing stage ("cam0:foreground") as JPEG; ``POST /api/command`` one request
of the TCP protocol (the same JSON object, token included) and its answer. One request per
connection; bodies and headers are bounded.
"""

from __future__ import annotations

import asyncio
import json
import logging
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
           413: "Payload Too Large", 500: "Internal Server Error"}
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8"}
_ERROR_STATUS = {P.UNAUTHORIZED: 403, P.NOT_FOUND: 404}


def _static_files() -> dict[str, bytes]:
    folder = resources.files("mhtrack.server") / "static"
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name.rsplit(".", 1)[-1] in ("html", "js", "css")}


class DashboardServer:
    def __init__(self, service: Service, host: str, port: int):
        self.service = service
        self.host, self.port = host, port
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
            status, ctype, body = await asyncio.wait_for(self._respond(reader), READ_TIMEOUT_S)
        except (asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError,
                ConnectionError):
            status, ctype, body = 400, "text/plain", b"bad request\n"
        except Exception as exc:  # a bug must not stop the dashboard
            log.exception("dashboard request failed")
            status, ctype, body = 500, "text/plain", f"{type(exc).__name__}: {exc}\n".encode()
        head = (f"HTTP/1.1 {status} {_STATUS[status]}\r\nContent-Type: {ctype}\r\n"
                f"Content-Length: {len(body)}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n")
        try:
            writer.write(head.encode() + body)
            await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    async def _respond(self, reader):
        request_line = await reader.readline()
        parts = request_line.decode("latin-1").split()
        if len(parts) != 3:
            return 400, "text/plain", b"bad request line\n"
        method, target, _ = parts
        length = 0
        total = len(request_line)
        while True:
            line = await reader.readline()
            total += len(line)
            if total > MAX_HEADER_BYTES:
                return 413, "text/plain", b"headers too long\n"
            if line in (b"\r\n", b"\n", b""):
                break
            name, _, value = line.decode("latin-1").partition(":")
            if name.strip().lower() == "content-length":
                length = int(value.strip())
        if length < 0 or length > MAX_BODY_BYTES:
            return 413, "text/plain", b"body too long\n"
        body = await reader.readexactly(length) if length else b""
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
        if method == "POST" and url.path == "/api/command":
            return await self._command(body)
        if url.path in ("/", "/api/state", "/api/image", "/api/command"):
            return 405, "text/plain", b"method not allowed\n"
        return 404, "text/plain", b"not found\n"

    async def _command(self, body: bytes):
        try:
            request = P.parse_request(body)
            result = await self.service.execute(request, None)
            return 200, "application/json", P.answer(request.id, result)
        except P.ProtocolError as exc:
            return _ERROR_STATUS.get(exc.code, 400), "application/json", P.error(exc.request_id, exc.code, exc.message)

    async def dashboard_state(self) -> dict:
        s = self.service
        images = await asyncio.to_thread(s.engine.latest_images)
        cfg = getattr(s.engine, "cfg", s.config)  # a tracker engine holds the areas of its rig
        return {"state": s.state_dict(), "snapshot": s.latest.to_dict(),
                "zones": [z.to_json() for z in s.zones.zones()],
                "intruding": [{"zone": z, "id": i} for z, i in s.zones.intruding()],
                "areas": {"tracking": list(cfg.areas.tracking_area), "detection": list(cfg.areas.detection_area)},
                "images": {k: [int(v.shape[1]), int(v.shape[0])] for k, v in images.items()},
                "token_required": bool(s.token)}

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
