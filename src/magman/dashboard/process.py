"""The dashboard's server in a process of its own, and its handle in the loop's process.

The loop's process (``magman run --dashboard``, ``magman dashboard``, ``magman replay --dashboard``)
starts :class:`DashboardServer`: a process of the ``spawn`` start method (a fresh interpreter: the loop's
process has threads, and nothing of it is inherited but the pipe end and the shared memory's names) that
runs :func:`serve`: the :class:`~magman.dashboard.server.Hub`, uvicorn in a thread, and the
:class:`~magman.dashboard.link.LoopClient`. The two processes share no interpreter lock: what the server
does (JSON, WebSockets, HTTP, calibration, replay) takes nothing from the loop but the other core.

Lifetimes: the server ends when its handle stops it, when the loop's process ends in any way (it reads the
end of the pipe; a daemon process is also terminated at the parent's exit), and ignores Ctrl-C (which the
terminal sends to both: the loop's process decides). When the server's process ends unexpectedly, the loop
goes on and ``on_lost`` says so (by default on stderr).
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from magman.errors import MagmanError

from .link import LoopClient, LoopLink, RemoteEnd

#: Niceness of the server's process (pages wait, the loop must not); its frame process runs at 10.
SERVER_NICENESS = 5


@dataclass
class ServerOptions:
    """What the server's process serves. ``platform``: drawn until the loop's host describes its own
    (default: ``preset``'s); ``replay``: the run folder to play (mode ``replay``)."""

    mode: str = "live"
    preset: str = "filip2015"
    platform: Any = None
    host: str = "127.0.0.1"
    port: int = 8050
    calibration_out: Path | None = None
    replay: Path | None = None


def _say_lost(server: DashboardServer) -> None:
    code = server.exit_code()
    sys.stderr.write(f"dashboard: the page's server process ended (exit code {code}); the loop goes on without "
                     "a page\n")
    sys.stderr.flush()


class DashboardServer:
    """The server's process, seen from the loop's process: ``start`` returns once it listens.

    ``link``: the loop's :class:`~magman.dashboard.link.LoopLink` (its ring, frames and host); without one
    (a replay) the link only carries the server's lifetime. ``on_lost(server)`` is called when the
    server's process ends before :meth:`stop`.
    """

    def __init__(self, options: ServerOptions, link: LoopLink | None = None, *, on_lost: Any = _say_lost):
        self.options = options
        self.link = link if link is not None else LoopLink()
        self.link.on_lost = lambda: on_lost(self) if on_lost is not None else None
        self.process: Any = None
        self.port = int(options.port)
        self.token: str | None = None

    @property
    def host(self) -> str:
        return self.options.host

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}/"

    def start(self, timeout: float = 120.0) -> DashboardServer:
        import multiprocessing

        if not 0 < self.port < 65536:
            raise MagmanError(f"--port = {self.port}: must be between 1 and 65535")
        context = multiprocessing.get_context("spawn")
        self.process = context.Process(target=serve, args=(self.options, self.link.remote()),
                                       name="magman-dashboard-server", daemon=True)
        self.process.start()
        self.link.release_remote()
        self.link.start()
        try:
            self.port, self.token = self.link.wait_listening(timeout)
        except BaseException:  # refused, or Ctrl-C while it starts: nothing is left running
            self.stop()
            raise
        return self

    def exit_code(self, wait: float = 1.0) -> int | None:
        if self.process is None:
            return None
        self.process.join(wait)
        return self.process.exitcode

    def stop(self) -> None:
        """Stop the host's runs (coils off), the server's process, and free the shared memory."""
        link = self.link
        close_host = getattr(link.host, "close", None)
        if close_host is not None:
            close_host()
        link.close()
        if self.process is not None:
            self.process.join(5.0)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(2.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(2.0)
        link.free()


def serve(options: ServerOptions, end: RemoteEnd) -> None:
    """The server's process: serve the page until the loop's process says stop or is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(SERVER_NICENESS)
    except OSError:
        pass
    from .server import AppServer, Hub

    client = LoopClient(end)
    try:
        hub = Hub(mode=options.mode, preset=options.preset, platform=options.platform, host=options.host,
                  calibration_out=options.calibration_out, loop=client if options.mode != "replay" else None)
        if options.replay is not None:
            from magman.io import open_run

            hub.open_replay(open_run(options.replay))
        client.start()
        app = AppServer(hub, options.host, options.port).start()
    except Exception as error:
        reason = str(error) if isinstance(error, MagmanError) else f"{type(error).__name__}: {error}"
        client.send(("failed", reason if reason.startswith("dashboard") else f"dashboard: {reason}"))
        client.close()
        return
    client.send(("listening", app.port, hub.token))
    client.closed.wait()
    app.stop()
    client.close()
