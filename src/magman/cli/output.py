"""Shared output helpers: JSON for scripts, rich tables for people."""

from __future__ import annotations

import json
from typing import Any

from rich.console import Console
from rich.table import Table

from magman.io.runlog import plain

console = Console()


def to_json(value: Any) -> str:
    """JSON text of nested dicts/lists/arrays; NaN and infinities become null."""
    return json.dumps(plain(value), indent=2)


def print_json(value: Any) -> None:
    print(to_json(value))


def print_table(title: str, rows: list[tuple[str, Any, str]]) -> None:
    """A two-column table of (name, value, unit) rows."""
    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for name, value, unit in rows:
        if isinstance(value, float):
            text = f"{value:.4g}"
        else:
            text = str(value)
        table.add_row(name, text, unit)
    console.print(table)
