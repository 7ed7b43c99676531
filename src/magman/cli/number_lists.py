"""Options that take a fixed count of numbers (``--state X Y VX VY``): a wrong count says how many.

click reads an option of N values by taking the next N words, so ``--state 0 0 0.1 --duration 1``
hands ``--duration`` to the float conversion; the error then names the count and the numbers
expected instead of "not a valid number".
"""

from __future__ import annotations

from collections.abc import Callable

import typer


def fixed_count(count: int, names: str) -> Callable[[str], float]:
    """A per-value parser for an option of ``count`` numbers named ``names`` (e.g. "X Y VX VY (m, m/s)")."""

    def parse(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            hint = " (fewer numbers than that were given)" if text.startswith("-") and not text[1:2].isdigit() else ""
            raise typer.BadParameter(f"needs {count} numbers {names}; {text!r} is not a number{hint}") from None

    return parse
