"""`magman simulate SCENARIO` (one command per closed-loop scenario) and `magman figures thesis-ch5`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from magman import config
from magman.errors import MagmanError

from .groups import figures_app, simulate_app
from .output import console, print_json, print_table, print_written
from .validation import checked

def metrics_rows(metrics: dict[str, Any]) -> list[tuple[str, Any, str]]:
    """(name, value, unit) rows of the metrics worth showing to a person, in display units."""
    from magman.quantities import metric_rows

    return metric_rows(metrics)


def unscored_reasons(metrics: dict[str, Any], *, settle_time: float = 0.0, states_finite: bool = True) -> list[str]:
    """Why the run's headline metrics are NaN, one reason each (empty when the run could be scored)."""
    from magman.quantities import unmeasured

    missing = unmeasured(metrics)
    if not missing:
        return []
    duration = metrics.get("duration")
    if not states_finite:
        return [f"{', '.join(missing)} NaN: the simulated states became non-finite (an implausible platform? "
                "`magman config check FILE`)"]
    reasons = []
    for name in missing:
        if name in ("track_rms", "apex_error") and duration is not None and duration <= settle_time:
            reasons.append(f"{name} NaN: the run ({duration:g} s) ended before the settle time ({settle_time:g} s); "
                           f"give --duration > {settle_time:g}")
        elif name in ("steady_time", "speed_mean"):
            reasons.append(f"{name} NaN: the oscillation never held its reference speed for 3 passes in "
                           f"{duration:g} s; run longer (--duration) or look at summary.png")
        elif name == "apex_error":
            reasons.append("apex_error NaN: no climb above 1 mm on the launch side after the settle time")
        else:
            reasons.append(f"{name} NaN: no samples to score it on")
    return reasons


def report_unscored(reasons: list[str]) -> None:
    """Print why a run could not be scored and end the command with exit status 1."""
    import sys

    for reason in reasons:
        print(f"error: {reason}", file=sys.stderr)
    raise SystemExit(1)


def simulate_scenario(
    name: str,
    *,
    preset: str | None = None,
    duration: float | None = None,
    seed: int = 0,
    plant: list[str] | None = None,
    out: Path | None = None,
    json_output: bool = False,
    estimator: str | None = None,
    vision: bool = False,
    save: bool = True,
    stack: list[str] | None = None,
    controller: str | None = None,
) -> dict[str, Any]:
    """Run one scenario, write its run folder, print the metrics; returns the metrics."""
    from magman.io import RunLog, default_root
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.runner import PlantMismatch
    from magman.loop.scenarios import ESTIMATORS, build_task, get_scenario, run_scenario
    from magman.loop.stack_options import parse_stack_options, with_controller_options

    scenario = get_scenario(name)
    if estimator is not None and estimator not in ESTIMATORS:
        raise MagmanError(f"--estimator = {estimator!r}: allowed {', '.join(ESTIMATORS)}")
    if seed < 0:
        raise MagmanError(f"--seed = {seed}: must be >= 0")
    if duration is not None and not duration > 0:
        raise MagmanError(f"--duration = {duration}: must be > 0 s")
    preset = preset or scenario.preset
    stack_options = parse_stack_options(stack or [], scenario.stack)
    platform = with_controller_options(with_controller(config.load(preset), controller), stack_options)
    from .validation import check_simulation_size, loop_log_bytes

    planned = duration if duration is not None else scenario.duration
    size = loop_log_bytes(scenario.prepare(platform), scenario.ball_count, planned)
    check_simulation_size(f"simulate {name} for {planned:g} s", memory=2 * size, disk=size if save else 0.0,
                          folder=out if out is not None else default_root())
    # With the renderer and detector in the loop the measurement noise is the detector's own.
    base = PlantMismatch(noise=0.0) if vision else scenario.mismatch
    mismatch = parse_plant_options(plant or [], base)
    task = build_task(name, platform, seed)  # user errors (an unreachable path) before any run folder exists
    meta = {"scenario": name, "seed": seed, "estimator": estimator or scenario.stack.estimator,
            "plant_mismatch": mismatch.as_dict(), "preset": preset, "ball_count": scenario.ball_count,
            "duration_requested": duration if duration is not None else scenario.duration}
    if stack:
        meta["stack"] = list(stack)
    run = dict(duration=duration, seed=seed, mismatch=mismatch, estimator=estimator, vision=vision, task=task,
               stack=stack_options)
    from .progress import progress_bar

    if save:
        with RunLog.create(out, name=name, platform=scenario.prepare(platform), meta=meta) as log:
            with progress_bar(f"simulating {name}") as report:
                result = run_scenario(name, platform, log=log, progress=report, **run)
            log.save_figure(_summary_figure(result, scenario, preset, seed), "summary")
            folder = log.folder
    else:
        result = run_scenario(name, platform, **run)
        folder = None
    metrics = dict(result.metrics)
    if folder is not None:
        metrics["run_folder"] = str(folder)
    if json_output:
        print_json(metrics)
    else:
        print_table(f"{name} on {preset} (seed {seed})", metrics_rows(metrics))
        if folder is not None:
            console.print(f"run folder: {folder}")
    reasons = unscored_reasons(metrics, settle_time=result.task.settle_time,
                               states_finite=_finite(result.record.channels.get("plant", {})))
    if reasons:
        report_unscored(reasons)
    return metrics


def _finite(columns: dict) -> bool:
    import numpy as np

    return all(bool(np.all(np.isfinite(values))) for values in columns.values())


#: ``--controller`` settings: the platform's [controller] section they stand for.
CONTROLLERS = {"thesis": {"gains": "thesis", "oscillation": "thesis"},
               "tuned": {"gains": "tuned", "oscillation": "energy"}}


def with_controller(platform, controller: str | None):
    """``platform`` with the [controller] section of ``--controller`` (None keeps the platform's own)."""
    if controller is None:
        return platform
    if controller not in CONTROLLERS:
        raise MagmanError(f"--controller = {controller!r}: allowed {', '.join(CONTROLLERS)}")
    return config.replace(platform, controller=CONTROLLERS[controller])


def _summary_figure(result, scenario, preset: str, seed: int):
    """The run's summary figure: the one-ball summary, or the several-ball paths, distances and phases."""
    from magman.loop.scenarios import reference_positions

    platform = scenario.prepare(config.load(preset))
    if scenario.ball_count > 1:
        from magman.loop.multiball_metrics import run_view
        from magman.viz.multiball_figures import run_figure

        view = run_view(scenario.name, seed, platform, result.task, result.record)
        view.metrics = {**result.metrics, **view.metrics}
        return run_figure(view)
    from magman.viz.loop_figures import plot_run_summary

    t = result.record.channels["plant"]["t"]
    return plot_run_summary(result.record, platform, title=f"{scenario.name} ({preset}, seed {seed})",
                            reference=reference_positions(result.task, t), metrics=result.metrics)


def _register(name: str, summary: str, default_preset: str, default_duration: float, default_estimator: str) -> None:
    def command(
        preset: str | None = typer.Option(None, "--preset",
                                          help=f"Preset name or platform TOML file (default {default_preset})."),
        duration: float | None = typer.Option(None, "--duration", callback=checked("duration"),
                                              help=f"Simulated time (s); default {default_duration:g}."),
        seed: int = typer.Option(0, "--seed", callback=checked("seed"),
                                 help="Seed of the start, the camera noise and the plant's bumps."),
        plant: list[str] = typer.Option(
            [], "--plant",
            help="Plant-side change key=value (repeatable): mass_scale, force_scale, b (kg/s), tilt_deg, "
                 "tilt_azimuth_deg, latency (s), noise (m), drop, unevenness (m), plant=ideal|realistic.",
        ),
        out: Path | None = typer.Option(None, "--out", help="Folder of run folders (default $MAGMAN_RUNS or ./runs)."),
        json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
        estimator: str | None = typer.Option(None, "--estimator",
                                             help=f"adaptive (latency bank of delay-compensated estimators), delay "
                                                  f"(compensated, nominal latency), observer, reset (one ball); "
                                                  f"default {default_estimator}."),
        vision: bool = typer.Option(False, "--vision",
                                    help="Render frames and run the real detector in the loop (slow; noise "
                                         "defaults to 0)."),
        stack: list[str] = typer.Option(
            [], "--stack",
            help="Control-stack change key=value (repeatable): estimator, estimator_order, lead, barrier_rate, "
                 "association_gate, rim_heights.",
        ),
        controller: str | None = typer.Option(None, "--controller",
                                              help="thesis (Tab. 5.1 PID gains, the thesis's natural-oscillation "
                                                   "push) or tuned; default the platform's [controller] section."),
    ) -> None:
        simulate_scenario(name, preset=preset, duration=duration, seed=seed, plant=plant, out=out,
                          json_output=json_output, estimator=estimator, vision=vision, stack=stack,
                          controller=controller)

    command.__doc__ = f"Closed loop: {summary}. Writes a run folder (signals, config, metrics.json, summary.png)."
    simulate_app.command(name)(command)


def _register_all() -> None:
    from magman.loop.scenarios import SCENARIOS

    for scenario in SCENARIOS.values():
        _register(scenario.name, scenario.summary, scenario.preset, scenario.duration, scenario.stack.estimator)


_register_all()


@figures_app.command("thesis-ch5")
def thesis_ch5(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG files and their captions."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    seed: int = typer.Option(0, "--seed", callback=checked("seed"), help="Seed of the simulated run."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Thesis Figs. 5.3 (estimates), 5.4 (reference), 5.5 (phase portraits), 5.6 (experiments)."""
    from magman.viz.loop_figures import write_thesis_ch5

    from .progress import progress_bar

    platform = config.load(preset)
    from magman.viz.thesis_results import write_ch5

    with progress_bar("thesis chapter 5 figures") as report:
        written = write_thesis_ch5(platform, out, seed=seed, progress=report) + write_ch5(platform, out)
    print_written(written, json_output)
