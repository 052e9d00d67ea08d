"""The dashboard's HTTP server: pages, state, images, commands, and bad requests."""

import json
import socket
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from mhtrack.config import from_dict
from server_helpers import FakeEngine, running, wait_for

pytestmark = pytest.mark.server


def _get(port, path, data=None, method=None):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.headers.get("Content-Type"), r.read()
    except urllib.error.HTTPError as err:
        return err.code, err.headers.get("Content-Type"), err.read()


def _raw(port, data: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
        return out


def test_pages_state_images_and_commands():
    engine = FakeEngine(n_targets=2, fps=50.0, size=(30, 41))
    lab = from_dict({"areas": {"tracking_area": [0.5, 0.5, 5.5, 5.5], "detection_area": [0.75, 0.75, 5.25, 5.25]}})
    with running(engine, lab) as st:
        port = st.server.http_address[1]
        assert wait_for(lambda: st.server.service.latest.frame >= 2)
        status, ctype, body = _get(port, "/")
        assert status == 200 and ctype.startswith("text/html") and b'id="btn-standby"' in body
        for name, kind in (("app.js", "text/javascript"), ("style.css", "text/css")):
            status, ctype, body = _get(port, f"/static/{name}")
            assert status == 200 and ctype.startswith(kind) and len(body) > 100
        status, _, body = _get(port, "/api/state")
        state = json.loads(body)
        assert status == 200 and state["state"]["state"] == "running"
        assert state["images"] == {k: [41, 30] for k in ("cam0", "cam1", "cam0:foreground", "cam1:foreground")}
        assert [t["id"] for t in state["snapshot"]["targets"]] == [1, 2]
        assert state["areas"]["tracking"] == [0.5, 0.5, 5.5, 5.5]
        status, ctype, jpeg = _get(port, "/api/image?key=cam0%3Aforeground")
        assert status == 200 and ctype == "image/jpeg"
        got = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        shown = engine.latest_images()["cam0:foreground"]  # the frame may have advanced by one or two
        assert got.shape == shown.shape and np.abs(got.astype(int) - shown.astype(int)).mean() < 30
        assert _get(port, "/api/image?key=cam9")[0] == 404
        status, _, body = _get(port, "/api/command", data=b'{"id": 4, "cmd": "get_state"}', method="POST")
        assert status == 200 and json.loads(body)["result"]["frame"] >= 2
        status, _, body = _get(port, "/api/command", data=b'{"id": 5, "cmd": "subscribe"}', method="POST")
        assert status == 400 and json.loads(body)["error"]["code"] == "bad_request"
        status, _, body = _get(port, "/api/command", data=b"{nope", method="POST")
        assert status == 400 and json.loads(body)["error"]["code"] == "bad_json"


def test_bad_http_requests_are_answered_not_fatal():
    with running(FakeEngine()) as st:
        port = st.server.http_address[1]
        assert _get(port, "/static/../snapshot.py")[0] == 404
        assert _get(port, "/static/%2e%2e/http.py")[0] == 404
        assert _get(port, "/nowhere")[0] == 404
        assert _get(port, "/api/command")[0] == 405
        assert _raw(port, b"garbage\r\n\r\n").startswith(b"HTTP/1.1 400")
        assert _raw(port, b"GET / HTTP/1.1\r\nContent-Length: abc\r\n\r\n").startswith(b"HTTP/1.1 400")
        big = b"POST /api/command HTTP/1.1\r\nContent-Length: 10000000\r\n\r\n"
        assert _raw(port, big).startswith(b"HTTP/1.1 413")
        assert _raw(port, b"GET / HTTP/1.1\r\n" + b"X-Pad: " + b"a" * 20000 + b"\r\n\r\n").startswith(b"HTTP/1.1 4")
        assert _raw(port, b"\xff\xfe\r\n\r\n").startswith(b"HTTP/1.1 400")
        assert _get(port, "/")[0] == 200  # still serving
