"""The state buffer and the shared ring, the WebSocket protocol (FastAPI's TestClient), the loop-side blocks,
the wizard."""

from __future__ import annotations

import base64
import time

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from magman.dashboard import StateBuffer
from magman.dashboard.server import Hub, create_app, sanitize

from .helpers import chessboards, live_hub, logged_run

# TestClient's receive has no deadline: a message that never comes fails the test (pytest-timeout)
# instead of stalling the suite; the live runs may first compile the control stack from cold
pytestmark = pytest.mark.timeout(1200)
PROTOCOL_ONLY = pytest.mark.timeout(120)  # tests that start no run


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


WRITE_NUMBERED = """
import sys
import numpy as np
from magman.dashboard.shared import SnapshotRing

ring = SnapshotRing.attach(sys.argv[1])
ones = np.ones((2, 2))
for n in range(int(sys.argv[2])):  # snapshot n has every number equal to n: a torn copy would mix two
    ring.write(float(n), frame=n, innovation=n, lateness=n, coils_off=False, tripped=False, status=f"s{n}",
               excitation=np.full(16, float(n)), positions=n * ones, velocities=n * ones, measurements=n * ones,
               force=n * ones, plant=np.full((2, 5), float(n)), reference=n * ones)
ring.close()
"""


def test_ring_keeps_the_newest_and_a_reader_never_gets_a_slot_torn_by_the_writer():
    import os
    import subprocess
    import sys
    from pathlib import Path

    from magman.dashboard.shared import SnapshotRing

    ring = SnapshotRing.create(16, 2, slots=4)
    try:
        assert ring.since(-1) == ([], -1, 0) and ring.latest() is None
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
        writer = subprocess.Popen([sys.executable, "-c", WRITE_NUMBERED, ring.name, "50000"], env=env)
        last, seen, missed = -1, 0, 0
        while writer.poll() is None or ring.last_sequence > last:
            items, last, skipped = ring.since(last)
            missed += skipped
            for item in items:
                n = item["t"]
                values = [item["frame"], item["innovation"], item["lateness"], *item["u"],
                          *(v for row in item["est"] + item["meas"] + item["force"] + item["plant"] + item["ref"]
                            for v in row)]
                assert values == [n] * len(values) and item["alloc"] == f"s{int(n)}", item
                seen += 1
        assert writer.wait() == 0
        assert last == 49_999 and seen + missed == 50_000 and seen > 0
        items, newest, skipped = ring.since(-1)  # a full ring: the newest slots - 1 (the next may be in writing)
        assert [item["t"] for item in items] == [49_997.0, 49_998.0, 49_999.0] and skipped == 49_997
        ring.coils_off = True  # the server's side sees the switch the loop's gate reads
        other = SnapshotRing.attach(ring.name)
        assert other.switch[0] == 1 and other.coils_off
        other.close()
    finally:
        ring.close()


def test_real_camera_frames_reach_the_page_through_the_frame_slot():
    from magman.dashboard.frames import FrameKeeper
    from magman.dashboard.link import LoopClient, LoopLink

    link = LoopLink(coils=16, balls=1, frames=(640, 480))
    client = LoopClient(link.remote())
    try:
        located = []
        keeper = FrameKeeper(lambda image: located.append(image.shape) or np.zeros((1, 2)), link.frames)
        rng = np.random.default_rng(1)
        image = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (9, 9), 3)
        keeper(image)
        keeper(np.zeros_like(image))  # within 1/4 s of the first: located, not copied again
        assert located == [image.shape, image.shape]
        np.testing.assert_array_equal(client.frames.image, image)
        hub = Hub(mode="run", loop=client)
        with TestClient(create_app(hub)) as http:
            response = http.get("/api/frame.jpg")
        shown = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
        assert shown.shape == image.shape and np.abs(shown.astype(int) - image).mean() < 8  # JPEG of that image
    finally:
        client.close()
        link.free()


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


@PROTOCOL_ONLY
def test_first_page_holds_control_second_only_watches(tmp_path):
    with live_hub(tmp_path) as (hub, _), TestClient(create_app(hub)) as client, \
            client.websocket_connect("/ws") as first, client.websocket_connect("/ws") as second:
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


@PROTOCOL_ONLY
def test_other_hosts_need_the_token(tmp_path):
    hub = Hub(host="0.0.0.0")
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
    with live_hub(tmp_path) as (hub, host), TestClient(create_app(hub)) as client, \
            client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json({"type": "command", "name": "start", "task": "regulate"})
        deadline = time.monotonic() + 600  # a cold numba cache compiles the control stack first
        while not (host.session is not None and host.session.running):
            assert time.monotonic() < deadline, "the run did not start"
            assert host.session is None or host.session.error is None, host.session.error
            time.sleep(0.05)
        state = _receive(ws, "state")["items"][-1]
        assert {"t", "est", "meas", "u", "plant", "ref", "lateness", "coils_off"} <= set(state)
        assert len(state["u"]) == 16 and state["ref"] == [[0.0, 0.0]]
        executor = host.session.attached.executor
        gate = host.session.attached.gate
        asked = time.monotonic() - executor.loop.start  # loop time of the request
        ws.send_json({"type": "command", "name": "all_off"})
        deadline = time.monotonic() + 5
        while np.isnan(gate.engaged_at):
            assert time.monotonic() < deadline
            time.sleep(0.001)
        # the first tick that starts after the request holds the coils off: within one period of it
        assert gate.engaged_at <= asked + 1.0 / 270 + 0.02  # + the WebSocket's own delivery time
        assert not np.any(executor.driver.weights)
        for _ in range(3):
            state = _receive(ws, "state")["items"][-1]
        assert state["coils_off"] and max(state["u"]) == 0.0
        ws.send_json({"type": "command", "name": "stop"})
        deadline = time.monotonic() + 10
        while host.session.running:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        while _receive(ws, "session")["running"]:  # the loop's host tells the page that the run ended
            assert time.monotonic() < deadline
        session = host.session
    assert session.ended()["cause"] is None
    assert (session.folder / "channels" / "control.f64").stat().st_size > 0


def test_a_target_for_the_chosen_ball_of_a_two_ball_run_moves_that_ball_and_holds_the_other(tmp_path):
    with live_hub(tmp_path) as (hub, host), TestClient(create_app(hub)) as client, \
            client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json({"type": "command", "name": "start", "task": "swap"})
        deadline = time.monotonic() + 900  # a cold numba cache compiles the two-ball stack first
        while not (host.session is not None and host.session.running):
            assert time.monotonic() < deadline, "the run did not start"
            assert host.session is None or host.session.error is None, host.session.error
            time.sleep(0.05)
        ws.send_json({"type": "command", "name": "target", "x": 0.0, "y": 0.0, "ball": 2})
        assert "ball 3 of 2" in _receive(ws, "error")["message"]
        held = np.array(_receive(ws, "state")["items"][-1]["plant"][0][:2])
        target = np.array([0.02, -0.01]) if np.linalg.norm(held - [0.02, -0.01]) > 0.015 else np.array([-0.02, 0.01])
        ws.send_json({"type": "command", "name": "target", "x": target[0], "y": target[1], "ball": 1})
        started = time.monotonic()
        while True:
            state = _receive(ws, "state")["items"][-1]
            if state["ref"] and state["ref"][1] == list(target):
                break
            assert time.monotonic() < started + 5, state["ref"]
        assert hub.session_message()["gains"][1] is not None  # the chosen ball's regulator, tunable
        while np.linalg.norm(np.array(state["plant"][1][:2]) - target) > 0.003:
            assert time.monotonic() < started + 6, f"ball 2 at {state['plant'][1][:2]}, target {target}"
            state = _receive(ws, "state")["items"][-1]
        assert np.linalg.norm(np.array(state["plant"][0][:2]) - held) < 0.005  # the other ball held its place


@PROTOCOL_ONLY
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
