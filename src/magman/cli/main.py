"""Entry point of the `magman` command: wires the topic modules into one Typer app.

Exit statuses mean one thing each:

==  =========================================================================================
0   done (a `magman run` stopped by Ctrl-C or SIGTERM included: its log says "interrupted")
1   the supervisor stopped `magman run` for a fault (the cause is printed and logged);
    `magman surface check` uses it for a failed design check
2   bad input: a one-line `error: ...` names the option, file or field and what is allowed
3   an unexpected error inside magman: one line, and the path of a report with the traceback
130 interrupted by Ctrl-C outside a supervised run
==  =========================================================================================

No traceback reaches the terminal: the full report goes to a file (:func:`write_crash_report`).
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from pathlib import Path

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
    "magman.cli.identify_cmd",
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
        if isinstance(error, OSError) and error.strerror:
            # the environment refused (no space left, permission denied, read-only folder): bad input
            where = f"{error.filename}: " if error.filename else ""
            print(f"error: {where}{error.strerror}", file=sys.stderr)
            return 2
        return _internal_error(error, argv)
    return 0


INTERNAL_ERROR = 3
"""Exit status of an unexpected error (a bug): neither a supervisor fault (1) nor bad input (2)."""


def crash_report_folder() -> Path:
    """Where crash reports go: ``$MAGMAN_CACHE/crash-reports`` (default ``~/.cache/magman``)."""
    root = os.environ.get("MAGMAN_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "magman") / "crash-reports"


def write_crash_report(error: BaseException, argv: list[str] | None) -> Path:
    """Write the traceback, the command line and the versions to an owner-only file; return its path."""
    import platform as python_platform

    import magman

    folder = crash_report_folder()
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / f"magman-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.txt"
    text = "".join([
        f"command: {' '.join(sys.argv[:1] + list(sys.argv[1:] if argv is None else argv))}\n",
        f"magman {magman.__version__}, Python {python_platform.python_version()}, {python_platform.platform()}\n",
        f"time: {time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n\n",
        *traceback.format_exception(type(error), error, error.__traceback__),
    ])
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


def _internal_error(error: BaseException, argv: list[str] | None) -> int:
    summary = " ".join(f"{type(error).__name__}: {error}".split())[:300]
    try:
        where = f"; full report in {write_crash_report(error, argv)}"
    except OSError as failure:
        where = f"; no report written ({failure.strerror or failure})"
    print(f"internal error: {summary}{where}", file=sys.stderr)
    return INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
