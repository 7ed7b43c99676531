"""`magman dashboard`: the live page in the browser (simulated platform started from the page)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from magman import config
from magman.errors import MagmanError

from .groups import app
from .output import console
from .validation import checked


def serve_until_interrupted(server, what: str) -> None:
    """Print where the page is (and the token), then wait for Ctrl-C (or the end of the server's process)."""
    announce(server, what)
    console.print("Ctrl-C stops it (any run is stopped with the coils off)")
    try:
        while not server.link.lost.is_set():
            time.sleep(0.5)
        console.print("dashboard: nothing left to serve; stopping")
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


def announce(server, what: str) -> None:
    console.print(f"dashboard ({what}) at {server.url}" + (f"?token={server.token}" if server.token else ""))
    if server.token:
        console.print(f"control token: {server.token}  (needed because the server listens on {server.host})")


def start_server(options, link=None):
    """The page's server in a process of its own (MagmanError when it cannot listen)."""
    from magman.dashboard import DashboardServer

    def lost(server) -> None:
        goes_on = "; the loop goes on without a page" if options.mode == "run" else ""
        console.print(f"[yellow]dashboard: the page's server process ended (exit code {server.exit_code()})"
                      f"{goes_on}[/yellow]")

    return DashboardServer(options, link, on_lost=lost).start()


@app.command("dashboard")
def dashboard_command(
    preset: str = typer.Option("filip2015", "--preset", help="Platform preset or TOML drawn before a task starts."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on; any other than 127.0.0.1 needs "
                             "the printed token for control."),
    port: int = typer.Option(8050, "--port", callback=checked("port"), help="TCP port."),
    out: Path | None = typer.Option(None, "--out", help="Folder of run folders for the runs started from the page "
                                    "(default $MAGMAN_RUNS or ./runs)."),
    calibration: Path = typer.Option(Path("calibration"), "--calibration-out",
                                     help="Where the calibration wizard writes camera.toml and platform.toml."),
    task: str | None = typer.Option(None, "--start", help="Start this task right away (else choose on the page)."),
) -> None:
    """Serve the live dashboard: top view, camera, strip charts, controls, calibration wizard."""
    from magman.dashboard import ServerOptions
    from magman.dashboard.live import live_link
    from magman.io import default_root

    config.load(preset)
    if not 0 < port < 65536:
        raise MagmanError(f"--port = {port}: must be between 1 and 65535")
    link = live_link(preset=preset, runs=out if out is not None else default_root())
    server = start_server(ServerOptions(mode="live", preset=preset, host=host, port=port,
                                        calibration_out=calibration), link)
    if task is not None:
        try:
            link.host.command("start", {"task": task})
        except BaseException:
            server.stop()
            raise
        link.push_session()
    serve_until_interrupted(server, "simulation")
