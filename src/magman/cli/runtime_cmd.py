"""`magman run` (a task on the wall clock), `magman replay RUN`, `magman runs list|show|export`."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError

from .groups import app, runs_app
from .output import console, print_json, print_metrics, print_rows, print_table, titled_table
from .validation import checked

ROOT_HELP = "Folder of run folders (default $MAGMAN_RUNS or ./runs)."


#: Timing metrics of a wall-clock run shown to people (metrics.json holds them all, SI).
TIMING_SHOWN = ("timing_ticks", "timing_lateness_median", "timing_lateness_p99", "timing_lateness_max",
                "timing_work_median", "timing_work_p99", "timing_missed", "timing_overruns", "timing_cpu_share")


def _timing_rows(metrics: dict[str, Any]) -> list[tuple[str, Any, str]]:
    from magman.quantities import metric

    rows = [(name.removeprefix("timing_").replace("_", " "), metric(name).text(metrics.get(name)),
             metric(name).display) for name in TIMING_SHOWN]
    rows.append(("fail-safe", metrics.get("fail_safe") or "none", "text"))
    if metrics.get("fail_safe_message"):
        rows.append(("fail-safe message", metrics["fail_safe_message"], "text"))
    if "link_crc" in metrics:  # a serial board: the link's health
        rows.append(("link failures", f"{metrics.get('link_failures', 0)} of {metrics.get('link_commands', 0)}",
                     f"CRC errors {metrics['link_crc']}, late replies {metrics.get('link_late', 0)}"))
    return rows


@app.command("run")
def run_command(
    task: str = typer.Option("oscillate-natural", "--task", help="Scenario task: regulate, oscillate-reference, "
                             "oscillate-natural, track-circle, track-eight, apex, identify, sync2, sync3, swap."),
    coils: str = typer.Option("sim", "--coils", help="sim, or serial:PORT (e.g. serial:/dev/ttyACM0)."),
    camera: str = typer.Option("sim", "--camera", help="sim, a device (0, /dev/video0) or a video file."),
    thresholds: str = typer.Option("default", "--thresholds", help="Ball colour thresholds of a real camera: "
                                   "default, permissive, strict, or a colors.toml (the dashboard's calibration "
                                   "wizard writes one)."),
    duration: float | None = typer.Option(None, "--duration", callback=checked("wall-duration"),
                                          help="Wall-clock seconds (default: the task's)."),
    out: Path | None = typer.Option(None, "--out", help=ROOT_HELP),
    preset: str | None = typer.Option(None, "--preset", help="Preset name or platform TOML file (default: the "
                                      "task's, filip2015 or filip2015-small-ball for several balls)."),
    seed: int = typer.Option(0, "--seed", callback=checked("seed"),
                             help="Seed of the task's start and the simulated camera."),
    estimator: str | None = typer.Option(None, "--estimator", help="adaptive (latency bank), delay (compensated), "
                                         "observer, reset; default as magman simulate."),
    plant: list[str] = typer.Option([], "--plant", help="Simulated-plant change key=value (as magman simulate)."),
    region: float | None = typer.Option(None, "--region", callback=checked("region"),
                                        help="Allowed radius of the ball centre (m)."),
    frame_timeout: float = typer.Option(3.0, "--frame-timeout", callback=checked("frame-timeout"),
                                        help="Camera frame periods without a frame "
                                        "before the coils go off."),
    rate: float | None = typer.Option(None, "--rate", callback=checked("rate"),
                                      help="Control rate (Hz; default the platform's, at most "
                                      "coils.max_rate for a serial board; a multiple of the camera rate)."),
    spin: float | None = typer.Option(None, "--spin", callback=checked("spin-wait"),
                                      help="Busy-wait before each deadline (s, default 0.0005)."),
    reply_timeout: float = typer.Option(0.0025, "--reply-timeout", callback=checked("reply-timeout"),
                                        help="Serial reply timeout (s)."),
    link_failure_limit: float = typer.Option(0.05, "--link-failure-limit", callback=checked("failure-rate"),
                                             help="Largest share of serial commands without a valid, timely reply "
                                                  "(over the last 100) before the coils go off."),
    realtime: bool = typer.Option(False, "--realtime", help="Ask for SCHED_FIFO priority and locked memory "
                                  "(needs privileges; reported in the metrics)."),
    json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
    dashboard: bool = typer.Option(False, "--dashboard", help="Serve the live page while the run goes "
                                   "(magman dashboard's page: watch, steer, all coils off)."),
    dashboard_host: str = typer.Option("127.0.0.1", "--dashboard-host", help="Address of the page's server."),
    dashboard_port: int = typer.Option(8050, "--dashboard-port", callback=checked("port"),
                                        help="TCP port of the page's server."),
) -> None:
    """Run a task on the wall clock: supervised (coils off on any fault), logged to a run folder."""
    from magman.io import default_root
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.scenarios import ESTIMATORS, get_scenario
    from magman.runtime.driver import parse_coils_spec
    from magman.runtime.supervisor import SafetyLimits

    scenario = get_scenario(task)
    parse_coils_spec(coils)
    estimator = estimator or scenario.stack.estimator
    if estimator not in ESTIMATORS:
        raise MagmanError(f"--estimator = {estimator!r}: allowed {', '.join(ESTIMATORS)}")
    duration = scenario.duration if duration is None else duration
    if not duration > 0:
        raise MagmanError(f"--duration = {duration}: must be > 0 s")
    if region is not None and not region > 0:
        raise MagmanError(f"--region = {region}: must be > 0 m")
    if not frame_timeout > 0:
        raise MagmanError(f"--frame-timeout = {frame_timeout}: must be > 0 frame periods")
    if not reply_timeout > 0:
        raise MagmanError(f"--reply-timeout = {reply_timeout}: must be > 0 s")
    preset = preset or scenario.preset
    platform = scenario.prepare(config.load(preset))
    if rate is not None:
        platform = with_control_rate(platform, rate, serial=parse_coils_spec(coils)[0] == "serial")
    if parse_coils_spec(coils)[0] == "serial":  # refused before any port is opened or run folder made
        from magman.runtime.protocol import MagmanProtocol

        config.check_serial_coil_count(platform, MagmanProtocol.MAX_COILS)
    if camera != "sim":
        from magman.vision.colors import color_table

        color_table(thresholds)  # an unknown preset or a bad colors.toml: refused before the run
    if camera != "sim" and Path(camera).exists():  # a folder or video without frames: refused before the run
        from magman.runtime.capture import open_frame_source

        open_frame_source(camera, platform).close()
    mismatch = parse_plant_options(plant, scenario.mismatch)
    # bounded by the control and camera periods and the bowl (a serial board); refused with the option named
    limits = SafetyLimits.checked(platform, region=region, frame_timeout=frame_timeout, reply_timeout=reply_timeout,
                                  link_failure_rate=link_failure_limit, real_camera=camera != "sim",
                                  hardware=parse_coils_spec(coils)[0] == "serial")
    meta = {"scenario": task, "seed": seed, "estimator": estimator, "mode": "wall-clock", "coils": coils,
            "camera": camera, "plant_mismatch": mismatch.as_dict(), "duration_requested": duration,
            "preset": preset, "ball_count": scenario.ball_count,
            "known_start": scenario.ball_count > 1 and camera == "sim"}
    from .validation import check_simulation_size, loop_log_bytes

    size = loop_log_bytes(platform, scenario.ball_count, duration)
    check_simulation_size(f"run {task} for {duration:g} s", memory=size, disk=size,
                          folder=out if out is not None else default_root())
    interruption = _Interruption()  # until the supervisor takes the signals over, and after it
    previous = {number: signal.signal(number, interruption) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        result, metrics, folder, task_spec = _run_logged(out, task, platform, meta, limits, coils=coils, camera=camera,
                                              thresholds=thresholds,
                                              seed=seed, estimator=estimator, mismatch=mismatch, spin=spin,
                                              reply_timeout=reply_timeout, realtime=realtime, duration=duration,
                                              dashboard=(dashboard_host, dashboard_port) if dashboard else None,
                                              interruption=interruption)
    except KeyboardInterrupt:
        console.print("interrupted (the run folder records it)")
        return
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    metrics["run_folder"] = str(folder)
    if json_output:
        print_json(metrics)
    else:
        print_table(f"magman run {task} (coils {coils}, camera {camera})", _timing_rows(metrics))
        from .loop_cmd import metrics_rows

        task_rows = metrics_rows(metrics)
        if task_rows:
            print_table("task metrics (simulated plant)", task_rows)
        console.print(f"run folder: {folder}")
        if result.cause == "camera-timeout" and result.timing.missed:
            console.print(f"note: the loop itself missed {result.timing.missed} slots (a busy machine?); "
                          "--frame-timeout PERIODS tolerates longer gaps in a simulation")
    if result.cause not in (None, "signal"):
        raise SystemExit(1)  # (typer.Exit's status is lost by main() in non-standalone mode)
    if result.cause is None and "escaped" in metrics:
        # The task metrics of a wall-clock run say why they are NaN; the exit status stays the
        # supervisor's (a run on the real coils is judged by its faults, not by the simulated task).
        import sys

        from .loop_cmd import unscored_reasons

        for reason in unscored_reasons(metrics, settle_time=task_spec.settle_time):
            print(f"note: {reason}", file=sys.stderr)


class _Interruption:
    """SIGINT/SIGTERM handler of ``magman run`` outside the supervised loop (the supervisor has its own).

    A signal is held and acted on at the next safe point (:meth:`check`: after the run folder is made,
    after the loop is built, after it ran), so it never cuts the making of the run folder (which would
    then say "running") or a compilation (an interpreter stopped in the middle of one may crash on exit).
    A second Ctrl-C interrupts at once.
    """

    def __init__(self) -> None:
        self.pending: int | None = None

    def __call__(self, number: int, frame: Any) -> None:
        if self.pending is not None and number == signal.SIGINT:
            raise KeyboardInterrupt("SIGINT")
        self.pending = number

    def check(self) -> None:
        if self.pending is not None:
            raise KeyboardInterrupt(signal.Signals(self.pending).name)


def _run_logged(out: Path | None, task: str, platform: Any, meta: dict[str, Any], limits: Any, *, duration: float,
                interruption: _Interruption, **options: Any) -> tuple[Any, dict[str, Any], Path, Any]:
    """The supervised run in its run folder: (session result, metrics, folder, the task).

    A stop by a signal, before the loop (set-up, warm-up) or in it, closes the log as interrupted
    with its stop event.
    """
    from magman.io import RunLog
    from magman.runtime import app as runtime_app

    realtime = options.pop("realtime")
    dashboard = options.pop("dashboard")
    with RunLog.create(out, name=f"run-{task}", platform=platform, meta=meta) as log:
        interruption.check()  # a signal held while the folder was made interrupts here, inside the log
        built = runtime_app.build(task, platform=platform, log=log, limits=limits, realtime_priority=realtime,
                                  **options)
        interruption.check()
        if dashboard is not None:
            result = _run_with_dashboard(built, task, duration, *dashboard)
        else:
            from .live import LiveStatus

            with LiveStatus(built.loop, duration):
                result = built.loop.run(duration)
        log.flush()
        metrics = dict(result.metrics)
        metrics.update(runtime_app.task_metrics(built, log.folder, result))
        log.write_metrics(metrics)
        if built.simulator is not None and "escaped" in metrics:
            _save_summary(log, built, task)
        if result.cause == "signal":
            log.close("interrupted", result.message)
            interruption.pending = None  # the supervisor acted on it (it adopts a signal held back for it)
        interruption.check()
        return result, metrics, log.folder, built.task


def _run_with_dashboard(built: Any, task: str, duration: float, host: str, port: int) -> Any:
    """The run with the dashboard's blocks attached and its page served (in a process of its own) until it ends."""
    from magman.dashboard import LoopLink, ServerOptions
    from magman.dashboard.frames import FrameKeeper
    from magman.dashboard.live import RunHost, attach

    from .dashboard_cmd import announce, start_server

    captures = [block.capture for block in built.loop.blocks if getattr(block, "capture", None) is not None]
    link = LoopLink(coils=built.loop.coil_count, balls=built.loop.ball_count,
                    frames=tuple(built.platform.camera.resolution) if captures else None)
    try:
        for capture in captures:  # a real camera: the page shows its frames
            capture.locate = FrameKeeper(capture.locate, link.frames)
        attached = attach(built.loop, link.ring, task=task, ball_count=built.task.ball_count)
        built.loop = attached.executor
        link.host = RunHost(attached, built.platform, task)
        server = start_server(ServerOptions(mode="run", platform=built.platform, host=host, port=port), link)
    except BaseException:
        link.free()
        raise
    announce(server, "this run")
    try:
        return attached.executor.run(duration)
    finally:
        server.stop()


def with_control_rate(platform: Any, rate: float, *, serial: bool) -> Any:
    """The platform with another control rate (the plant rate moved to the nearest multiple of it)."""
    if not rate > 0:
        raise MagmanError(f"--rate = {rate}: must be > 0 Hz")
    if serial and rate > platform.coils.max_rate:
        raise MagmanError(f"--rate = {rate}: the coil modules accept at most coils.max_rate = "
                          f"{platform.coils.max_rate:g} Hz")
    plant = rate * max(1, round(platform.rates.plant / rate))
    return config.replace(platform, rates={"control": float(rate), "plant": float(plant)})


def _save_summary(log: Any, built: Any, task: str) -> None:
    from magman.io import open_run
    from magman.loop.recorder import LoopRecord
    from magman.loop.scenarios import reference_positions
    from magman.viz.loop_figures import plot_run_summary

    run = open_run(log.folder)
    record = LoopRecord(channels=run.channels, escaped=bool(run.metrics.get("escaped", False)),
                        ball_count=built.task.ball_count, events=list(built.simulator.events))
    if built.task.ball_count > 1:
        from magman.loop.multiball_metrics import run_view
        from magman.viz.multiball_figures import run_figure

        record.summaries = {"plant": {"contacts": int(built.simulator.contacts),
                                      "min_distance": float(built.simulator.min_distance)}}
        view = run_view(task, int(run.meta.get("seed", 0)), built.platform, built.task, record)
        view.metrics = {**run.metrics, **view.metrics}
        log.save_figure(run_figure(view), "summary")
        return
    t = run.channels["plant"]["t"]
    figure = plot_run_summary(record, built.platform, title=f"magman run {task} (wall clock)",
                              reference=reference_positions(built.task, t), metrics=run.metrics)
    log.save_figure(figure, "summary")


@app.command("replay")
def replay_command(
    run: str = typer.Argument(..., help="Run folder, its name under --root, a unique part of it, or 'latest'."),
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
    estimator: str | None = typer.Option(None, "--estimator", help="Estimator to replay (default: the run's)."),
    scenario: str | None = typer.Option(None, "--scenario", help="Task whose controller to replay (default: the "
                                        "run's)."),
    out: Path | None = typer.Option(None, "--out", help="Where to write the replay's run folder (default --root)."),
    json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
    dashboard: bool = typer.Option(False, "--dashboard", help="Then serve the replay on the page (time slider, "
                                   "play/pause, speed) until Ctrl-C."),
    dashboard_host: str = typer.Option("127.0.0.1", "--dashboard-host", help="Address of the page's server."),
    dashboard_port: int = typer.Option(8050, "--dashboard-port", callback=checked("port"),
                                        help="TCP port of the page's server."),
) -> None:
    """Re-run estimator and controller on a run's logged measurements; writes a replay run folder."""
    from magman.io import RunLog, open_run, resolve_run
    from magman.runtime.replay import replay

    source = open_run(resolve_run(run, root, skip_replays=True))
    result = replay(source, estimator=estimator, scenario=scenario)

    meta = {"replay_of": str(source.folder), "scenario": result.metrics["scenario"], "seed": source.meta.get("seed"),
            "estimator": result.metrics["estimator"], "ball_count": result.metrics["ball_count"]}
    target = out if out is not None else (root if root is not None else source.folder.parent)
    with RunLog.create(target, name=f"replay-{source.name}"[:80], platform=source.platform, meta=meta) as log:
        for name in ("camera", "plant"):
            if name in source.channels:
                columns = source.channels[name]
                log.channel(name, list(columns)).extend(np.column_stack([columns[c] for c in columns]))
        for name in ("control", "coils"):
            columns = result.channels[name]
            log.channel(name, list(columns)).extend(np.column_stack([columns[c] for c in columns]))
        log.write_metrics(result.metrics)
        folder = log.folder
    metrics = {**result.metrics, "run_folder": str(folder)}
    if json_output:
        print_json(metrics)
    else:
        shown = {k: v for k, v in metrics.items() if k not in ("replay_of", "run_folder")}
        print_metrics(f"replay of {source.folder.name}", shown, every=True)
        console.print(f"run folder: {folder}")
    if dashboard:
        from magman.dashboard import ServerOptions

        from .dashboard_cmd import serve_until_interrupted, start_server

        options = ServerOptions(mode="replay", host=dashboard_host, port=dashboard_port, replay=folder)
        serve_until_interrupted(start_server(options), f"replay of {source.folder.name}")


@runs_app.command("list")
def runs_list(
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
    json_output: bool = typer.Option(False, "--json", help="Print the list as JSON."),
) -> None:
    """Run folders, oldest first: name, start, status (running, finished, failed, interrupted, killed)."""
    from magman.io import default_root, list_runs

    runs = list_runs(root)
    if json_output:
        print_json([{"folder": str(r.folder), "name": r.name, "start_time": r.start_time, "status": r.status,
                     "wall_duration": r.wall_duration, "task": r.task} for r in runs])
        return
    # The folder name is what one types next (runs show NAME): it wraps, it is never cut; the task is
    # part of the name, the JSON form has it as a field.
    table = titled_table(f"runs in {root or default_root()}")
    table.add_column("folder", overflow="fold", ratio=1)
    table.add_column("start (UTC)", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("wall s", justify="right", no_wrap=True)
    for r in runs:
        duration = "" if r.wall_duration is None else f"{r.wall_duration:.1f}"
        table.add_row(r.folder.name, r.start_time[:19].replace("T", " "), r.status, duration)
    console.print(table)


@runs_app.command("show")
def runs_show(
    run: str = typer.Argument(..., help="Run folder, its name under --root, a unique part of it, or 'latest'."),
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
    plot: bool = typer.Option(False, "--plot", help="Also draw every channel against time: channels.png in the run "
                              "folder (or --plot-to)."),
    plot_to: Path | None = typer.Option(None, "--plot-to", help="Where --plot writes its PNG (implies --plot)."),
    json_output: bool = typer.Option(False, "--json", help="Print meta, channels and metrics (SI) as JSON."),
) -> None:
    """A run's metrics (display units), channels (rows, rate), events and figures; --plot draws every channel."""
    from magman.io import open_run, resolve_run

    loaded = open_run(resolve_run(run, root), damaged="flag")  # shows what is damaged instead of refusing
    channels = {}
    for name, columns in loaded.channels.items():
        time_column = next((c for c in ("t", "arrival") if c in columns), None)
        rows = len(next(iter(columns.values()))) if columns else 0
        rate = None
        if time_column and rows > 1:
            span = float(columns[time_column][-1] - columns[time_column][0])
            rate = (rows - 1) / span if span > 0 else None
        channels[name] = {"rows": rows, "rate_hz": rate, "columns": list(columns)}
    figures = [str(p) for p in loaded.figures]
    if plot or plot_to is not None:
        from magman.io.plots import plot_channels

        target = plot_to if plot_to is not None else loaded.folder / "channels.png"
        target.parent.mkdir(parents=True, exist_ok=True)
        plot_channels(loaded).savefig(target, dpi=110)
        if str(target) not in figures:
            figures.append(str(target))
    if json_output:
        print_json({"folder": str(loaded.folder), "meta": loaded.meta, "status": loaded.status, "channels": channels,
                    "metrics": loaded.metrics, "events": loaded.events, "figures": figures,
                    "damage": [dict(vars(d)) for d in loaded.damage]})
        return
    meta = loaded.meta
    print_table(f"run {loaded.folder.name}", [
        ("folder", str(loaded.folder), "path"), ("status", loaded.status, "text"),
        ("start", meta.get("start_time", ""), "UTC"),
        ("command", meta.get("command", ""), "text"), ("magman", meta.get("magman_version", ""), "version"),
        ("git commit", (meta.get("git_commit") or "")[:12], "text"), ("platform", meta.get("platform", ""), "text"),
    ])
    if loaded.metrics:
        print_metrics("metrics (metrics.json holds them in SI)", loaded.metrics, every=True)
    print_rows("channels", ["channel", "rows", "rate (Hz)"],
               [[name, str(c["rows"]), "" if c["rate_hz"] is None else f"{c['rate_hz']:.1f}"]
                for name, c in channels.items()])
    notable = [e for e in loaded.events if e.get("kind") not in ("start", "stop")][:20]
    if notable:
        print_rows("events", ["t (s)", "kind", "message"],
                   [[f"{e.get('t', float('nan')):.3f}", str(e.get("kind")), str(e.get("message", ""))]
                    for e in notable])
    if loaded.damage:
        print_rows("damage (rows not returned unless unverified)", ["channel", "range", "what"],
                   [[d.channel, f"{'lines' if d.channel == 'events' else 'rows'} {d.first}-{d.stop - 1}",
                     f"{d.time_range()}: {d.reason}"] for d in loaded.damage])
    for figure in figures:
        console.print(f"figure: {figure}")


@runs_app.command("export")
def runs_export(
    run: str = typer.Argument(..., help="Run folder, its name under --root, a unique part of it, or 'latest'."),
    format: str = typer.Option("csv", "--format", help="csv (a folder of CSV files) or mat (one MATLAB file)."),
    out: Path | None = typer.Option(None, "--out", help="Target folder (csv) or .mat file (default: in the run "
                                    "folder)."),
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
) -> None:
    """Export a run to CSV files or a MATLAB .mat file."""
    from magman.io import export_csv, export_mat, open_run, resolve_run

    loaded = open_run(resolve_run(run, root))
    if format == "csv":
        target = out or loaded.folder / "csv"
        paths = export_csv(loaded, target)
        console.print(f"wrote {len(paths)} files to {target}")
    elif format == "mat":
        target = out or loaded.folder / f"{loaded.folder.name}.mat"
        console.print(f"wrote {export_mat(loaded, target)}")
    else:
        raise MagmanError(f"--format = {format!r}: allowed csv, mat")
