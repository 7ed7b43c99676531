"""The command groups. Each topic module adds its commands to these; ``main`` wires them up.

Conventions every command shares come from here: ``-h`` next to ``--help`` (click passes the
context settings on to every sub-command), ``magman --version``, and flags shown without a value
placeholder in the help (they take none).
"""

import typer
from typer.core import TyperOption

CONTEXT = {"help_option_names": ["-h", "--help"]}


def _group(help_text: str) -> typer.Typer:
    return typer.Typer(help=help_text, no_args_is_help=True, add_completion=False, context_settings=CONTEXT)


_value_placeholder = TyperOption.display_type_rich


def _flag_placeholder(self, ctx):
    """A flag takes no value, so its help shows no ``<bool>``; other options keep their ``<type>``."""
    return None if self.is_flag else _value_placeholder(self, ctx)


TyperOption.display_type_rich = _flag_placeholder

app = typer.Typer(
    help="magman: control system and digital twin of a magnetic manipulator with a non-flat surface.",
    no_args_is_help=True,
    add_completion=False,
    context_settings=CONTEXT,
)


def _print_version(value: bool) -> None:
    if value:
        from magman import __version__

        print(f"magman {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                 help="Print the version and exit."),
) -> None:
    """magman: control system and digital twin of a magnetic manipulator with a non-flat surface."""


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
