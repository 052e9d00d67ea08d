"""The dashboard's HTTP server: pages, state, images, commands, bad requests, and other web pages."""

import http.client
import json
import socket
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from mhtrack.config import from_dict
from server_helpers import FakeEngine, running, wait_for

pytestmark = pytest.mark.server


JSON = {"Content-Type": "application/json"}


def _get(port, path, data=None, method=None):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers=JSON if data is not None else {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.headers.get("Content-Type"), r.read()
    except urllib.error.HTTPError as err:
        return err.code, err.headers.get("Content-Type"), err.read()


def _request(port, method, path, headers, body=None) -> int:
    """The status of one request with exactly these headers (Host too)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request(method, path, body=body, headers=headers)
        response = conn.getresponse()
        response.read()
        return response.status
    finally:
        conn.close()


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


def test_only_the_dashboards_own_page_gives_commands():
    engine = FakeEngine(fps=50.0)
    with running(engine) as st:
        port = st.server.http_address[1]
        own = f"127.0.0.1:{port}"
        token = st.server.service.token  # a page of another site is refused even where it has it
        standby = json.dumps({"id": 1, "cmd": "standby", "token": token}).encode()
        # what a page of another site can send without the browser asking first: refused, nothing done
        for ctype in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"):
            assert _request(port, "POST", "/api/command", {"Host": own, "Content-Type": ctype}, standby) == 415
        assert _request(port, "POST", "/api/command", {"Host": own}, standby) == 415
        for origin in ("http://evil.example", f"http://evil.example:{port}", "null", f"https://{own}",
                       f"http://127.0.0.1:{port + 1}"):
            headers = {"Host": own, "Origin": origin, **JSON}
            assert _request(port, "POST", "/api/command", headers, standby) == 403, origin
        assert st.server.service.state == "running"
        # a DNS-rebinding page names its own host: refused, whatever it asks for
        for path in ("/", "/api/state", "/api/image?key=cam0", "/static/app.js"):
            assert _request(port, "GET", path, {"Host": f"evil.example:{port}"}) == 421
        for host in (f"127.0.0.1:{port + 1}", "127.0.0.1", f"127.0.0.2:{port}", f"x@127.0.0.1:{port}",
                     f"127.0.0.1:{port}/x", ""):
            assert _request(port, "GET", "/api/state", {"Host": host}) == 421, host
        assert _raw(port, b"GET /api/state HTTP/1.0\r\n\r\n").startswith(b"HTTP/1.1 400")  # no Host at all
        assert _request(port, "POST", "/api/command", {"Host": f"evil.example:{port}", **JSON}, standby) == 421
        # the dashboard itself, by any loopback name
        for host in (own, f"localhost:{port}", f"[::1]:{port}", f"LocalHost:{port}"):
            assert _request(port, "GET", "/api/state", {"Host": host}) == 200, host
        same_origin = {"Host": own, "Origin": f"http://{own}", **JSON}
        assert _request(port, "POST", "/api/command", same_origin, standby) == 200
        assert st.server.service.state == "standby"
        start = json.dumps({"id": 2, "cmd": "start", "token": token}).encode()
        utf8 = {"Host": f"localhost:{port}", "Origin": f"http://localhost:{port}",
                "Content-Type": "Application/JSON; charset=utf-8"}
        assert _request(port, "POST", "/api/command", utf8, start) == 200
        assert st.server.service.state == "running"


def test_allowed_hosts_name_the_dashboard_too():
    cfg = from_dict({"server": {"allowed_hosts": ["Tracker.Lab"], "token": "t"}})
    with running(FakeEngine(fps=50.0), cfg) as st:
        port = st.server.http_address[1]
        assert _request(port, "GET", "/api/state", {"Host": "tracker.lab"}) == 200  # behind a proxy: any port
        assert _request(port, "GET", "/api/state", {"Host": "other.lab"}) == 421
        via_proxy = {"Host": "tracker.lab", "Origin": "https://tracker.lab", **JSON}
        assert _request(port, "POST", "/api/command", via_proxy, b'{"cmd": "standby", "token": "t"}') == 200
        assert st.server.service.state == "standby"
        elsewhere = {"Host": "tracker.lab", "Origin": "https://other.lab", **JSON}
        assert _request(port, "POST", "/api/command", elsewhere, b'{"cmd": "start", "token": "t"}') == 403


def test_huge_integers_and_internal_errors_are_json_answers():
    engine = FakeEngine(fps=50.0)

    def broken():
        raise RuntimeError("secret detail of the server")

    engine.get_params = broken
    with running(engine) as st:
        port = st.server.http_address[1]
        cases = [(b'{"id": 1, "cmd": "get_target", "target": 1%s}' % (b"0" * 400), 400, "bad_argument", 1),
                 (b'{"id": 2, "cmd": "get_target", "target": %s}' % (b"9" * 5000), 400, "bad_argument", 2),
                 (b'{"id": 1%s, "cmd": "ping"}' % (b"0" * 400), 400, "bad_request", None),
                 (b'{"id": 3, "cmd": "get_params"}', 500, "internal", 3)]
        for body, status, code, rid in cases:
            got, ctype, text = _get(port, "/api/command", data=body, method="POST")
            answer = json.loads(text)
            assert (got, ctype) == (status, "application/json"), (body[:50], text)
            assert answer["id"] == rid and answer["error"]["code"] == code, (body[:50], answer)
            assert "Error" not in answer["error"]["message"] and "secret" not in answer["error"]["message"]
        assert _get(port, "/api/command", data=b'{"cmd": "ping"}', method="POST")[0] == 200


def _login(port, nonce, headers=None):
    """POST /api/login as the dashboard's page sends it: (status, answer)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        own = f"127.0.0.1:{port}"
        conn.request("POST", "/api/login", body=json.dumps({"login": nonce}),
                     headers=headers or {"Host": own, "Origin": f"http://{own}", **JSON})
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def test_the_login_link_gives_the_token_once():
    with running(FakeEngine()) as st:
        port, login = st.server.http_address[1], st.server.http.login
        nonce = login.issue()
        own = f"127.0.0.1:{port}"
        # another page cannot spend it, nor read what it would get
        assert _login(port, nonce, {"Host": own, "Origin": "http://evil.example", **JSON})[0] == 403
        assert _login(port, nonce, {"Host": own, "Content-Type": "text/plain"})[0] == 415
        assert _login(port, nonce, {"Host": f"evil.example:{port}", **JSON})[0] == 421
        for wrong in (nonce[:-1], "\udcff"):  # the second not even UTF-8
            assert _login(port, wrong)[0] == 403
        status, body = _login(port, nonce)
        assert status == 200 and json.loads(body)["result"] == {"token": st.server.service.token}
        status, body = _login(port, nonce)  # a second use
        error = json.loads(body)["error"]
        assert status == 403 and error["code"] == "unauthorized" and "used already" in error["message"]
        assert st.server.service.token not in body.decode()
        first, second = login.issue(), login.issue()
        assert _login(port, first)[0] == 403 and _login(port, second)[0] == 200  # the last link issued only
        for bad in (b'{"login": 5}', b'["x"]', b"{nope", b"\xff"):
            assert _request(port, "POST", "/api/login", {"Host": own, **JSON}, bad) == 400
        assert _request(port, "GET", "/api/login", {"Host": own}) == 405


def test_an_old_login_link_is_refused():
    from mhtrack.server.http import OneTimeLogin
    with running(FakeEngine()) as st:
        st.server.http.login = OneTimeLogin(ttl_s=0.2)
        nonce = st.server.http.login.issue()
        time.sleep(0.3)
        status, body = _login(st.server.http_address[1], nonce)
        assert status == 403 and "minutes old" in json.loads(body)["error"]["message"]
