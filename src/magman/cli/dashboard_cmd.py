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
    """Print where the page is (and the token), then wait for Ctrl-C."""
    hub = server.hub
    console.print(f"dashboard ({what}) at {server.url}" + (f"?token={hub.token}" if hub.token else ""))
    if hub.token:
        console.print(f"control token: {hub.token}  (needed because the server listens on {server.host})")
    console.print("Ctrl-C stops it (any run is stopped with the coils off)")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


def start_server(hub, host: str, port: int):
    from magman.dashboard import DashboardServer

    if not 0 < port < 65536:
        raise MagmanError(f"--port = {port}: must be between 1 and 65535")
    return DashboardServer(hub, host, port).start()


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
    import asyncio

    from magman.dashboard import Hub
    from magman.io import default_root

    config.load(preset)
    hub = Hub(mode="live", preset=preset, host=host, runs=out if out is not None else default_root(),
              calibration_out=calibration)
    server = start_server(hub, host, port)
    if task is not None:
        from magman.dashboard.server import Client

        owner = Client(0, "command line")
        hub.owner = owner.id
        asyncio.run(hub.command(owner, "start", {"task": task}))
        hub.owner = None
    serve_until_interrupted(server, "simulation")
