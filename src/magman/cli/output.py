"""Shared output helpers: JSON for scripts, rich tables for people (display units: docs/display.md)."""

from __future__ import annotations

import json
from typing import Any

from rich.console import Console
from rich.table import Table

from magman.io.runlog import plain
from magman.quantities import metric_rows

console = Console()


def to_json(value: Any) -> str:
    """JSON text of nested dicts/lists/arrays; NaN and infinities become null."""
    return json.dumps(plain(value), indent=2)


def print_json(value: Any) -> None:
    print(to_json(value))


def print_written(paths: Any, json_output: bool) -> None:
    """The files a figures command wrote: ``{"files": [...]}`` with ``--json``, else one path a line."""
    if json_output:
        print_json({"files": [str(p) for p in paths]})
    else:
        for path in paths:
            console.print(str(path))


def titled_table(title: str, **options: Any) -> Table:
    """A rich table whose title stays on one line when it fits the terminal (the table widens to it)."""
    return Table(title=title, min_width=min(len(title) + 2, console.width), **options)


def print_table(title: str, rows: list[tuple[str, Any, str]]) -> None:
    """A three-column table of (quantity, value, unit) rows; an empty unit shows as "-" (a plain number)."""
    table = titled_table(title)
    table.add_column("quantity")
    table.add_column("value", justify="right", overflow="fold")
    table.add_column("unit")
    for name, value, unit in rows:
        if isinstance(value, bool):
            text = "yes" if value else "no"
        elif isinstance(value, float):
            text = f"{value:.4g}"
        else:
            text = str(value)
        table.add_row(name, text, unit or "-")
    console.print(table)


def print_metrics(title: str, metrics: dict[str, Any], *, every: bool = False) -> None:
    """The metric table of a run, in display units from the one metric schema (magman.quantities)."""
    print_table(title, metric_rows(metrics, every=every))


def print_rows(title: str, header: list[str], rows: list[list[str]]) -> None:
    """A table with its own columns: ``header`` names them (units in parentheses), the first left-aligned."""
    table = titled_table(title)
    for index, name in enumerate(header):
        table.add_column(name, justify="left" if index == 0 else "right", overflow="fold")
    for row in rows:
        table.add_row(*row)
    console.print(table)
