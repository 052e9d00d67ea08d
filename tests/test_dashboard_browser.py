"""The dashboard in a real browser: headless Chromium driven over the DevTools protocol.

It loads the dashboard of a replayed simulated run, sees the targets move (the DOM's positions
change between two reads and equal the recording's at the frame shown), sees the projected boxes in
both camera views, and presses standby with the mouse (refused without the token, done with it);
it logs in with the one-time link, which works once; and the health bar turns red, the last
positions greyed out, while the source delivers nothing.
"""

import contextlib
import itertools
import json
import shutil
import subprocess
import time
import urllib.request

import pytest

from mhtrack.config import from_dict
from mhtrack.replay import ReplayEngine, project_box
from server_helpers import FakeEngine, fake_position, make_scene, record_fake, running, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.browser, pytest.mark.server, pytest.mark.render]

websockets_sync = pytest.importorskip("websockets.sync.client",
                                      reason="the browser test drives Chromium with the websockets package")

FPS = 25.0
FRAMES = 200


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _devtools_port(path) -> int | None:
    """The port Chromium writes to its profile once it listens (the file may be half written)."""
    try:
        return int(path.read_text().split()[0])
    except (OSError, IndexError, ValueError):
        return None


class Browser:
    """A headless Chromium with one page, driven over the DevTools protocol."""

    def __init__(self, exe, profile):
        self.proc = subprocess.Popen([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                      "--no-default-browser-check", "--disable-extensions", "--mute-audio",
                                      "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
                                      f"--user-data-dir={profile}", "--window-size=1280,900", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self._stack = contextlib.ExitStack()
        try:
            port = wait_for(lambda: _devtools_port(profile / "DevToolsActivePort"), timeout_s=30)
            if not port:
                pytest.fail("Chromium did not open its DevTools port within 30 s")
            pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
            page = next(p for p in pages if p["type"] == "page")
            self.ws = self._stack.enter_context(websockets_sync.connect(page["webSocketDebuggerUrl"],
                                                                        max_size=None, open_timeout=10))
        except BaseException:
            self.close()  # never leave a browser behind
            raise
        self.ids = itertools.count(1)

    def call(self, method, **params):
        mid = next(self.ids)
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            msg = json.loads(self.ws.recv(timeout=20))
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
        raise TimeoutError(method)

    def js(self, expression):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(result["exceptionDetails"])
        return result["result"].get("value")

    def click(self, selector):
        """A real mouse click at the centre of the element."""
        box = self.js(f"(() => {{ const r = document.querySelector({json.dumps(selector)}).getBoundingClientRect();"
                      f" return [r.x + r.width / 2, r.y + r.height / 2]; }})()")
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def close(self):
        self._stack.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("dashboard")
    make_scene(root / "scene", FRAMES, FPS, n_targets=3, size=(160, 120))
    record_fake(root / "run", FakeEngine(n_targets=3, fps=FPS, cameras=("cam0", "cam1")), FRAMES)
    return root


@pytest.fixture
def browser(tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("no Chromium found (apt-get install chromium; .ci/run installs it)")
    b = Browser(exe, tmp_path / "profile")
    yield b
    b.close()


def _targets(b):
    return b.js("""(() => ({frame: Number(document.getElementById('frame').textContent),
        rows: [...document.querySelectorAll('#targets tbody tr')].map(r => [Number(r.dataset.id),
               Number(r.dataset.x), Number(r.dataset.y)])}))()""")


def test_dashboard_shows_moving_targets_and_standby_works(recorded_run, browser):
    cfg = from_dict({"server": {"token": "let-me-in",
                                "zone": [{"name": "robot", "polygon": [4.5, 1.0, 5.5, 1.0, 5.5, 2.0, 4.5, 2.0],
                                          "safety_distance": 0.3}]}})
    engine = ReplayEngine(recorded_run / "run", recorded_run / "scene", cfg, loop=True)
    with running(engine, cfg) as st:
        url = f"http://127.0.0.1:{st.server.http_address[1]}/"
        browser.call("Page.enable")
        browser.call("Page.navigate", url=url)
        assert wait_for(lambda: browser.js("document.querySelectorAll('#targets tbody tr').length") == 3,
                        timeout_s=20), "the dashboard never listed the targets"
        first = _targets(browser)
        time.sleep(0.8)
        second = _targets(browser)
        assert second["frame"] > first["frame"]
        moved = [a[1:] != b[1:] for a, b in zip(first["rows"], second["rows"])]
        assert all(moved), (first, second)
        for read in (first, second):  # the page shows the recording's positions (rounding: 1e-6 m in the CSV)
            for tid, x, y in read["rows"]:
                ex, ey, _ = fake_position(tid, read["frame"], FPS)
                assert abs(x - ex) < 2e-6 and abs(y - ey) < 2e-6, (tid, read["frame"])

        # both camera views: the image and one box per target in the target's colour
        assert wait_for(lambda: browser.js("[...document.querySelectorAll('img.view')]"
                                           ".every(i => i.naturalWidth === 160)"), timeout_s=10)
        boxes = browser.js("""[...document.querySelectorAll('figure.camera')].map(f => [f.id,
            [...f.querySelectorAll('rect.box')].map(r => [Number(r.dataset.id), Number(r.getAttribute('x')),
             Number(r.getAttribute('y')), r.getAttribute('stroke')])])""")
        assert [name for name, _ in boxes] == ["cam-cam0", "cam-cam1"]
        cams = {c.name: c for c in engine._cams}
        frame = browser.js("Number(document.getElementById('frame').textContent)")
        for name, rects in boxes:
            assert sorted(r[0] for r in rects) == [1, 2, 3]
            for tid, x, y, colour in rects:
                assert colour == f"hsl({(tid * 137.508) % 360}, 80%, 50%)"
        # the boxes are the projection of each target's 3D box (to within the frames between two reads)
        for name, rects in boxes:
            for tid, x, y, _ in rects:
                near = [project_box(cams[name[4:]], fake_position(tid, f, FPS), cfg.tracker.box_size)
                        for f in range(frame - 10, frame + 1)]
                assert min(abs(b[0] - x) + abs(b[1] - y) for b in near if b) < 1e-3
        assert browser.js("document.querySelectorAll('#topview polyline.trajectory').length") == 3
        assert browser.js("document.querySelectorAll('#topview [data-zone=robot]').length") == 1

        # standby without the token: refused, the tracker keeps running
        browser.click("#btn-standby")
        assert wait_for(lambda: "standby:" in (browser.js("document.getElementById('message').textContent") or ""))
        assert "token" in browser.js("document.getElementById('message').textContent")
        assert st.server.service.state == "running"
        # with the token typed into the field
        browser.click("#token")
        browser.call("Input.insertText", text="let-me-in")
        browser.click("#btn-standby")
        assert wait_for(lambda: st.server.service.state == "standby", timeout_s=10)
        assert wait_for(lambda: browser.js("document.getElementById('state').textContent") == "standby")
        frame = st.server.service.latest.frame
        time.sleep(0.3)
        assert st.server.service.latest.frame == frame  # standby: no new frames


def test_dashboard_shows_processing_stages_lighting_and_timings(browser):
    engine = FakeEngine(n_targets=2, fps=25.0, size=(40, 56))  # gives camera images and a foreground stage
    with running(engine) as st:
        login = f"http://127.0.0.1:{st.server.http_address[1]}/?login={st.server.http.login.issue()}"
        browser.call("Page.navigate", url=login)  # the one-time link serve prints: no token configured
        loaded = "[...document.querySelectorAll('figure.stage img')].filter(i => i.naturalWidth === 56).length"
        assert wait_for(lambda: browser.js(loaded) == 2, timeout_s=20), "the stage images never loaded"
        captions = browser.js("[...document.querySelectorAll('figure.stage figcaption')].map(c => c.textContent)")
        assert captions == ["foreground", "foreground"]
        lighting = browser.js("[...document.querySelectorAll('#lighting tr')].map(r => r.textContent)")
        assert lighting == ["cam0good", "cam1good"]
        timings = browser.js("[...document.querySelectorAll('#timings tr')].map(r => r.textContent)")
        assert timings == ["bgsub1.5", "filters2.0"]
        weights = browser.js("[...document.querySelectorAll('#targets tbody tr')].map(r => "
                             "[...r.cells].slice(7, 9).map(c => c.textContent))")
        assert weights == [["0.80", "0.20"], ["0.80", "0.20"]]
        assert wait_for(lambda: browser.js("document.getElementById('message').textContent") == "logged in")
        assert browser.js("location.search") == ""  # the spent link is not left in the address bar
        assert browser.js("document.getElementById('token').value") == st.server.service.token
        browser.click("#btn-stop")
        assert wait_for(lambda: st.server.service.state == "stopped", timeout_s=10)
        assert wait_for(lambda: browser.js("document.querySelectorAll('#targets tbody tr').length") == 0)
        browser.click("#btn-start")
        assert wait_for(lambda: st.server.service.state == "running", timeout_s=10)
        assert engine.resets == 1
        browser.call("Page.navigate", url=login)  # the link again: refused, the tab keeps its token
        message = "document.getElementById('message')?.textContent || ''"  # null while the page loads
        assert wait_for(lambda: "used already" in browser.js(message))
        assert browser.js("document.getElementById('token').value") == st.server.service.token
        browser.click("#btn-standby")
        assert wait_for(lambda: st.server.service.state == "standby", timeout_s=10)


def test_another_page_in_the_browser_cannot_command_the_tracker(browser):
    """A page of another origin (here: a second dashboard, on another port) sends what a web page may
    send without asking: a text/plain POST, a JSON POST (the browser asks first, the server says no
    CORS), and reads the state; the tracker keeps running and the page reads nothing."""
    with running(FakeEngine(fps=25.0)) as st, running(FakeEngine(fps=25.0)) as other:
        target = f"http://127.0.0.1:{st.server.http_address[1]}"
        browser.call("Page.navigate", url=f"http://127.0.0.1:{other.server.http_address[1]}/")
        assert wait_for(lambda: browser.js("document.readyState") == "complete", timeout_s=10)
        attempts = browser.js(f"""Promise.all([
            fetch("{target}/api/command", {{method: "POST", mode: "no-cors", body: '{{"cmd": "stop"}}',
                                             headers: {{"Content-Type": "text/plain"}}}}).then(() => "sent"),
            fetch("{target}/api/command", {{method: "POST", body: '{{"cmd": "stop"}}',
                                             headers: {{"Content-Type": "application/json"}}}})
                .then(() => "answered", () => "blocked"),
            fetch("{target}/api/state").then((r) => r.json()).then(() => "read", () => "blocked")])""")
        assert attempts == ["sent", "blocked", "blocked"]
        time.sleep(0.2)
        assert st.server.service.state == "running"


def test_dashboard_shows_a_stalled_tracker_as_not_ok(browser):
    """The health bar: green while frames flow, red naming the missed deadline (which the events
    list shows too) while the source delivers nothing, green again once it does."""
    engine = FakeEngine(fps=25.0)
    cfg = from_dict({"server": {"deadline_ms": 300.0}})
    bar = "[document.getElementById('health')?.className, document.getElementById('health')?.textContent]"
    with running(engine, cfg) as st:
        browser.call("Page.navigate", url=f"http://127.0.0.1:{st.server.http_address[1]}/")
        try:
            assert wait_for(lambda: browser.js(bar)[0] == "health ok", timeout_s=20), browser.js(bar)
            engine.gate.clear()
            assert wait_for(lambda: browser.js(bar)[0] == "health unhealthy", timeout_s=5)
            assert "deadline missed" in browser.js(bar)[1] and "treat the workspace as occupied" in browser.js(bar)[1]
            assert browser.js("getComputedStyle(document.querySelector('main')).opacity") == "0.45"
            assert wait_for(lambda: browser.js("document.querySelectorAll('#events li.deadline_missed').length") == 1)
        finally:
            engine.gate.set()
        assert wait_for(lambda: browser.js(bar)[0] == "health ok", timeout_s=5)
