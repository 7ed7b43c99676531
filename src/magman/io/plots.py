"""A quick look at any run folder: one panel per channel, every column against its time column."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .runlog import Run

TIME_COLUMNS = ("t", "arrival", "time")


def plot_channels(run: Run, channels: list[str] | None = None, *, max_lines: int = 16) -> Figure:
    """Figure with one panel per channel (all channels by default); x axis is the channel's time column."""
    names = [n for n in (channels or list(run.channels)) if n in run.channels]
    fig = Figure(figsize=(11, 2.4 * max(1, len(names))), layout="constrained")
    axes = fig.subplots(max(1, len(names)), 1, squeeze=False)[:, 0]
    for ax, name in zip(axes, names):
        columns = run.channels[name]
        time_name = next((c for c in TIME_COLUMNS if c in columns), None)
        x = columns[time_name] if time_name else np.arange(len(next(iter(columns.values()), [])))
        others = [c for c in columns if c != time_name][:max_lines]
        for column in others:
            ax.plot(x, columns[column], lw=0.8, label=column)
        ax.set_title(f"{name} ({len(x)} rows)", fontsize=9, loc="left")
        ax.set_xlabel(f"{time_name or 'row'} (s)" if time_name else "row")
        ax.grid(alpha=0.3)
        if others:
            ax.legend(fontsize=6, ncol=min(8, len(others)), loc="upper right")
    fig.suptitle(f"{run.folder.name} [{run.status}]", fontsize=10)
    return fig
