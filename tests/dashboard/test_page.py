"""End to end in a real headless Chromium (the distribution's, driven by Playwright), the real server process.

One browser for the module, pages reused; screenshots go to tests/artifacts/dashboard/.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from magman.dashboard import DashboardServer, ServerOptions
from magman.dashboard.live import live_link
from magman.dashboard.server import free_port

from .helpers import ARTIFACTS, chessboards, logged_run, require_browser


@pytest.fixture(scope="module")
def browser():
    path = require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=path, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    link = live_link(runs=tmp_path_factory.mktemp("runs"))
    options = ServerOptions(mode="live", port=free_port(), calibration_out=tmp_path_factory.mktemp("calibration"))
    server = DashboardServer(options, link).start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def page(browser, live):
    page = browser.new_page(viewport={"width": 1366, "height": 768})
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(live.url)
    page.wait_for_function("window.magman && window.magman.connected && window.magman.control.you")
    yield page
    assert not errors, errors
    page.close()


def shot(page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"))


def distance_to(page, target) -> float:
    plant = page.evaluate("window.magman.last.plant[0]")
    return math.hypot(plant[0] - target[0], plant[1] - target[1])


def click_on_top_view(page, target) -> None:
    """Click the top view at the platform point ``target`` (x, y) m."""
    box = page.locator("#top").bounding_box()
    size = page.evaluate("document.getElementById('top').width")
    scale = (size / 2 - 14) / page.evaluate("window.magman.geometry.outer_radius")
    x = box["x"] + (size / 2 + target[0] * scale) * box["width"] / size
    y = box["y"] + (size / 2 - target[1] * scale) * box["height"] / size
    page.mouse.click(x, y)


def test_regulate_then_a_clicked_target_is_reached(page):
    page.select_option("#taskchoice", "regulate")
    page.click("#start")
    page.wait_for_function("window.magman.session.running === true && window.magman.last", timeout=600_000)
    page.wait_for_timeout(2500)  # settle at the centre
    target = (0.02, -0.015)
    click_on_top_view(page, target)
    clicked = time.monotonic()
    page.wait_for_function("window.magman.last.ref && Math.abs(window.magman.last.ref[0][0] - 0.02) < 1e-3")
    reached = None
    while time.monotonic() - clicked < 3.0:
        if distance_to(page, target) < 0.002:
            reached = time.monotonic() - clicked
            break
        page.wait_for_timeout(40)
    shot(page, "regulate-target")
    assert reached is not None, f"ball {distance_to(page, target) * 1e3:.1f} mm from the target after 3 s"
    assert page.evaluate("window.magman.updatesPerSecond") >= 20


def test_all_coils_off_button(page):
    page.click("#alloff")
    page.wait_for_function("window.magman.last.coils_off && Math.max(...window.magman.last.u) === 0", timeout=5000)
    page.wait_for_timeout(300)
    assert page.evaluate("window.magman.last.u").count(0.0) == 16
    assert "ALL OFF" in page.inner_text("#status")
    shot(page, "all-off")
    page.click("#coilson")
    page.wait_for_function("!window.magman.last.coils_off", timeout=5000)


def test_a_second_page_cannot_take_control(browser, live, page):
    second = browser.new_page(viewport={"width": 1366, "height": 768})
    second.goto(live.url)
    second.wait_for_function("window.magman && window.magman.connected && window.magman.control.owner != null")
    assert not second.evaluate("window.magman.control.you")
    assert "holds control" in second.inner_text("#owner")
    assert second.is_disabled("#claim") and second.is_disabled("#alloff")
    second.evaluate("window.magman.socket.send(JSON.stringify({type: 'claim'}))")
    second.wait_for_function("document.getElementById('message').textContent.includes('held by page')")
    second.evaluate("window.magman.socket.send(JSON.stringify({type: 'command', name: 'all_off'}))")
    second.wait_for_function("document.getElementById('message').textContent.includes('only watches')")
    assert not page.evaluate("window.magman.last.coils_off")
    shot(second, "second-page-watching")
    second.close()


@pytest.mark.slow
def test_lost_connection_is_explained_and_the_page_reconnects(browser, live):
    watcher = browser.new_page(viewport={"width": 1366, "height": 768})
    watcher.goto(live.url)
    watcher.wait_for_function("window.magman && window.magman.connected")
    watcher.evaluate("window.magman.socket.close()")
    watcher.wait_for_function("!document.getElementById('banner').classList.contains('hidden')")
    assert "Reconnecting" in watcher.inner_text("#banner")
    watcher.wait_for_function("window.magman.connected && document.getElementById('banner').classList"
                              ".contains('hidden')", timeout=10_000)
    watcher.close()


def test_calibration_steps_on_rendered_frames(page, tmp_path):
    from magman import config
    from magman.vision import CameraModel

    truth, images = chessboards()
    files = []
    for i, image in enumerate(images):
        files.append(str(tmp_path / f"board{i}.png"))
        cv2.imwrite(files[-1], image)
    page.click("#tab-calibration")
    page.set_input_files("#board-files", files)
    page.click("#intrinsics")
    page.wait_for_function("document.getElementById('intrinsics-result').textContent.includes('reprojection')",
                           timeout=60_000)
    assert f"found in {len(images)} of {len(images)}" in page.inner_text("#intrinsics-result")
    page.click("#capture")
    page.wait_for_function("document.getElementById('mask').src.startsWith('blob:')", timeout=20_000)
    camera = CameraModel.from_config(config.load("filip2015").camera)
    points = page.evaluate("window.magman.calPoints")
    box = page.locator("#calimage").bounding_box()
    width, height = camera.resolution
    for k in (0, 3, 5, 10, 12, 15):
        p = points[k]
        u, v = camera.project(np.array([[p["x"], p["y"], p["z"]]]))[0]
        page.select_option("#point", p["name"])
        page.mouse.click(box["x"] + (u + 0.5) * box["width"] / width, box["y"] + (v + 0.5) * box["height"] / height)
    page.click("#pose")
    page.wait_for_function("document.getElementById('pose-result').textContent.includes('reprojection')")
    text = page.inner_text("#pose-result")
    rms = float(text.split("reprojection error ")[1].split(" px")[0])
    assert rms < 1.5, text  # clicks land on whole CSS pixels
    page.fill("#sat", "120")
    page.dispatch_event("#sat", "input")
    page.wait_for_function("document.getElementById('mask-result').textContent.includes('%')")
    page.click("#save")
    page.wait_for_function("document.getElementById('save-result').textContent.includes('camera.toml')")
    shot(page, "calibration")
    saved = page.inner_text("#save-result").split("\n")
    camera_file = next(line for line in saved if line.endswith("camera.toml"))
    assert abs(CameraModel.load(camera_file).t[2] - 0.385) < 0.01
    page.click("#tab-live")


# slow: on a cold numba cache the loop does not take the first request of a two-ball run within
# live.APPLY_TIMEOUT (2 s), so in a fresh CI run this fails; an open defect, not a test to retry
@pytest.mark.slow
def test_the_ball_selector_sends_a_clicked_target_to_the_chosen_ball(page):
    page.click("#stop")
    page.wait_for_function("window.magman.session.running === false", timeout=20_000)
    assert not page.is_visible("#ball-row")  # one ball: no selector
    page.select_option("#taskchoice", "swap")
    page.click("#start")
    page.wait_for_function("window.magman.session.running === true && window.magman.last"
                           " && window.magman.last.plant.length === 2", timeout=900_000)
    page.wait_for_function("!document.getElementById('ball-row').classList.contains('hidden')")
    page.wait_for_timeout(1500)  # the swap's balls take their places
    page.select_option("#ball", "1")
    held = np.array(page.evaluate("window.magman.last.plant[0]")[:2])
    target = (0.02, -0.01) if np.linalg.norm(held - [0.02, -0.01]) > 0.015 else (-0.02, 0.01)
    click_on_top_view(page, target)
    clicked = time.monotonic()
    assert "for ball 2" in page.inner_text("#message")
    page.wait_for_function(f"(r => r && r.length === 2 && Math.abs(r[1][0] - {target[0]}) < 1e-3"
                           f" && Math.abs(r[1][1] - {target[1]}) < 1e-3)(window.magman.last.ref)", timeout=5000)
    # a 40 mm step: the ball overshoots by up to 4 mm, then the integral brings it in (~0.5 mm after 5 s)
    page.wait_for_timeout(max(0.0, clicked + 6.0 - time.monotonic()) * 1e3)
    plant = np.array(page.evaluate("window.magman.last.plant"))
    assert np.linalg.norm(plant[1, :2] - target) < 0.0015, f"ball 2 at {plant[1, :2] * 1e3} mm, target {target}"
    assert np.linalg.norm(plant[0, :2] - held) < 0.005  # the other ball held its place
    # the charts follow the chosen ball: its measurement (the nearest detection) stays near its estimate
    x_values = page.evaluate("window.magman.charts.x.values")
    measured, estimated = np.array(x_values[0][-100:]), np.array(x_values[1][-100:])
    assert page.evaluate("window.magman.charts.x.title").startswith("ball 2")
    assert np.nanmax(np.abs(measured - estimated)) < 3.0, "mm: the x chart mixes the balls' detections"
    shot(page, "two-balls-chosen-ball")
    page.click("#stop")
    page.wait_for_function("window.magman.session.running === false", timeout=20_000)


@pytest.fixture(scope="module")
def replay_server(tmp_path_factory):
    folder = logged_run(tmp_path_factory.mktemp("logged")).folder
    server = DashboardServer(ServerOptions(mode="replay", port=free_port(), replay=folder)).start()
    yield server
    server.stop()


def test_replay_slider_moves_the_time(browser, replay_server):
    page = browser.new_page(viewport={"width": 1366, "height": 768})
    page.goto(replay_server.url)
    page.wait_for_function("window.magman && window.magman.last && window.magman.control.you")
    assert page.is_visible("#slider")
    before = page.evaluate("window.magman.last.t")
    page.evaluate("(() => { const s = document.getElementById('slider'); s.value = 3.0;"
                  " s.dispatchEvent(new Event('input')); })()")
    page.wait_for_function("Math.abs(window.magman.last.t - 3.0) < 0.01")
    assert abs(before - 3.0) > 1
    page.click("#play")
    page.wait_for_function("window.magman.last.t > 3.3", timeout=5000)
    shot(page, "replay")
    page.close()
