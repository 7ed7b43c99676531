"""`magman config show|check`."""

from __future__ import annotations

from pathlib import Path

import typer

from magman import config

from .groups import config_app
from .output import console, print_json


@config_app.command("show")
def show(
    preset: str = typer.Argument("filip2015", help="Preset name or TOML file."),
    json_output: bool = typer.Option(False, "--json", help="Print JSON instead of TOML."),
) -> None:
    """Print a platform description (all values SI)."""
    platform = config.load(preset)
    if json_output:
        print_json(platform.model_dump(mode="json"))
    else:
        print(config.to_toml(platform), end="")


@config_app.command("check")
def check(file: Path = typer.Argument(..., help="Platform TOML file.")) -> None:
    """Validate a platform file; exit status 2 and a one-line reason if it is invalid."""
    platform = config.load(file)
    console.print(f"{file}: valid platform '{platform.name}' with {len(platform.balls)} ball(s), "
                  f"{platform.coils.rows}x{platform.coils.columns} coils, {platform.surface.kind} surface")


@config_app.command("presets")
def presets() -> None:
    """List the bundled presets."""
    for name in config.preset_names():
        print(name)
