"""The command groups. Each topic module adds its commands to these; ``main`` wires them up."""

import typer

def _group(help_text: str) -> typer.Typer:
    return typer.Typer(help=help_text, no_args_is_help=True, add_completion=False)


app = typer.Typer(
    help="magman: control system and digital twin of a magnetic manipulator with a non-flat surface.",
    no_args_is_help=True,
    add_completion=False,
)
config_app = _group("Platform descriptions: show presets, check files.")
surface_app = _group("Surface design relations, checks and printable parts.")
coils_app = _group("Coil force model: profiles, force fields, performance.")
simulate_app = _group("Simulations: free motion and closed-loop scenarios.")
figures_app = _group("Reproduce the thesis's figures (and what it could not show).")
vision_app = _group("Camera calibration, ball detection and evaluation.")
study_app = _group("Studies: Monte-Carlo runs and parameter sweeps of any scenario on Dask, with reports.")
runs_app = _group("Run logs: list, show, export.")

app.add_typer(config_app, name="config")
app.add_typer(surface_app, name="surface")
app.add_typer(coils_app, name="coils")
app.add_typer(simulate_app, name="simulate")
app.add_typer(figures_app, name="figures")
app.add_typer(vision_app, name="vision")
app.add_typer(study_app, name="study")
app.add_typer(runs_app, name="runs")
