"""Runtime benchmark: real-time loop lateness, serial round trip, run-log append cost.

1. The whole wall-clock loop of ``magman run`` (simulated coils and camera, task ``regulate``: estimator,
   controller, allocator, plant catch-up, camera block, run log) at 270 Hz and at 1 kHz, and the
   several-ball loop (``sync2``: two balls, association, barrier) at 210 Hz: lateness (median, p99,
   max), work per tick, missed slots, CPU share. Peer in the same run: the same loop
   with sleep-only waiting (no spin), ratio of p99 lateness; and with SCHED_FIFO + mlockall
   (``--realtime``) where the OS allows it.
2. Serial round trip of the real ``SerialCoilDriver`` against the emulator process on a pty (16 coils,
   40-byte command, 41-byte reply): median, p99. Peer: encoding + decoding the same frames in-process.
3. Fail-safe reaction: from the supervisor's decision to the all-off on the wire and to the board
   (emulator trace) switching off, over 10 trips caused by an error status.
4. Run-log append: binary channel (``Channel.append``) vs a line-buffered CSV writer (peer), us per row.
5. Allocation in the tick (``--coils sim --camera sim``, regulate, simulated clock): growth of the
   interpreter's allocated blocks over 1000 ticks after warm-up, and tracemalloc's transient peak per
   step of each control block. Peer: the same loop with an allocator that returns fresh arrays.
6. Run-log checksums (a CRC-32 and an index entry per written block): the cost per control period of
   logging a tick's rows (the channels of a one-ball serial run, flushed every tick as the wall-clock
   loop does) with checksums on vs off (peer), and the 270 Hz loop's lateness with them on vs off,
   alternating in the same run (target: no change beyond noise).

Usage: python benchmarks/bench_runtime.py [--seconds S] [--only checksums]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from magman import config  # noqa: E402
from magman.io import RunLog  # noqa: E402


def loop_lateness(rate: float, seconds: float, spin: float | None, root: Path, realtime: bool = False,
                  task: str = "regulate", checksums: bool = True) -> dict:
    from magman.loop.scenarios import get_scenario
    from magman.runtime import app

    scenario = get_scenario(task)
    platform = config.load(scenario.preset)
    if scenario.ball_count > 1:
        platform = scenario.prepare(platform)
    elif rate != platform.rates.control:
        platform = config.replace(platform, camera={"rate": 50.0}, rates={"control": rate, "plant": 2 * rate})
    from magman.runtime.supervisor import SafetyLimits

    # The benchmark measures timing: neither a stall nor a ball the stalls let escape may end the run early.
    limits = SafetyLimits(frame_timeout_periods=1e9, region_radius=None, divergence=1e9)
    with RunLog.create(root, name=f"bench-{rate:.0f}", platform=platform, checksums=checksums) as log:
        built = app.build(task, coils="sim", camera="sim", platform=platform, seed=0, log=log, limits=limits,
                          spin=spin, install_signals=False, realtime_priority=realtime)
        result = built.loop.run(seconds)
        raised = built.loop.loop.priority_raised
    summary = result.timing
    return {
        "ticks": summary.ticks,
        "median_us": summary.lateness_median * 1e6,
        "p99_us": summary.lateness_p99 * 1e6,
        "max_us": summary.lateness_max * 1e6,
        "work_median_us": summary.work_median * 1e6,
        "work_p99_us": summary.work_p99 * 1e6,
        "missed": summary.missed,
        "overruns": summary.overruns,
        "cpu": summary.cpu_share,
        "fifo": raised,
        "cause": result.cause,
    }


def serial_round_trip(count: int) -> dict:
    from magman.runtime import MagmanProtocol, SerialCoilDriver
    from magman.runtime.emulator import EmulatedDevice

    trips = np.zeros(count)
    failures = 0
    with tempfile.TemporaryDirectory() as folder, EmulatedDevice(16, trace=Path(folder) / "t.jsonl") as device:
        driver = SerialCoilDriver(device.port, 16, reply_timeout=0.1).open()
        rng = np.random.default_rng(0)
        for _ in range(50):
            driver.send(rng.random(16))
        for i in range(count):
            reply = driver.send(rng.random(16))
            trips[i] = reply.round_trip
            failures += not reply.ok
        driver.close()
    protocol = MagmanProtocol()
    codec = np.zeros(count)
    u = np.random.default_rng(1).random(16)
    for i in range(count):
        start = time.perf_counter()
        command = protocol.encode_command(i, u)
        body = protocol.command_receiver().feed(command)[0]
        decoded = protocol.decode_command(body)
        reply = protocol.encode_reply(i, 0, decoded.setpoints * 0.42)
        protocol.decode_reply(protocol.reply_receiver().feed(reply)[0])
        codec[i] = time.perf_counter() - start
    trips = trips[np.isfinite(trips)]
    return {"median_us": np.median(trips) * 1e6, "p99_us": np.percentile(trips, 99) * 1e6,
            "max_us": trips.max() * 1e6, "failures": failures, "codec_median_us": np.median(codec) * 1e6}


def fail_safe_reaction(trips: int, root: Path) -> dict:
    """Supervisor decision -> all-off written -> board switched off (emulator trace), over several trips."""
    import math

    from magman.loop.blocks import Estimate, FunctionBlock, Measurement
    from magman.runtime import SerialCoilDriver
    from magman.runtime.emulator import EmulatedDevice
    from magman.runtime.session import WallClockExecutor
    from magman.runtime.supervisor import SafetyLimits

    platform = config.load("filip2015")
    period = 1 / 270
    written, switched = [], []
    for trip in range(trips):
        with EmulatedDevice(16, trace=root / f"trip{trip}.jsonl", error_after=30) as device:
            def camera(t, inputs):
                return {"measurement": Measurement(round(t / period), t - 0.02, t, np.array([[0.01, 0.0]]))}

            def controller(t, inputs):
                return {"estimate": Estimate(t, np.array([0.01, 0.0]), np.zeros(2)), "excitation": np.full(16, 0.3)}

            no_frame = Measurement(-1, math.nan, math.nan, np.full((1, 2), np.nan))
            loop = WallClockExecutor(
                platform, SerialCoilDriver(device.port, 16, reply_timeout=0.1),
                [FunctionBlock("camera", period, camera, outputs=("measurement",), initial={"measurement": no_frame}),
                 FunctionBlock("controller", period, controller, inputs=("measurement",),
                               outputs=("estimate", "excitation"))],
                limits=SafetyLimits(frame_timeout_periods=1e9, link_failures=10**6), install_signals=False)
            loop.run(1.0)
            supervisor = loop.supervisor
            off = next(e for e in device.trace() if e["kind"] == "coils-off" and e["reason"] == "all-off")
            written.append(supervisor.off_written - supervisor.trip_wall)
            switched.append(off["time"] - supervisor.trip_wall)
    return {"written_median_us": np.median(written) * 1e6, "written_max_us": np.max(written) * 1e6,
            "switched_median_us": np.median(switched) * 1e6, "switched_max_us": np.max(switched) * 1e6}


def log_append(rows: int, root: Path) -> dict:
    row = np.random.default_rng(2).random(17)
    with RunLog.create(root, name="bench-append") as log:
        channel = log.channel("coils", [f"c{k}" for k in range(17)])
        start = time.perf_counter()
        for _ in range(rows):
            channel.append(row)
        binary = (time.perf_counter() - start) / rows
    path = root / "peer.csv"
    with open(path, "w", buffering=1) as handle:
        start = time.perf_counter()
        for _ in range(rows):
            handle.write(",".join(repr(float(v)) for v in row) + "\n")
        csv = (time.perf_counter() - start) / rows
    return {"binary_us": binary * 1e6, "csv_us": csv * 1e6}


TICK_CHANNELS = {"control": 11, "coils": 17, "driver": 20, "timing": 3}
"""Columns of the channels a one-ball run writes every tick (camera and plant rows come less often)."""


def log_tick_cost(ticks: int, root: Path, checksums: bool) -> float:
    """Seconds per tick to append one row to each per-tick channel and flush (as the executor does)."""
    rows = {name: np.random.default_rng(3).random(width) for name, width in TICK_CHANNELS.items()}
    with RunLog.create(root, name="bench-checksums", background_flush=False, checksums=checksums) as log:
        channels = {name: log.channel(name, [f"c{k}" for k in range(width)]) for name, width in TICK_CHANNELS.items()}
        camera = log.channel("camera", [f"c{k}" for k in range(5)])
        start = time.perf_counter()
        for k in range(ticks):
            for name, channel in channels.items():
                channel.append(rows[name])
            if k % 6 == 0:
                camera.append(rows["timing"][:1].repeat(5))
            log.flush()
        return (time.perf_counter() - start) / ticks


def checksum_figures(seconds: float, root: Path) -> None:
    costs = {True: [], False: []}
    for _ in range(5):  # alternating, so drifts of a shared machine hit both alike
        for checksums in (True, False):
            costs[checksums].append(log_tick_cost(20_000, root, checksums))
    on, off = np.median(costs[True]) * 1e6, np.median(costs[False]) * 1e6
    print(f"\nrun-log checksums, logging one tick (4 channels every tick, camera every 6th, flushed): on {on:.2f} us, "
          f"off (peer) {off:.2f} us; checksums cost {on - off:.2f} us per control period = "
          f"{(on - off) / 3704 * 100:.3f} % of the 270 Hz period (on / off = {on / off:.2f})")
    print(f"{'checksums':>10} {'ticks':>6} {'median us':>10} {'p99 us':>9} {'max us':>9} {'work med':>9} {'missed':>7}")
    rows = {True: [], False: []}
    loop_lateness(270.0, seconds, None, root)  # first-run effects (caches, page faults) in neither column
    for pair in range(3):
        for checksums in ((True, False) if pair % 2 == 0 else (False, True)):
            r = loop_lateness(270.0, seconds, None, root, checksums=checksums)
            rows[checksums].append(r)
            print(f"{'on' if checksums else 'off':>10} {r['ticks']:6d} {r['median_us']:10.1f} {r['p99_us']:9.0f} "
                  f"{r['max_us']:9.0f} {r['work_median_us']:9.0f} {r['missed']:7d}", flush=True)
    for key, label in (("median_us", "median"), ("p99_us", "p99"), ("work_median_us", "work median")):
        on_value = np.median([r[key] for r in rows[True]])
        off_value = np.median([r[key] for r in rows[False]])
        spread = max(r[key] for r in rows[False]) - min(r[key] for r in rows[False])
        print(f"270 Hz lateness {label}: on {on_value:.1f} us, off {off_value:.1f} us "
              f"(off's own spread over its runs {spread:.1f} us)")


def tick_allocation(root: Path, reuse: bool = True) -> dict:
    """Allocated-block growth over 1000 ticks and per-block median transient peaks (bytes) of the tick."""
    from magman.actuation import Allocator
    from magman.runtime import app
    from magman.runtime.session import measure_tick_allocation

    platform = config.load("filip2015")
    with RunLog.create(root, name="bench-allocation", platform=platform) as log:
        built = app.build("regulate", coils="sim", camera="sim", platform=platform, log=log, install_signals=False)
        if not reuse:
            built.loop.control[2].allocator = Allocator(platform, 1)
        found = measure_tick_allocation(built.loop, warm_up=1500, measured=1000, traced=200)
    return {"growth": found.growth, **{name: float(np.median(v)) for name, v in found.peaks.items()}}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--only", choices=["checksums"], help="run one section only")
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"cpus: {os.cpu_count()}, load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        if args.only == "checksums":
            checksum_figures(args.seconds, root)
            load = os.getloadavg()
            print(f"\nload average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
            return 0
        print(f"\nwall-clock loop, simulated coils + camera, task regulate, {args.seconds:.0f} s per row")
        header = (f"{'rate':>6} {'waiting':>12} {'ticks':>6} {'median us':>10} {'p99 us':>9} {'max us':>9} "
                  f"{'work med':>9} {'work p99':>9} {'missed':>7} {'overrun':>7} {'CPU':>5}")
        print(header)
        figures = {}
        for rate in (270.0, 1000.0):
            for label, spin, realtime in (("sleep+spin", None, False), ("sleep only", 0.0, False),
                                          ("spin+FIFO", None, True)):
                r = loop_lateness(rate, args.seconds, spin, root, realtime)
                if realtime and not r["fifo"]:
                    label = "FIFO denied"
                figures[(rate, label)] = r
                print(f"{rate:6.0f} {label:>12} {r['ticks']:6d} {r['median_us']:10.1f} {r['p99_us']:9.0f} "
                      f"{r['max_us']:9.0f} {r['work_median_us']:9.0f} {r['work_p99_us']:9.0f} {r['missed']:7d} "
                      f"{r['overruns']:7d} {100 * r['cpu']:4.0f}%" + (f"  stopped: {r['cause']}" if r["cause"] else ""),
                      flush=True)
        for label, spin in (("sleep+spin", None), ("sleep only", 0.0)):
            r = loop_lateness(210.0, args.seconds, spin, root, task="sync2")
            figures[("sync2", label)] = r
            print(f"{'sync2':>6} {label:>12} {r['ticks']:6d} {r['median_us']:10.1f} {r['p99_us']:9.0f} "
                  f"{r['max_us']:9.0f} {r['work_median_us']:9.0f} {r['work_p99_us']:9.0f} {r['missed']:7d} "
                  f"{r['overruns']:7d} {100 * r['cpu']:4.0f}%  (two balls, 210 Hz)"
                  + (f"  stopped: {r['cause']}" if r["cause"] else ""), flush=True)
        for rate in (270.0, 1000.0, "sync2"):
            ours, peer = figures[(rate, "sleep+spin")], figures[(rate, "sleep only")]
            median_ratio = peer["median_us"] / max(ours["median_us"], 1e-3)
            p99_ratio = peer["p99_us"] / ours["p99_us"] if ours["p99_us"] > 0 else float("nan")
            name = "sync2 at 210 Hz" if rate == "sync2" else f"{rate:.0f} Hz"
            print(f"{name}: lateness sleep-only / sleep+spin: median {median_ratio:.1f}x, p99 {p99_ratio:.2f}x")

        s = serial_round_trip(2000)
        print(f"\nserial round trip (SerialCoilDriver <-> emulator process on a pty, 16 coils, 2000 commands): "
              f"median {s['median_us']:.0f} us, p99 {s['p99_us']:.0f} us, max {s['max_us']:.0f} us, "
              f"failures {s['failures']}")
        print(f"peer: encode+decode of both frames in-process {s['codec_median_us']:.0f} us; "
              f"round trip / codec = {s['median_us'] / s['codec_median_us']:.1f}")

        f = fail_safe_reaction(10, root)
        print(f"\nfail-safe reaction (board error status -> supervisor -> all-off, 10 trips, 270 Hz): all-off written "
              f"median {f['written_median_us']:.0f} us (max {f['written_max_us']:.0f}), board switched off median "
              f"{f['switched_median_us']:.0f} us (max {f['switched_max_us']:.0f}) after the decision; period 3704 us")

        a = log_append(100_000, root)
        print(f"\nrun-log append of a 17-value row: binary channel {a['binary_us']:.2f} us/row, "
              f"peer line-buffered CSV {a['csv_us']:.2f} us/row, CSV / binary = {a['csv_us'] / a['binary_us']:.1f}")
        ours, peer = tick_allocation(root), tick_allocation(root, reuse=False)
        print("\nallocation in the tick (sim coils + camera, regulate, after 1500 ticks of warm-up): allocated-block "
              f"growth over 1000 ticks {ours['growth']:+d} (peer: fresh allocation results {peer['growth']:+d}); "
              "transient peak per step, bytes (median): "
              + ", ".join(f"{name} {ours[name]:.0f}" for name in ("estimator", "controller", "allocator"))
              + f" (peer allocator {peer['allocator']:.0f}; one (16,) float array alone is 256)")
        checksum_figures(args.seconds, root)
    load = os.getloadavg()
    print(f"\nload average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
