"""Shared pieces of the dashboard tests: a small logged run, chessboard images, the browser."""

from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "dashboard"
SKIP_BROWSER = ("magman set-up: no chromium found and not root with apt-get here; install it (Debian/Ubuntu: "
                "sudo apt-get install chromium) to run the browser tests; they are skipped until then")


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def logged_run(root: Path, seconds: float = 4.0):
    """A run folder with the channels of a wall-clock run (made up, plain numbers), for replay tests."""
    from magman import config
    from magman.io import RunLog, open_run

    platform = config.load("filip2015")
    rate, frame_rate = 270.0, 45.0
    t = np.arange(int(seconds * rate)) / rate
    x, y = 0.02 * np.cos(t), 0.02 * np.sin(t)
    with RunLog.create(root, name="run-regulate", platform=platform, meta={"scenario": "regulate"}) as log:
        columns = ("t", "x_est", "y_est", "vx_est", "vy_est", "fx_desired", "fy_desired", "fx_applied",
                   "fy_applied", "status", "frame")
        rows = np.column_stack([t, x, y, -y, x, 0 * t, 0 * t, 0 * t, 0 * t, 0 * t, np.floor(t * frame_rate)])
        log.channel("control", columns).extend(rows)
        coils = np.column_stack([t, *(np.full_like(t, k / 16) for k in range(16))])
        log.channel("coils", ("t", *(f"u{k}" for k in range(16)))).extend(coils)
        frames = np.arange(int(seconds * frame_rate)) / frame_rate
        log.channel("camera", ("arrival", "time", "sequence", "x", "y")).extend(
            np.column_stack([frames + 0.03, frames, np.arange(len(frames)), 0.02 * np.cos(frames),
                             0.02 * np.sin(frames)]))
        log.channel("plant", ("t", "x", "y", "vx", "vy", "s", "z")).extend(
            np.column_stack([t, x, y, -y, x, 0 * t, 0 * t]))
        folder = log.folder
    return open_run(folder)


def chessboards(count: int = 6):
    """Grey chessboard images (9x6 inner corners, 20 mm) seen by the preset's camera intrinsics."""
    from scipy.spatial.transform import Rotation

    from magman import config
    from magman.vision import CameraModel
    from magman.vision.render import render_chessboard

    camera = CameraModel.from_config(config.load("filip2015").camera).with_pose(np.eye(3), np.zeros(3))
    rng = np.random.default_rng(3)
    images = []
    for i in range(count):
        rotation = Rotation.from_euler("xyz", rng.uniform(-25, 25, 3), degrees=True).as_matrix()
        centre = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.35, 0.45)])
        images.append(render_chessboard(camera, rotation, centre - rotation @ np.array([0.08, 0.05, 0.0]),
                                        (9, 6), 0.02, seed=i))
    return camera, images


def require_browser() -> str:
    path = chromium()
    if path is None:
        pytest.skip(SKIP_BROWSER)
    return path


@contextmanager
def live_hub(runs: Path, **options):
    """A ``magman dashboard`` in this process, for FastAPI's TestClient: the loop side (link, LiveHost) and the
    server's hub on the two ends of the same pipe and shared memory the two processes use.

    Yields ``(hub, host)``.
    """
    from magman.dashboard.link import LoopClient
    from magman.dashboard.live import live_link
    from magman.dashboard.server import Hub

    link = live_link(runs=runs)
    client = LoopClient(link.remote())
    hub = Hub(loop=client, **options)
    client.start()
    link.start()
    link.push_session()
    try:
        yield hub, link.host
    finally:
        link.host.close()
        link.close()
        client.closed.wait(5)
        client.close()
        link.free()
