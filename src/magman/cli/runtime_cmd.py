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
from .output import console, print_json, print_table
from .validation import checked

ROOT_HELP = "Folder of run folders (default $MAGMAN_RUNS or ./runs)."


def _timing_rows(metrics: dict[str, Any]) -> list[tuple[str, Any, str]]:
    us = 1e6
    rows = [("ticks", metrics.get("timing_ticks"), "")]
    for key in ("lateness_median", "lateness_p99", "lateness_max", "work_median", "work_p99"):
        value = metrics.get(f"timing_{key}")
        rows.append((key.replace("_", " "), None if value is None else value * us, "us"))
    rows += [
        ("missed slots", metrics.get("timing_missed"), ""),
        ("overruns", metrics.get("timing_overruns"), ""),
        ("CPU share", metrics.get("timing_cpu_share"), ""),
        ("fail-safe", metrics.get("fail_safe") or "none", metrics.get("fail_safe_message") or ""),
    ]
    if "link_crc" in metrics:  # a serial board: the link's health
        rows.append(("link failures", f"{metrics.get('link_failures', 0)} of {metrics.get('link_commands', 0)}",
                     f"CRC errors {metrics['link_crc']}, late replies {metrics.get('link_late', 0)}"))
    return rows


@app.command("run")
def run_command(
    task: str = typer.Option("oscillate-natural", "--task", help="Scenario task: regulate, oscillate-reference, "
                             "oscillate-natural, track-circle, track-eight, apex, sync2, sync3, swap."),
    coils: str = typer.Option("sim", "--coils", help="sim, or serial:PORT (e.g. serial:/dev/ttyACM0)."),
    camera: str = typer.Option("sim", "--camera", help="sim, a device (0, /dev/video0) or a video file."),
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
        result, metrics, folder = _run_logged(out, task, platform, meta, limits, coils=coils, camera=camera,
                                              seed=seed, estimator=estimator, mismatch=mismatch, spin=spin,
                                              reply_timeout=reply_timeout, realtime=realtime, duration=duration,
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
                interruption: _Interruption, **options: Any) -> tuple[Any, dict[str, Any], Path]:
    """The supervised run in its run folder: (session result, metrics, folder).

    A stop by a signal, before the loop (set-up, warm-up) or in it, closes the log as interrupted
    with its stop event.
    """
    from magman.io import RunLog
    from magman.runtime import app as runtime_app

    realtime = options.pop("realtime")
    with RunLog.create(out, name=f"run-{task}", platform=platform, meta=meta) as log:
        interruption.check()  # a signal held while the folder was made interrupts here, inside the log
        built = runtime_app.build(task, platform=platform, log=log, limits=limits, realtime_priority=realtime,
                                  **options)
        interruption.check()
        result = built.loop.run(duration)  # the supervisor takes the signals over while it runs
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
        return result, metrics, log.folder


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
        units = {"estimate_difference_rms": "m", "force_difference_rms": "N", "logged_position_error_rms": "m",
                 "replay_position_error_rms": "m", "logged_velocity_error_rms": "m/s",
                 "replay_velocity_error_rms": "m/s", "estimate_difference_max": "m"}
        print_table(f"replay of {source.folder.name}", [(k, v, units.get(k, ""))
                                                        for k, v in metrics.items() if k != "replay_of"])


@runs_app.command("list")
def runs_list(
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
    json_output: bool = typer.Option(False, "--json", help="Print the list as JSON."),
) -> None:
    """Run folders, oldest first: name, start, status (running, finished, failed, interrupted, killed)."""
    from rich.table import Table

    from magman.io import default_root, list_runs

    runs = list_runs(root)
    if json_output:
        print_json([{"folder": str(r.folder), "name": r.name, "start_time": r.start_time, "status": r.status,
                     "wall_duration": r.wall_duration, "task": r.task} for r in runs])
        return
    table = Table(title=f"runs in {root or default_root()}")
    for column in ("folder", "start (UTC)", "task", "status", "wall s"):
        table.add_column(column)
    for r in runs:
        duration = "" if r.wall_duration is None else f"{r.wall_duration:.1f}"
        table.add_row(r.folder.name, r.start_time[:19], r.task or "", r.status, duration)
    console.print(table)


@runs_app.command("show")
def runs_show(
    run: str = typer.Argument(..., help="Run folder, its name under --root, a unique part of it, or 'latest'."),
    root: Path | None = typer.Option(None, "--root", help=ROOT_HELP),
    plot: Path | None = typer.Option(None, "--plot", help="Also write a PNG with every channel against time."),
    json_output: bool = typer.Option(False, "--json", help="Print meta, channels and metrics as JSON."),
) -> None:
    """A run's metrics, channels (rows, rate), events and figures; --plot draws every channel."""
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
    if plot is not None:
        from magman.io.plots import plot_channels

        plot.parent.mkdir(parents=True, exist_ok=True)
        plot_channels(loaded).savefig(plot, dpi=110)
        figures.append(str(plot))
    if json_output:
        print_json({"folder": str(loaded.folder), "meta": loaded.meta, "status": loaded.status, "channels": channels,
                    "metrics": loaded.metrics, "events": loaded.events, "figures": figures,
                    "damage": [dict(vars(d)) for d in loaded.damage]})
        return
    meta = loaded.meta
    print_table(f"run {loaded.folder.name}", [
        ("status", loaded.status, ""), ("start", meta.get("start_time", ""), "UTC"),
        ("command", meta.get("command", ""), ""), ("magman", meta.get("magman_version", ""), ""),
        ("git commit", (meta.get("git_commit") or "")[:12], ""), ("platform", meta.get("platform", ""), ""),
    ])
    if loaded.metrics:
        print_table("metrics", [(k, v, "") for k, v in loaded.metrics.items() if not isinstance(v, (dict, list))])
    print_table("channels", [(name, f"{c['rows']} rows", "" if c["rate_hz"] is None else f"{c['rate_hz']:.1f} Hz")
                             for name, c in channels.items()])
    notable = [e for e in loaded.events if e.get("kind") not in ("start", "stop")][:20]
    if notable:
        print_table("events", [(f"{e.get('t', float('nan')):.3f} s", e.get("kind"), e.get("message", ""))
                               for e in notable])
    if loaded.damage:
        print_table("damage (rows not returned unless unverified)",
                    [(d.channel, f"{'lines' if d.channel == 'events' else 'rows'} {d.first}-{d.stop - 1}",
                      f"{d.time_range()}: {d.reason}") for d in loaded.damage])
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
