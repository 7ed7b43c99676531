"""Dashboard benchmark: what watching costs the loop.

The wall-clock loop of ``magman run`` (``--coils sim --camera sim``, task ``regulate``, 270 Hz, run log on)
twice in one process run: alone (the peer), and with the dashboard attached (the gate and tap blocks in
the loop's process, the server in its process of its own, fed by the shared-memory ring) and three pages
open. The pages are WebSocket clients in a separate process (as browsers would be), each also fetching the
camera image 3 times a second as the page does. Reported: loop lateness p99 and control-step work
(median, p99) with / without and their ratios (target: within 5 %), snapshots delivered per second to
each page, the loop process's CPU share with / without, and the CPU share of the server's process and of
its frame process (which renders the camera image).

Usage: python benchmarks/bench_dashboard.py [--seconds S] [--pages N] [--images R] [--repeat N] [--realtime]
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
        start = last = None
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                message = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
            except asyncio.TimeoutError:
                continue
            if message["type"] == "session" and message.get("frames_port"):  # as the page does
                frames["url"] = f"http://127.0.0.1:{message['frames_port']}/frame.jpg"
            if message["type"] == "state" and message["items"]:
                now = time.monotonic()
                if start is None:  # the rate counts from the first batch to the last one (the loop's run)
                    start = now
                else:
                    counts["items"] += len(message["items"])
                last = now
        if task is not None:
            task.cancel()
        span = last - start if start is not None else 0.0
    return {"updates_per_s": counts["items"] / max(span, 1e-9), "images_per_s": counts["frames"] / seconds}

async def main():
    print(json.dumps(await asyncio.gather(*(page(i) for i in range(pages)))))

asyncio.run(main())
"""


def run_loop(seconds: float, root: Path, pages: int, image_rate: float = 4.0, realtime: bool = False) -> dict:
    from magman.runtime import app
    from magman.runtime.supervisor import SafetyLimits

    platform = config.load("filip2015")
    limits = SafetyLimits(frame_timeout_periods=1e9, region_radius=None, divergence=1e9)
    from magman.io import RunLog

    with RunLog.create(root, name=f"bench-dashboard-{pages}", platform=platform) as log:
        built = app.build("regulate", coils="sim", camera="sim", platform=platform, seed=0, log=log,
                          limits=limits, install_signals=False, realtime_priority=realtime)
        clients = None
        server = None
        executor = built.loop
        servers: dict[str, float] = {}
        if pages:
            from magman.dashboard import DashboardServer, LoopLink, ServerOptions
            from magman.dashboard.live import RunHost, attach
            from magman.dashboard.server import free_port

            link = LoopLink(coils=built.loop.coil_count, balls=built.loop.ball_count)
            attached = attach(built.loop, link.ring, task="regulate")
            link.host = RunHost(attached, platform, "regulate")
            executor = attached.executor
            server = DashboardServer(ServerOptions(mode="run", platform=platform, port=free_port()), link).start()
            clients = subprocess.Popen([sys.executable, "-c", PAGES_SCRIPT, server.url, str(pages),
                                        str(seconds + 4), str(image_rate)], stdout=subprocess.PIPE, text=True)
            time.sleep(3.0)  # the pages connect (and warm up) before the clock starts
            processes = {"server": server.process.pid, "frames": _children(server.process.pid)[0]}
            servers = {name: -_cpu_seconds(pid) for name, pid in processes.items()}
        started = time.monotonic()
        result = executor.run(seconds)
        elapsed = time.monotonic() - started
        page_figures = []
        if clients is not None:
            for name, pid in processes.items():
                servers[name] = (servers[name] + _cpu_seconds(pid)) / elapsed
            out, _ = clients.communicate(timeout=60)
            page_figures = json.loads(out.strip().splitlines()[-1])
            server.stop()
    timing = result.timing
    return {"ticks": result.ticks, "lateness_p99": timing.lateness_p99, "lateness_median": timing.lateness_median,
            "work_median": timing.work_median, "work_p99": timing.work_p99, "missed": timing.missed,
            "cpu": timing.cpu_share, "pages": page_figures, "servers": servers,
            "realtime": bool(result.metrics.get("realtime_priority"))}


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(child) for child in (task / "children").read_text().split()]
    return found


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` so far."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _median_row(rows: list[dict]) -> dict:
    """Each figure's median over the repeats (pages and process shares: their medians too)."""
    import statistics

    row = {key: statistics.median(r[key] for r in rows) for key in ("lateness_p99", "lateness_median",
                                                                     "work_median", "work_p99", "missed", "cpu")}
    row["realtime"] = all(r["realtime"] for r in rows)
    row["servers"] = {name: statistics.median(r["servers"][name] for r in rows) for name in rows[0]["servers"]}
    row["pages"] = [{key: statistics.median(r["pages"][i][key] for r in rows) for key in rows[0]["pages"][i]}
                    for i in range(len(rows[0]["pages"]))]
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--pages", type=int, default=3)
    parser.add_argument("--images", type=float, default=3.0, help="camera images per second each page asks for")
    parser.add_argument("--repeat", type=int, default=1, help="alternate the two rows this many times; each "
                        "figure is the median over the repeats")
    parser.add_argument("--realtime", action="store_true", help="the loop thread under SCHED_FIFO in both rows "
                        "(as `magman run --realtime`; shields it from other load on a busy machine)")
    args = parser.parse_args()
    alones, watcheds = [], []
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        run_loop(2.0, root, 0)  # compile and load caches once, not in the measured runs
        for _ in range(max(1, args.repeat)):
            alones.append(run_loop(args.seconds, root, 0, realtime=args.realtime))
            watcheds.append(run_loop(args.seconds, root, args.pages, args.images, realtime=args.realtime))
    alone, watched = _median_row(alones), _median_row(watcheds)
    us = 1e6
    priority = "SCHED_FIFO" if alone["realtime"] and watched["realtime"] else "normal priority"
    repeats = f", median of {len(alones)} alternated runs" if len(alones) > 1 else ""
    print(f"regulate at 270 Hz on the wall clock, {args.seconds:g} s per row{repeats}, run log on, loop at {priority}")
    print(f"{'':28}{'alone (peer)':>14}{f'{args.pages} pages':>12}{'ratio':>8}")
    for key, label in (("lateness_median", "lateness median (us)"), ("lateness_p99", "lateness p99 (us)"),
                       ("work_median", "control step median (us)"), ("work_p99", "control step p99 (us)")):
        a, b = alone[key] * us, watched[key] * us
        print(f"{label:28}{a:14.1f}{b:12.1f}{b / a:8.3f}")
    print(f"{'missed slots':28}{alone['missed']:14g}{watched['missed']:12g}")
    print(f"{'loop process CPU share':28}{alone['cpu']:14.1%}{watched['cpu']:12.1%}")
    print(f"{'server process CPU share':28}{'':14}{watched['servers']['server']:12.1%}")
    print(f"{'frame process CPU share':28}{'':14}{watched['servers']['frames']:12.1%}")
    for i, page in enumerate(watched["pages"]):
        print(f"page {i + 1}: {page['updates_per_s']:.1f} snapshots/s, {page['images_per_s']:.1f} camera images/s")
    if len(alones) > 1:
        for key, label in (("lateness_p99", "lateness p99"), ("work_p99", "control step p99")):
            ratios = " ".join(f"{w[key] / a[key]:.2f}" for a, w in zip(alones, watcheds))
            print(f"{label} ratio of each pair: {ratios}")


if __name__ == "__main__":
    main()
