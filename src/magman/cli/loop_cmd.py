"""`magman simulate SCENARIO` (one command per closed-loop scenario) and `magman figures thesis-ch5`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from magman import config
from magman.errors import MagmanError

from .groups import figures_app, simulate_app
from .output import console, print_json, print_table

#: Metrics shown in the table, with their units (the JSON holds every metric).
METRIC_UNITS: dict[str, str] = {
    "escaped": "",
    "steady_time": "s",
    "speed_mean": "m/s",
    "speed_std": "m/s",
    "amplitude": "m",
    "period": "s",
    "cross_rms": "m",
    "track_rms": "m",
    "track_max": "m",
    "settle_time": "s",
    "apex_error": "m",
    "apex_mean": "m",
    "coil_mean": "",
    "coil_max": "",
    "frames_dropped": "",
}


def metrics_rows(metrics: dict[str, Any]) -> list[tuple[str, Any, str]]:
    """(name, value, unit) rows of the metrics worth showing to a person."""
    return [(name, metrics[name], unit) for name, unit in METRIC_UNITS.items() if name in metrics]


def simulate_scenario(
    name: str,
    *,
    preset: str = "filip2015",
    duration: float | None = None,
    seed: int = 0,
    plant: list[str] | None = None,
    out: Path | None = None,
    json_output: bool = False,
    estimator: str = "adaptive",
    vision: bool = False,
    save: bool = True,
) -> dict[str, Any]:
    """Run one scenario, write its run folder, print the metrics; returns the metrics."""
    from magman.io import RunLog
    from magman.loop.plant_options import parse_plant_options
    from magman.loop.scenarios import ESTIMATORS, build_task, get_scenario, reference_positions, run_scenario

    scenario = get_scenario(name)
    if estimator not in ESTIMATORS:
        raise MagmanError(f"--estimator = {estimator!r}: allowed {', '.join(ESTIMATORS)}")
    if seed < 0:
        raise MagmanError(f"--seed = {seed}: must be >= 0")
    if duration is not None and not duration > 0:
        raise MagmanError(f"--duration = {duration}: must be > 0 s")
    platform = config.load(preset)
    # With the renderer and detector in the loop the measurement noise is the detector's own.
    from magman.loop.runner import PlantMismatch

    mismatch = parse_plant_options(plant or [], PlantMismatch(noise=0.0) if vision else None)
    task = build_task(name, platform, seed)  # user errors (an unreachable path) before any run folder exists
    meta = {"scenario": name, "seed": seed, "estimator": estimator, "plant_mismatch": mismatch.as_dict(),
            "duration_requested": duration if duration is not None else scenario.duration}
    if save:
        with RunLog.create(out, name=name, platform=platform, meta=meta) as log:
            result = run_scenario(name, platform, duration=duration, seed=seed, mismatch=mismatch,
                                  estimator=estimator, log=log, vision=vision, task=task)
            from magman.viz.loop_figures import plot_run_summary

            t = result.record.channels["plant"]["t"]
            figure = plot_run_summary(result.record, platform, title=f"{name} ({preset}, seed {seed})",
                                      reference=reference_positions(result.task, t), metrics=result.metrics)
            log.save_figure(figure, "summary")
            folder = log.folder
    else:
        result = run_scenario(name, platform, duration=duration, seed=seed, mismatch=mismatch, estimator=estimator,
                              vision=vision, task=task)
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
    return metrics


def _register(name: str, summary: str) -> None:
    def command(
        preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
        duration: float | None = typer.Option(None, "--duration", help="Simulated time (s); default per scenario."),
        seed: int = typer.Option(0, "--seed", help="Seed of the start, the camera noise and the plant's bumps."),
        plant: list[str] = typer.Option(
            [], "--plant",
            help="Plant-side change key=value (repeatable): mass_scale, force_scale, b (kg/s), tilt_deg, "
                 "tilt_azimuth_deg, latency (s), noise (m), drop, unevenness (m), plant=ideal|realistic.",
        ),
        out: Path | None = typer.Option(None, "--out", help="Folder of run folders (default $MAGMAN_RUNS or ./runs)."),
        json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
        estimator: str = typer.Option("adaptive", "--estimator",
                                      help="adaptive (latency bank of delay-compensated estimators), delay "
                                           "(compensated, nominal latency), observer, reset."),
        vision: bool = typer.Option(False, "--vision",
                                    help="Render frames and run the real detector in the loop (slow; noise defaults to 0)."),
    ) -> None:
        simulate_scenario(name, preset=preset, duration=duration, seed=seed, plant=plant, out=out,
                          json_output=json_output, estimator=estimator, vision=vision)

    command.__doc__ = f"Closed loop: {summary}. Writes a run folder (signals, config, metrics.json, summary.png)."
    simulate_app.command(name)(command)


def _register_all() -> None:
    from magman.loop.scenarios import SCENARIOS

    for scenario in SCENARIOS.values():
        _register(scenario.name, scenario.summary)


_register_all()


@figures_app.command("thesis-ch5")
def thesis_ch5(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG files and their captions."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated run."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Thesis Figs. 5.3 (estimates vs true state) and 5.5 (phase portraits), plus the delay-compensated estimator."""
    from magman.viz.loop_figures import write_thesis_ch5

    platform = config.load(preset)
    written = write_thesis_ch5(platform, out, seed=seed)
    if json_output:
        print_json({"files": [str(p) for p in written]})
    else:
        for path in written:
            console.print(str(path))
