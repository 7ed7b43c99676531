"""Dashboard benchmark: what watching costs the loop.

The wall-clock loop of ``magman run`` (``--coils sim --camera sim``, task ``regulate``, 270 Hz, run log on)
twice in one process run: alone (the peer), and with the dashboard attached (the gate and tap blocks,
uvicorn serving in a thread of the same process) and three pages open. The pages are WebSocket clients in
a separate process (as browsers would be), each also fetching the camera image 4 times a second as the
page does. Reported: loop lateness p99 and control-step work (median, p99) with / without and their
ratios (target: within 5 %), snapshots delivered per second to each page, and the process CPU share
with / without (the difference is the server's share, page rendering and JSON included).

Usage: python benchmarks/bench_dashboard.py [--seconds S] [--pages N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from magman import config  # noqa: E402

PAGES_SCRIPT = r"""
import asyncio, json, sys, time, urllib.request
import websockets

url, pages, seconds, image_rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])

async def page(i):
    counts = {"items": 0, "frames": 0}
    frames = {"url": url + "api/frame.jpg"}
    async with websockets.connect(url.replace("http", "ws") + "ws", max_size=None) as ws:
        async def images():
            while True:
                await asyncio.to_thread(lambda: urllib.request.urlopen(frames["url"]).read())
                counts["frames"] += 1
                await asyncio.sleep(1.0 / image_rate)
        task = asyncio.create_task(images()) if image_rate > 0 else None
        start = None
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                message = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
            except asyncio.TimeoutError:
                continue
            if message["type"] == "session" and message.get("frames_port"):  # as the page does
                frames["url"] = f"http://127.0.0.1:{message['frames_port']}/frame.jpg"
            if message["type"] == "state":
                if start is None:
                    start = time.monotonic()
                counts["items"] += len(message["items"])
        if task is not None:
            task.cancel()
        span = time.monotonic() - (start or time.monotonic())
    return {"updates_per_s": counts["items"] / max(span, 1e-9), "images_per_s": counts["frames"] / seconds}

async def main():
    print(json.dumps(await asyncio.gather(*(page(i) for i in range(pages)))))

asyncio.run(main())
"""


def run_loop(seconds: float, root: Path, pages: int, image_rate: float = 4.0) -> dict:
    from magman.runtime import app
    from magman.runtime.supervisor import SafetyLimits

    platform = config.load("filip2015")
    limits = SafetyLimits(frame_timeout_periods=1e9, region_radius=None, divergence=1e9)
    from magman.io import RunLog

    with RunLog.create(root, name=f"bench-dashboard-{pages}", platform=platform) as log:
        built = app.build("regulate", coils="sim", camera="sim", platform=platform, seed=0, log=log,
                          limits=limits, install_signals=False)
        clients = None
        server = None
        executor = built.loop
        if pages:
            from magman.dashboard import DashboardServer, Hub
            from magman.dashboard.live import attach
            from magman.dashboard.server import free_port

            hub = Hub(mode="run")
            attached = attach(built.loop, hub.buffer, task="regulate")
            hub.attach_run(attached, platform, "regulate")
            executor = attached.executor
            server = DashboardServer(hub, "127.0.0.1", free_port()).start()
            clients = subprocess.Popen([sys.executable, "-c", PAGES_SCRIPT, server.url, str(pages),
                                        str(seconds + 4), str(image_rate)], stdout=subprocess.PIPE, text=True)
            time.sleep(3.0)  # the pages connect (and warm up) before the clock starts
        result = executor.run(seconds)
        page_figures = []
        if clients is not None:
            out, _ = clients.communicate(timeout=60)
            page_figures = json.loads(out.strip().splitlines()[-1])
            server.stop()
    timing = result.timing
    return {"ticks": result.ticks, "lateness_p99": timing.lateness_p99, "lateness_median": timing.lateness_median,
            "work_median": timing.work_median, "work_p99": timing.work_p99, "missed": timing.missed,
            "cpu": timing.cpu_share, "pages": page_figures}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--pages", type=int, default=3)
    parser.add_argument("--images", type=float, default=3.0, help="camera images per second each page asks for")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        run_loop(2.0, root, 0)  # compile and load caches once, not in the measured runs
        alone = run_loop(args.seconds, root, 0)
        watched = run_loop(args.seconds, root, args.pages, args.images)
    us = 1e6
    print(f"regulate at 270 Hz on the wall clock, {args.seconds:g} s per row, run log on")
    print(f"{'':28}{'alone (peer)':>14}{f'{args.pages} pages':>12}{'ratio':>8}")
    for key, label in (("lateness_median", "lateness median (us)"), ("lateness_p99", "lateness p99 (us)"),
                       ("work_median", "control step median (us)"), ("work_p99", "control step p99 (us)")):
        a, b = alone[key] * us, watched[key] * us
        print(f"{label:28}{a:14.1f}{b:12.1f}{b / a:8.3f}")
    print(f"{'missed slots':28}{alone['missed']:14d}{watched['missed']:12d}")
    print(f"{'process CPU share':28}{alone['cpu']:14.1%}{watched['cpu']:12.1%}"
          f"   (server: {watched['cpu'] - alone['cpu']:+.1%} of a core)")
    for i, page in enumerate(watched["pages"]):
        print(f"page {i + 1}: {page['updates_per_s']:.1f} snapshots/s, {page['images_per_s']:.1f} camera images/s")


if __name__ == "__main__":
    main()
