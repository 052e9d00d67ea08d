"""``mhtrack replay`` and ``serve`` as separate processes on 127.0.0.1, and ``mhtrack client``
against them (in this process but for the end-to-end run of ``test_replay_and_client_commands``)."""

import contextlib
import csv
import http.client
import io
import json
import os
import re
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from unittest import mock

import pytest

from mhtrack.apps import cli
from server_helpers import FakeEngine, fake_position, record_fake

pytestmark = pytest.mark.server

MHTRACK = [sys.executable, "-m", "mhtrack"]


def _start(args, tmp_path, env=None, http_port=0):
    """Start a server process and return it with its TCP port (read from its announcement); a
    token it generates goes to tmp_path/runtime, not to the user's runtime folder."""
    env = {**(os.environ if env is None else env), "XDG_RUNTIME_DIR": str(tmp_path / "runtime")}
    proc = subprocess.Popen(MHTRACK + args + ["--port", "0", "--http-port", str(http_port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()  # "mhtrack: target server on 127.0.0.1:PORT"
    if not line.startswith("mhtrack: target server on 127.0.0.1:"):
        proc.kill()
        pytest.fail(f"server did not start: {line!r} {proc.stderr.read()}")
    return proc, int(line.rsplit(":", 1)[1])


def _client_process(port, *args, env=None):
    return subprocess.run(MHTRACK + ["client", *args, "--port", str(port)], capture_output=True, text=True,
                          timeout=30, env=env)


def _client(port, *args, env=None):
    """``mhtrack client`` run in this process (the server is the process under test; a client
    process would add a second of start-up per call), answered as subprocess.run answers."""
    out, err = io.StringIO(), io.StringIO()
    with mock.patch.dict(os.environ, env if env is not None else os.environ, clear=True), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["client", *args, "--port", str(port)])
    return subprocess.CompletedProcess(["mhtrack", "client", *args], code, out.getvalue(), err.getvalue())


def _interrupt(proc):
    """Ctrl-C the server; returns its exit code and the rest of its stderr."""
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    return proc.returncode, err


@pytest.mark.slow
def test_replay_and_client_commands(tmp_path):
    fps = 25.0
    record_fake(tmp_path / "run", FakeEngine(n_targets=2, fps=fps), 2000)
    proc, port = _start(["replay", str(tmp_path / "run"), "--token", "tk"], tmp_path)
    try:
        time.sleep(0.3)
        out = _client_process(port, "get_targets", "ids=[2]", 'fields=["id", "position"]', "--compact")
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout)
        assert got["targets"][0]["position"] == pytest.approx(fake_position(2, got["frame"], fps), abs=2e-6)
        refused = _client_process(port, "standby")
        assert refused.returncode == 1 and refused.stderr.strip() == \
            "mhtrack client: unauthorized: standby needs the server's token"
        assert _client_process(port, "9", "--token", "tk").returncode == 0  # standby by its number
        assert json.loads(_client_process(port, "get_state").stdout)["state"] == "standby"
        _client_process(port, "start", "--token", "tk")
        sub = _client_process(port, "subscribe", 'fields=["id"]', "events=false", "--count", "6", "--compact")
        lines = sub.stdout.strip().splitlines()
        assert sub.returncode == 0 and json.loads(lines[0]) == {"sub": 1} and len(lines) == 7
        updates = [u for u in map(json.loads, lines[1:]) if u["type"] == "targets"]  # heartbeats between
        assert len(updates) >= 3
        assert [u["frame"] - updates[0]["frame"] for u in updates] == list(range(len(updates)))
        bad = _client_process(port, "ping", "verbose")
        assert bad.returncode == 2 and "not KEY=VALUE" in bad.stderr
        bad = _client_process(port, "ping", "verbose=1")
        assert bad.returncode == 1 and "bad_argument" in bad.stderr
    finally:
        code, err = _interrupt(proc)
    assert code == 130 and "Traceback" not in err


def test_serve_records_what_it_serves(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(n_targets=3, fps=50.0), 30)
    proc, port = _start(["serve", "--input", str(tmp_path / "run"), "--record", str(tmp_path / "again")], tmp_path)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            state = json.loads(_client(port, "get_state").stdout)
            if state["state"] == "stopped":
                break
            time.sleep(0.1)
        assert state["reason"] == "source ended" and state["recording"] == str(tmp_path / "again")
    finally:
        _interrupt(proc)
    with open(tmp_path / "run" / "tracks.csv") as a, open(tmp_path / "again" / "tracks.csv") as b:
        assert list(csv.reader(a)) == list(csv.reader(b))
    events = [json.loads(x) for x in (tmp_path / "again" / "events.jsonl").read_text().splitlines()]
    assert [e["type"] for e in events] == ["target_registered", "source_ended", "state"]


@pytest.mark.parametrize("args, message", [
    (["serve", "--input", "/nonexistent/run"], "not found"),
    (["replay", "/nonexistent/run"], "not a recording"),
    (["serve", "--input", "0"], "not a source yet"),
    (["replay", "/nonexistent/run", "--token", "x", "--config", "/nonexistent.toml"], "cannot read the config"),
])
def test_user_errors_are_one_line(args, message):
    run = subprocess.run(MHTRACK + args, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and message in run.stderr and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_busy_port_is_one_line(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(), 3)
    proc, port = _start(["replay", str(tmp_path / "run"), "--loop"], tmp_path)
    try:
        run = subprocess.run(MHTRACK + ["replay", str(tmp_path / "run"), "--port", str(port)], capture_output=True,
                             text=True, timeout=60)
        assert run.returncode == 2 and "address already in use" in run.stderr.lower()
        assert "Traceback" not in run.stderr
    finally:
        _interrupt(proc)


def test_a_torn_recording_is_served_with_a_one_line_warning(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(n_targets=2, fps=50.0), 10)
    with open(tmp_path / "run" / "tracks.csv", "a") as f:
        f.write("10,1,3.1")  # a power cut mid-write
    proc, port = _start(["replay", str(tmp_path / "run"), "--standby"], tmp_path)
    try:
        state = json.loads(_client(port, "get_state").stdout)
    finally:
        code, err = _interrupt(proc)
    assert state["state"] == "standby" and code == 130
    assert err.splitlines()[0] == (f"mhtrack replay: warning: {tmp_path / 'run' / 'tracks.csv'}:22: the last line "
                                   "is cut short (a write interrupted by a crash or power cut); left out")
    assert "Traceback" not in err


def test_the_token_can_stay_out_of_ps(tmp_path):
    """A server given its token by file, or by MHTRACK_TOKEN over [server] token, holds it without
    its command line showing it; a client given it either way controls it, any other is refused."""
    record_fake(tmp_path / "run", FakeEngine(fps=50.0), 5)
    (tmp_path / "site.toml").write_text('[server]\ntoken = "from-config"\n')
    (tmp_path / "token").write_text("from-file\n")
    env = {k: v for k, v in os.environ.items() if k != "MHTRACK_TOKEN"}
    site = ["--config", str(tmp_path / "site.toml"), "--standby"]
    for given, token in ((["--token-file", str(tmp_path / "token")], "from-file"), ([], "from-env")):
        proc, port = _start(["replay", str(tmp_path / "run"), *site, *given], tmp_path,
                            env={**env, "MHTRACK_TOKEN": "from-env"})
        try:
            with open(f"/proc/{proc.pid}/cmdline", "rb") as f:
                assert token.encode() not in f.read()  # what ps shows
            for wrong in ("from-config", "from-env" if token == "from-file" else "from-file"):
                refused = _client(port, "start", env={**env, "MHTRACK_TOKEN": wrong})
                assert refused.returncode == 1 and "unauthorized" in refused.stderr
            assert _client(port, "start", env={**env, "MHTRACK_TOKEN": token}).returncode == 0
            (tmp_path / "mine").write_text(token)
            assert _client(port, "standby", "--token-file", str(tmp_path / "mine"), env=env).returncode == 0
        finally:
            _interrupt(proc)
    assert not (tmp_path / "runtime").exists()  # a token given: none generated


GENERATED = re.compile(r"mhtrack: no token configured, so control needs this one: (\S+) \(in (\S+), readable by "
                       r"you only, for clients' --token-file\)(?:; log the dashboard in once, within 5 minutes, "
                       r"at http://127.0.0.1:(\d+)/\?login=(\S+))?\n")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _log_in(http_port, nonce):
    """The dashboard page's exchange of the login link's nonce: (status, answer)."""
    conn = http.client.HTTPConnection("127.0.0.1", http_port, timeout=5)
    try:
        conn.request("POST", "/api/login", body=json.dumps({"login": nonce}),
                     headers={"Content-Type": "application/json"})
        response = conn.getresponse()
        return response.status, json.loads(response.read())
    finally:
        conn.close()


@pytest.mark.parametrize("dashboard", [True, False])
def test_without_a_token_one_is_made_printed_once_and_kept_for_the_user_only(tmp_path, dashboard):
    """No token given or configured: the server makes one, prints it once with the file that holds
    it (made readable by the user only) and the dashboard's one-time login link, and control needs
    it; reading does not."""
    record_fake(tmp_path / "run", FakeEngine(fps=50.0), 5)
    env = {k: v for k, v in os.environ.items() if k != "MHTRACK_TOKEN"}
    http_port = _free_port() if dashboard else 0
    proc, port = _start(["replay", str(tmp_path / "run"), "--standby", "--loop"], tmp_path, env=env,
                        http_port=http_port)
    watchdog = threading.Timer(30, proc.kill)  # a line that never comes fails the test, not hangs it
    watchdog.start()
    try:
        line = proc.stdout.readline()
        if dashboard:
            assert line == f"mhtrack: dashboard on http://127.0.0.1:{http_port}/\n"
            line = proc.stdout.readline()
        found = GENERATED.fullmatch(line)
        assert found, line
        token, path = found.group(1), Path(found.group(2))
        if dashboard:
            assert int(found.group(3)) == http_port
            status, answer = _log_in(http_port, found.group(4))
            assert status == 200 and answer["result"]["token"] == token
            assert _log_in(http_port, found.group(4))[0] == 403  # once only
        else:
            assert found.group(3) is None
        assert path == tmp_path / "runtime" / "mhtrack" / f"token-{port}" and len(token) >= 40
        assert path.read_text() == token + "\n"
        assert stat.S_IMODE(path.stat().st_mode) == 0o600 and stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        refused = _client(port, "start", env=env)
        assert refused.returncode == 1 and "unauthorized" in refused.stderr
        assert json.loads(_client(port, "get_state", env=env).stdout)["state"] == "standby"
        assert _client(port, "start", "--token-file", str(path), env=env).returncode == 0
        assert json.loads(_client(port, "get_state", env=env).stdout)["state"] == "running"
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        watchdog.cancel()
    assert proc.returncode == 130 and (line + out + err).count(token) == 1
    assert not path.exists()  # its token is void once the server ends


def test_a_token_file_left_by_a_killed_server_is_replaced(tmp_path, monkeypatch):
    from mhtrack.server import write_token_file
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    old = tmp_path / "mhtrack" / "token-7700"
    old.parent.mkdir()
    old.write_text("old\n")
    old.chmod(0o644)
    assert write_token_file("new", 7700) == old
    assert old.read_text() == "new\n" and stat.S_IMODE(old.stat().st_mode) == 0o600
