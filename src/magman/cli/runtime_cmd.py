"""`magman run` (a task on the wall clock), `magman replay RUN`, `magman runs list|show|export`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError

from .groups import app, runs_app
from .output import console, print_json, print_table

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
    return rows


@app.command("run")
def run_command(
    task: str = typer.Option("oscillate-natural", "--task", help="Scenario task: regulate, oscillate-reference, "
                             "oscillate-natural, track-circle, track-eight, apex, identify, sync2, sync3, swap."),
    coils: str = typer.Option("sim", "--coils", help="sim, or serial:PORT (e.g. serial:/dev/ttyACM0)."),
    camera: str = typer.Option("sim", "--camera", help="sim, a device (0, /dev/video0) or a video file."),
    duration: float | None = typer.Option(None, "--duration", help="Wall-clock seconds (default: the task's)."),
    out: Path | None = typer.Option(None, "--out", help=ROOT_HELP),
    preset: str | None = typer.Option(None, "--preset", help="Preset name or platform TOML file (default: the "
                                      "task's, filip2015 or filip2015-small-ball for several balls)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the task's start and the simulated camera."),
    estimator: str | None = typer.Option(None, "--estimator", help="adaptive (latency bank), delay (compensated), "
                                         "observer, reset; default as magman simulate."),
    plant: list[str] = typer.Option([], "--plant", help="Simulated-plant change key=value (as magman simulate)."),
    region: float | None = typer.Option(None, "--region", help="Allowed radius of the ball centre (m)."),
    frame_timeout: float = typer.Option(3.0, "--frame-timeout", help="Camera frame periods without a frame "
                                        "before the coils go off."),
    rate: float | None = typer.Option(None, "--rate", help="Control rate (Hz; default the platform's, at most "
                                      "coils.max_rate for a serial board; a multiple of the camera rate)."),
    spin: float | None = typer.Option(None, "--spin", help="Busy-wait before each deadline (s, default 0.0005)."),
    reply_timeout: float = typer.Option(0.0025, "--reply-timeout", help="Serial reply timeout (s)."),
    realtime: bool = typer.Option(False, "--realtime", help="Ask for SCHED_FIFO priority and locked memory "
                                  "(needs privileges; reported in the metrics)."),
    json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
) -> None:
    """Run a task on the wall clock: supervised (coils off on any fault), logged to a run folder."""
    from magman.io import RunLog
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.scenarios import ESTIMATORS, get_scenario
    from magman.runtime import app as runtime_app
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
    mismatch = parse_plant_options(plant, scenario.mismatch)
    limits = SafetyLimits.for_platform(platform, frame_timeout_periods=frame_timeout)
    if region is not None:
        limits = SafetyLimits(region_radius=region, frame_timeout_periods=frame_timeout)
    meta = {"scenario": task, "seed": seed, "estimator": estimator, "mode": "wall-clock", "coils": coils,
            "camera": camera, "plant_mismatch": mismatch.as_dict(), "duration_requested": duration,
            "preset": preset, "ball_count": scenario.ball_count,
            "known_start": scenario.ball_count > 1 and camera == "sim"}
    with RunLog.create(out, name=f"run-{task}", platform=platform, meta=meta) as log:
        built = runtime_app.build(task, coils=coils, camera=camera, platform=platform, seed=seed,
                                  estimator=estimator, mismatch=mismatch, log=log, limits=limits, spin=spin,
                                  reply_timeout=reply_timeout, realtime_priority=realtime)
        result = built.loop.run(duration)
        log.flush()
        metrics = dict(result.metrics)
        metrics.update(runtime_app.task_metrics(built, log.folder, result))
        log.write_metrics(metrics)
        if built.simulator is not None and "escaped" in metrics:
            _save_summary(log, built, task)
        folder = log.folder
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
    """Run folders, oldest first: name, start, status (running = still going, or crashed)."""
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

    loaded = open_run(resolve_run(run, root))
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
        print_json({"folder": str(loaded.folder), "meta": loaded.meta, "channels": channels,
                    "metrics": loaded.metrics, "events": loaded.events, "figures": figures})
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
