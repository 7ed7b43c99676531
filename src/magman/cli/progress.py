"""A progress bar for work longer than about two seconds (simulations, figure sets), on stderr.

It is transient (gone when the work ends, so tables and JSON on stdout stay clean) and drawn only
on a terminal; the work reports a fraction in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TimeElapsedColumn

_stderr = Console(stderr=True)


@contextmanager
def progress_bar(description: str) -> Iterator[Callable[[float], None]]:
    """``with progress_bar("simulating") as report: ... report(0.5) ...``."""
    if not _stderr.is_terminal:
        yield lambda fraction: None
        return
    with Progress("[progress.description]{task.description}", BarColumn(), "{task.percentage:>3.0f} %",
                  TimeElapsedColumn(), console=_stderr, transient=True) as progress:
        task = progress.add_task(description, total=1.0)

        def report(fraction: float) -> None:
            progress.update(task, completed=min(max(float(fraction), 0.0), 1.0))

        yield report
