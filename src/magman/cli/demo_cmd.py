"""`magman demo`: the main job on the built-in simulator (what `make demo` runs).

The thesis's headline task: a ball on the filip2015 bowl brought from rest into steady natural
oscillations along x (energy pumping, cross axis held at 0) through the slow, late camera and the
latency-adaptive bank of delay-compensated estimators, for 30 s against the realistic plant; prints the
metrics table and writes a run folder (signals, config, metrics.json, summary.png).
"""

from __future__ import annotations

from pathlib import Path

import typer

from .groups import app
from .validation import checked


@app.command("demo")
def demo(
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    duration: float = typer.Option(30.0, "--duration", callback=checked("duration"), help="Simulated time (s)."),
    seed: int = typer.Option(0, "--seed", callback=checked("seed"), help="Seed of the start, camera noise and bumps."),
    out: Path | None = typer.Option(None, "--out", help="Folder of run folders (default $MAGMAN_RUNS or ./runs)."),
    json_output: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
) -> None:
    """Steady natural oscillations of one ball on the thesis platform (30 s, realistic plant)."""
    from .loop_cmd import simulate_scenario

    simulate_scenario("oscillate-natural", preset=preset, duration=duration, seed=seed, out=out,
                      json_output=json_output)
