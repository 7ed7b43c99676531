"""The state buffer, the WebSocket protocol (FastAPI's TestClient), the loop-side blocks, the wizard."""

from __future__ import annotations

import base64
import time

import cv2
import numpy as np
from fastapi.testclient import TestClient

from magman.dashboard import Hub, StateBuffer, create_app
from magman.dashboard.server import sanitize

from .helpers import chessboards, logged_run


def test_buffer_drops_the_oldest_and_tells_a_late_reader_what_it_missed():
    buffer = StateBuffer(4)
    for i in range(10):
        assert buffer.publish(i) == i
    items, newest, missed = buffer.since(-1)
    assert items == [6, 7, 8, 9] and newest == 9 and missed == 6
    assert buffer.dropped == 6
    assert buffer.since(9) == ([], 9, 0)
    items, _, missed = buffer.since(7)
    assert items == [8, 9] and missed == 0
    items, _, missed = buffer.since(5, limit=2)
    assert items == [8, 9] and missed == 2


def test_sanitize_turns_nan_into_null_for_json():
    assert sanitize({"a": [float("nan"), 1.0, float("inf")], "b": np.array([2.0])}) == {"a": [None, 1.0, None],
                                                                                      "b": [2.0]}


def _receive(ws, kind: str, seconds: float = 30.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        message = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind!r} message in {seconds} s")


def test_first_page_holds_control_second_only_watches(tmp_path):
    client = TestClient(create_app(Hub(runs=tmp_path)))
    with client.websocket_connect("/ws") as first, client.websocket_connect("/ws") as second:
        hello = first.receive_json()
        assert hello["type"] == "hello" and hello["mode"] == "live" and not hello["token_required"]
        assert len(hello["geometry"]["coils"]) == 16
        assert {t["name"] for t in hello["choices"]["tasks"]} >= {"regulate", "sync2", "swap"}
        second.receive_json()
        assert _receive(second, "control")["you"] is False
        second.send_json({"type": "claim"})
        assert "held by page #" in _receive(second, "error")["message"]
        second.send_json({"type": "command", "name": "all_off"})
        assert "only watches" in _receive(second, "error")["message"]
        first.send_json({"type": "command", "name": "target", "x": 0.0, "y": 0.0})
        assert "no run" in _receive(first, "error")["message"]
        first.send_json({"type": "release"})
        second.send_json({"type": "claim"})
        deadline = time.monotonic() + 10
        while not _receive(second, "control")["you"]:
            assert time.monotonic() < deadline


def test_other_hosts_need_the_token(tmp_path):
    hub = Hub(runs=tmp_path, host="0.0.0.0")
    assert hub.token
    client = TestClient(create_app(hub))
    with client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["token_required"]
        assert _receive(ws, "control")["owner"] is None
        ws.send_json({"type": "claim", "token": "wrong"})
        assert "token" in _receive(ws, "error")["message"]
        ws.send_json({"type": "claim", "token": hub.token})
        deadline = time.monotonic() + 10
        while not _receive(ws, "control")["you"]:
            assert time.monotonic() < deadline
    assert client.post("/api/calibration/save").status_code == 400


def test_live_run_streams_state_and_all_off_acts_within_one_control_period(tmp_path):
    hub = Hub(runs=tmp_path)
    client = TestClient(create_app(hub))
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json({"type": "command", "name": "start", "task": "regulate"})
        deadline = time.monotonic() + 600  # a cold numba cache compiles the control stack first
        while not (hub.session is not None and hub.session.running):
            assert time.monotonic() < deadline, "the run did not start"
            assert hub.session is None or hub.session.error is None, hub.session.error
            time.sleep(0.05)
        state = _receive(ws, "state")["items"][-1]
        assert {"t", "est", "meas", "u", "plant", "ref", "lateness", "coils_off"} <= set(state)
        assert len(state["u"]) == 16 and state["ref"] == [[0.0, 0.0]]
        executor = hub.session.attached.executor
        gate = hub.session.attached.gate
        asked = time.monotonic() - executor.loop.start  # loop time of the request
        ws.send_json({"type": "command", "name": "all_off"})
        deadline = time.monotonic() + 5
        while np.isnan(gate.engaged_at):
            assert time.monotonic() < deadline
            time.sleep(0.001)
        # the first tick that starts after the request holds the coils off: within one period of it
        assert gate.engaged_at <= asked + 1.0 / 270 + 0.02  # + the WebSocket's own delivery time
        assert not np.any(hub.session.attached.executor.driver.weights)
        for _ in range(3):
            state = _receive(ws, "state")["items"][-1]
        assert state["coils_off"] and max(state["u"]) == 0.0
        ws.send_json({"type": "command", "name": "stop"})
        deadline = time.monotonic() + 10
        while hub.session.running:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert hub.session.ended()["cause"] is None
    assert (hub.session.folder / "channels" / "control.f64").stat().st_size > 0


def test_replay_seek_changes_the_time(tmp_path):
    hub = Hub(mode="replay")
    hub.open_replay(logged_run(tmp_path))
    client = TestClient(create_app(hub))
    with client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["mode"] == "replay"
        ws.send_json({"type": "command", "name": "seek", "t": 2.5})
        deadline = time.monotonic() + 10
        while True:
            items = _receive(ws, "state")["items"]
            if abs(items[-1]["t"] - 2.5) < 1 / 270 + 1e-9:
                break
            assert time.monotonic() < deadline
        state = items[-1]
        np.testing.assert_allclose(state["est"][0][:2], [0.02 * np.cos(state["t"]), 0.02 * np.sin(state["t"])],
                                   atol=1e-12)
        assert len(state["u"]) == 16 and state["replay"]["end"] > 3.9
        ws.send_json({"type": "command", "name": "speed", "value": 4})
        ws.send_json({"type": "command", "name": "play"})
        started = time.monotonic()
        while _receive(ws, "state")["items"][-1]["t"] < state["t"] + 1.0:  # 4x speed: 1 s of log in 0.25 s
            assert time.monotonic() < started + 5
        ws.send_json({"type": "command", "name": "target", "x": 0, "y": 0})
        assert "not available in a replay" in _receive(ws, "error")["message"]
    hub.close()


def test_calibration_wizard_recovers_the_camera_from_rendered_frames(tmp_path):
    from magman import config
    from magman.vision import CameraModel

    hub = Hub(calibration_out=tmp_path / "calibration")
    client = TestClient(create_app(hub))
    truth, images = chessboards()
    encoded = ["data:image/png;base64," + base64.b64encode(cv2.imencode(".png", im)[1].tobytes()).decode()
               for im in images]
    report = client.post("/api/calibration/intrinsics", json={"images": encoded, "pattern": "9x6",
                                                               "square": 0.02}).json()
    assert report["used"] == len(images) and report["rms_px"] < 0.3
    np.testing.assert_allclose(np.array(report["K"])[[0, 1], [0, 1]], truth.K[[0, 1], [0, 1]], rtol=0.01)
    assert client.post("/api/calibration/capture").headers["content-type"] == "image/jpeg"
    points = client.get("/api/calibration/points").json()["points"]
    platform_camera = CameraModel.from_config(config.load("filip2015").camera)
    chosen = [points[k] for k in (0, 3, 5, 10, 12, 15)]
    clicks = [{"name": p["name"], "u": u, "v": v} for p, (u, v) in
              zip(chosen, platform_camera.project(np.array([[p["x"], p["y"], p["z"]] for p in chosen])))]
    assert client.post("/api/calibration/pose", json={"clicks": clicks[:3]}).status_code == 400
    pose = client.post("/api/calibration/pose", json={"clicks": clicks}).json()
    assert pose["rms_px"] < 0.5
    assert abs(pose["camera_height_m"] - 0.385) < 0.005
    mask = client.post("/api/calibration/mask", json={"color": "blue", "hue_low": 95, "hue_high": 130,
                                                      "saturation_min": 90, "value_min": 40})
    assert mask.status_code == 200 and mask.headers["content-type"] == "image/png"
    written = client.post("/api/calibration/save").json()
    camera = CameraModel.load(written["camera"])
    np.testing.assert_allclose(camera.t, platform_camera.t, atol=0.005)
    assert config.load(written["platform"]).camera.resolution == (640, 480)
    assert "blue" in open(written["colors"]).read()
