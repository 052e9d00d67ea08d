"""The live service: the target server (TCP), the dashboard (HTTP) and the engine they serve.

:func:`open_engine` picks the engine for a source; :class:`LiveServer` runs an engine with both
servers on one asyncio loop; :func:`serve` is ``mhtrack serve`` / ``mhtrack replay``;
:class:`ServerThread` runs a :class:`LiveServer` in a background thread (tests, embedding).
"""

from __future__ import annotations

import asyncio
import os
import threading
from pathlib import Path

from mhtrack.config import Config
from mhtrack.replay import ReplayEngine
from mhtrack.snapshot import SourceError


def open_engine(source, config: Config, images=None, loop: bool = False):
    """The engine for ``source``: a recorded run folder (with ``tracks.csv``) is replayed with a
    :class:`~mhtrack.replay.ReplayEngine` (``images``: the simulator folder it was made from); a
    source folder (``calibration/`` and per-camera videos or image sequences, as the simulator
    writes) is tracked live by a :class:`~mhtrack.pipeline.TrackerEngine`."""
    path = Path(str(source))
    if path.is_dir() and (path / "tracks.csv").is_file():
        return ReplayEngine(path, images, config, loop=loop)
    if path.is_dir():
        from mhtrack.pipeline import TrackerEngine
        from mhtrack.sources import FolderSource
        return TrackerEngine(FolderSource(path, config.cameras.names, config.cameras.calibration or None), config)
    if path.is_file() or str(source).isdigit() or "://" in str(source):
        raise SourceError(f"{source}: a single video file or live camera is not a source yet; give a folder "
                          "with calibration/ and one video or image sequence per camera")
    raise SourceError(f"{source}: not found (expected a recorded run folder or a source folder with "
                      "calibration/ and per-camera videos or image sequences)")


class LiveServer:
    """An engine served over TCP and HTTP on one asyncio loop.

    ``port`` / ``http_port`` default to the config's [server] port and http_port (where an
    http_port of 0 means no dashboard); given here, 0 picks a free port. ``dashboard=False`` serves
    TCP only."""

    def __init__(self, engine, config: Config, recorder=None, state: str = "running", host: str | None = None,
                 port: int | None = None, http_port: int | None = None, dashboard: bool = True):
        from mhtrack.server.http import DashboardServer
        from mhtrack.server.service import Service
        from mhtrack.server.tcp import TcpServer
        sc = config.server
        self.service = Service(engine, sc, config.areas, recorder=recorder, state=state)
        host = sc.host if host is None else host
        self.tcp = TcpServer(self.service, host, sc.port if port is None else port, sc)
        if http_port is None:
            http_port = sc.http_port
            dashboard = dashboard and http_port != 0
        self.http = DashboardServer(self.service, host, http_port, sc.allowed_hosts) if dashboard else None
        self.tcp_address: tuple[str, int] | None = None
        self.http_address: tuple[str, int] | None = None
        self._watch: asyncio.Task | None = None

    async def start(self) -> None:
        self.tcp_address = await self.tcp.start()
        if self.http is not None:
            self.http_address = await self.http.start()
        self.service.start_engine(asyncio.get_running_loop())
        self._watch = asyncio.create_task(self.service.watch())

    async def close(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
            await asyncio.gather(self._watch, return_exceptions=True)
        await self.tcp.close()
        if self.http is not None:
            await self.http.close()
        await asyncio.to_thread(self.service.shutdown)


def token_folder() -> Path:
    """Where :func:`serve` writes a generated token: ``mhtrack/`` in the user's runtime folder
    (``$XDG_RUNTIME_DIR``, which only they may enter and which logging out empties), else in
    ``~/.local/state``."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    return (Path(runtime) if runtime else Path.home() / ".local" / "state") / "mhtrack"


def write_token_file(token: str, port: int) -> Path:
    """``token`` in ``token_folder()/token-PORT``, a new file that only the user may read."""
    folder = token_folder()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = folder / f"token-{port}"
    path.unlink(missing_ok=True)  # left by a server that was killed: its token is void
    # made with its mode, not chmod-ed after writing, so that it is never readable by others; and
    # O_EXCL refuses a link planted in its place
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    return path


def serve(server: LiveServer, announce=print) -> None:
    """Run ``server`` until interrupted (Ctrl-C). A token it generated is announced once, with the
    dashboard's one-time login link, and written to :func:`write_token_file`'s file for the time it
    runs."""
    async def main():
        await server.start()
        token_file = None
        try:
            host, port = server.tcp_address
            announce(f"mhtrack: target server on {host}:{port}")
            if server.http_address:
                announce(f"mhtrack: dashboard on http://{server.http_address[0]}:{server.http_address[1]}/")
            if server.service.token_generated:
                token_file = write_token_file(server.service.token, port)
                line = (f"mhtrack: no token configured, so control needs this one: {server.service.token} "
                        f"(in {token_file}, readable by you only, for clients' --token-file)")
                if server.http_address:
                    login = server.http.login
                    line += (f"; log the dashboard in once, within {login.ttl_s / 60:g} minutes, at "
                             f"http://{server.http_address[0]}:{server.http_address[1]}/?login={login.issue()}")
                announce(line)
            await asyncio.Event().wait()
        finally:
            await server.close()
            if token_file is not None:
                token_file.unlink(missing_ok=True)
    asyncio.run(main())


class ServerThread:
    """Runs a :class:`LiveServer` on its own event loop in a background thread; a context manager.
    ``start`` returns once both servers listen."""

    def __init__(self, server: LiveServer, start_timeout_s: float = 10.0):
        self.server = server
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="mhtrack-server", daemon=True)
        self._timeout = start_timeout_s

    def start(self) -> "ServerThread":
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(self._timeout)
        return self

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(self._timeout)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(self._timeout)
        self.loop.close()

    def __enter__(self) -> "ServerThread":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
