"""`magman dashboard` input errors, and `magman run --dashboard` serving a real run (slow: a wall-clock run)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from magman.cli.main import main
from magman.dashboard.server import free_port


def test_bad_port_and_preset_are_one_line_errors(capsys):
    assert main(["dashboard", "--port", "0"]) == 2
    assert "--port = 0" in capsys.readouterr().err
    assert main(["dashboard", "--preset", "no-such-preset"]) == 2
    assert "no-such-preset" in capsys.readouterr().err


@pytest.mark.slow
def test_run_with_dashboard_streams_the_run(tmp_path):
    import websockets.sync.client as ws_client

    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    process = subprocess.Popen([sys.executable, "-m", "magman", "run", "--task", "regulate", "--duration", "6",
                                "--out", str(tmp_path), "--dashboard", "--dashboard-port", str(port), "--json"],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                connection = ws_client.connect(f"ws://127.0.0.1:{port}/ws")
                break
            except OSError:
                assert time.monotonic() < deadline and process.poll() is None, process.stderr.read()
                time.sleep(0.2)
        with connection:
            hello = json.loads(connection.recv(timeout=10))
            assert hello["mode"] == "run"
            items = []
            while len(items) < 20:
                message = json.loads(connection.recv(timeout=20))
                if message["type"] == "state":
                    items += message["items"]
            assert items[-1]["t"] > items[0]["t"] and len(items[-1]["u"]) == 16
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert json.loads(out[out.index("{"):])["ticks"] > 0
