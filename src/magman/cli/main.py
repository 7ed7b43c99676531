"""Entry point of the `magman` command: wires the topic modules into one Typer app."""

from __future__ import annotations

import sys

from magman.errors import MagmanError

from . import config_cmd  # noqa: F401  (each import registers its commands)
from .groups import app

COMMAND_MODULES = [
    "magman.cli.config_cmd",
    "magman.cli.surface_cmd",
    "magman.cli.coils_cmd",
    "magman.cli.dynamics_cmd",
    "magman.cli.vision_cmd",
    "magman.cli.loop_cmd",
    "magman.cli.study_cmd",
    "magman.cli.runtime_cmd",
    "magman.cli.dashboard_cmd",
    "magman.cli.demo_cmd",
]


def _register() -> None:
    import importlib
    import importlib.util

    for name in COMMAND_MODULES:
        # A topic module that is not part of this installation is simply absent from the menu.
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; user errors print one line and give exit status 2."""
    _register()
    try:
        # In non-standalone mode click returns the code of a typer.Exit instead of exiting.
        code = app(args=argv, standalone_mode=False)
        if isinstance(code, int):
            return code
    except MagmanError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except SystemExit as exit_:
        return int(exit_.code or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as error:
        # Usage errors of the (vendored) click arrive here in non-standalone mode.
        if hasattr(error, "show") and hasattr(error, "exit_code"):
            error.show()
            return 2
        if type(error).__name__ == "Abort":
            return 130
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
