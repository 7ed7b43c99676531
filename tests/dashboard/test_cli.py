"""`magman dashboard` input errors and process lifetimes, and `magman run --dashboard` serving a real run
(slow: a wall-clock run) that outlives a killed server."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from magman.cli.main import main
from magman.dashboard.server import free_port


ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}


def children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(child) for child in (task / "children").read_text().split()]
        except OSError:
            pass
    return found


def server_process(pid: int) -> int:
    """The dashboard's server process among ``pid``'s children (the spawned one; not the resource tracker)."""
    for child in children(pid):
        if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
            return child
    raise AssertionError(f"no spawned server process under {pid}")


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def connect(port: int, process, seconds: float = 120.0):
    import websockets.sync.client as ws_client

    deadline = time.monotonic() + seconds
    while True:
        try:
            return ws_client.connect(f"ws://127.0.0.1:{port}/ws")
        except OSError:
            assert time.monotonic() < deadline and process.poll() is None, process.stderr.read()
            time.sleep(0.2)


def test_bad_port_and_preset_are_one_line_errors(capsys):
    assert main(["dashboard", "--port", "0"]) == 2
    assert "--port = 0" in capsys.readouterr().err
    assert main(["dashboard", "--preset", "no-such-preset"]) == 2
    assert "no-such-preset" in capsys.readouterr().err


def test_the_server_and_frame_processes_end_with_the_dashboard_process(tmp_path):
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "magman", "dashboard", "--port", str(port), "--out",
                                str(tmp_path)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with connect(port, process) as connection:
            assert json.loads(connection.recv(timeout=10))["type"] == "hello"
        server = server_process(process.pid)
        deadline = time.monotonic() + 30
        while not children(server):  # the frame process
            assert time.monotonic() < deadline, "no frame process"
            time.sleep(0.1)
        frames = children(server)[0]
        os.kill(process.pid, signal.SIGKILL)  # no clean-up of any kind in the dashboard's process
        process.wait(10)
        deadline = time.monotonic() + 10
        while alive(server) or alive(frames):
            assert time.monotonic() < deadline, "the server or frame process outlived the dashboard process"
            time.sleep(0.1)
    finally:
        process.kill()


@pytest.mark.slow
def test_run_with_dashboard_streams_the_run_and_goes_on_when_the_server_dies(tmp_path):
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "magman", "run", "--task", "regulate", "--duration", "8",
                                "--out", str(tmp_path), "--dashboard", "--dashboard-port", str(port), "--json"],
                               env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with connect(port, process) as connection:
            hello = json.loads(connection.recv(timeout=10))
            assert hello["mode"] == "run"
            items = []
            while len(items) < 20:
                message = json.loads(connection.recv(timeout=20 if items else 600))  # a cold numba cache compiles
                if message["type"] == "state":
                    items += message["items"]
            assert items[-1]["t"] > items[0]["t"] and len(items[-1]["u"]) == 16
            os.kill(server_process(process.pid), signal.SIGKILL)  # a crash of the server's process
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "the loop goes on without a page" in " ".join((out + err).split())  # (the console wraps lines)
    metrics = json.loads(out[out.index("{"):])
    assert metrics["ticks"] > 7 * 270  # the loop ran its 8 s to the end


def test_vision_detect_reads_the_colour_thresholds_the_wizard_wrote(tmp_path, capsys):
    import cv2

    from magman import config
    from magman.dashboard.calibration import CalibrationWizard
    from magman.dashboard.frames import CameraView

    platform = config.load("filip2015")
    image = CameraView(platform).raw({"plant": [[0.01, -0.005, 0.0, 0.0]]})  # one blue ball, rendered
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    found = {}
    for name, hue in (("right", (95, 130)), ("wrong", (40, 60))):
        wizard = CalibrationWizard(platform, tmp_path / name)
        wizard.capture(image)
        wizard.mask("blue", *hue, 90, 40)
        colors = wizard.save()["colors"]
        assert main(["vision", "detect", str(tmp_path / "frame.png"), "--colors", "blue", "--thresholds", colors,
                     "--json"]) == 0
        found[name] = json.loads(capsys.readouterr().out)[0]["balls"]  # one object per image
    right, wrong = found["right"], found["wrong"]
    assert len(right) == 1 and abs(right[0]["x"] - 0.01) < 0.002
    assert not wrong  # green hues only: the blue ball is not accepted
    (tmp_path / "bad.toml").write_text("[blue]\nhue_low = 400\nhue_high = 130\nsaturation_min = 90\nvalue_min = 40\n")
    assert main(["vision", "detect", str(tmp_path / "frame.png"), "--thresholds", str(tmp_path / "bad.toml")]) == 2
    assert "hue_low = 400" in capsys.readouterr().err
