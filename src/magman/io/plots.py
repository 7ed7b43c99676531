"""A quick look at any run folder: every channel against time, one panel per physical quantity.

The columns of a channel are grouped by what they measure (their names follow the recorder's
conventions: ``x``, ``x_est0``, ``vx``, ``fx_desired``, ``u3``, ``status`` ...), so each panel
has one unit on its y axis, in display units (mm, mm/s, mN, ms): positions never share an axis
with a frame counter, forces never with a status code. Status-like columns are a strip of their
own with the code names as ticks; the coil excitations and currents are a heat map (coil against
time), which stays readable when 16 coils saturate. Frame counters are left out (a rising line;
``runs show`` gives rows and rates). Legends sit above their panel, off the data.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from .runlog import Run

TIME_COLUMNS = ("t", "arrival")
CHANNEL_ORDER = ("plant", "reference", "camera", "control", "coils", "barrier", "driver", "timing")
"""Panels top to bottom: the ball, what the camera saw, what the controller did, the hardware."""


@dataclass(frozen=True)
class Quantity:
    """A group of columns drawn on one axis: ``value * factor`` in ``unit``; ``kind`` line, strip or map."""

    key: str
    label: str
    unit: str
    factor: float
    pattern: str
    kind: str = "line"


QUANTITIES = (
    Quantity("position", "position", "mm", 1e3, r"(x|y)(_est|_ref)?\d*"),
    Quantity("height", "height z", "mm", 1e3, r"z\d*"),
    Quantity("velocity", "velocity", "mm/s", 1e3, r"v[xy](_est)?\d*"),
    Quantity("force", "force", "mN", 1e3, r"f[xy](_desired|_applied)?\d*"),
    Quantity("spin", "spin s", "rad/s", 1.0, r"s\d*"),
    Quantity("slack", "barrier slack", "mN", 1e3, r"slack\d*"),
    Quantity("duration", "duration", "ms", 1e3, r"lateness|work|round_trip|latency"),
    Quantity("counter", "counter", "count", 1.0, r"frame|sequence", kind="skip"),
    Quantity("status", "status", "", 1.0, r"status|ok|active\d*", kind="strip"),
    Quantity("excitation", "coil", "% of i_max", 100.0, r"u\d+", kind="map"),
    Quantity("current", "coil", "mA", 1e3, r"i\d+", kind="map"),
)


def quantity_of(column: str) -> Quantity:
    """The quantity a column measures (by its name); an unknown column is its own quantity in SI."""
    for quantity in QUANTITIES:
        if re.fullmatch(quantity.pattern, column):
            return quantity
    return Quantity(column, column, "SI", 1.0, re.escape(column))


def _panels(columns: dict[str, np.ndarray], time_name: str | None) -> list[tuple[Quantity, list[str]]]:
    groups: dict[str, tuple[Quantity, list[str]]] = {}
    for name in columns:
        if name == time_name:
            continue
        if name == "time" and time_name == "arrival":  # exposure time: shown as the delay to arrival
            continue
        quantity = quantity_of(name)
        if quantity.kind == "skip":
            continue
        groups.setdefault(quantity.key, (quantity, []))[1].append(name)
    if time_name == "arrival" and "time" in columns:
        groups["delay"] = (Quantity("delay", "arrival - exposure", "ms", 1e3, "time"), ["time"])
    order = {q.key: i for i, q in enumerate(QUANTITIES)}
    return sorted(groups.values(), key=lambda group: order.get(group[0].key, len(order)))


def _status_labels(channel: str, name: str, codes: np.ndarray) -> dict[float, str]:
    values = np.unique(codes[np.isfinite(codes)])
    if channel == "control" and name == "status":  # the allocation's status codes
        try:
            from magman.loop.channels import status_name

            return {float(v): status_name(v) for v in values}
        except Exception:
            pass
    if set(values.tolist()) <= {0.0, 1.0}:
        return {0.0: "no", 1.0: "yes"}
    return {float(v): f"{v:g}" for v in values}


def _draw_line(ax, x, columns, names, quantity: Quantity) -> None:
    for name in names:
        values = np.asarray(columns[name], dtype=float)
        if quantity.key == "delay":
            values = x - values
        # rounded to a millionth of the display unit: float noise on a constant is no tick labels' business
        label = name if quantity.key != "delay" else "arrival - time"
        ax.plot(x, np.round(values * quantity.factor, 6), lw=0.8, label=label)
    ax.set_ylabel(f"{quantity.label} ({quantity.unit})", fontsize=8)
    ax.ticklabel_format(axis="y", useOffset=False)
    if len(names) > 1:
        ax.legend(fontsize=7, ncol=min(len(names), 8), loc="lower left", bbox_to_anchor=(0.0, 1.0),
                  frameon=False, borderaxespad=0.1, handlelength=1.5, columnspacing=1.0)


def _draw_strip(ax, x, columns, names, channel: str) -> None:
    ticks: dict[float, str] = {}
    for offset, name in enumerate(names):
        codes = np.asarray(columns[name], dtype=float)
        labels = _status_labels(channel, name, codes)
        rank = {code: i for i, code in enumerate(sorted(labels))}
        level = np.array([rank.get(c, np.nan) for c in codes]) + 0.0
        base = offset * (len(rank) + 1)
        ax.step(x, base + level, where="post", lw=0.9, label=name)
        for code, i in rank.items():
            ticks[base + i] = f"{name}: {labels[code]}" if len(names) > 1 else labels[code]
    ax.set_yticks(list(ticks), list(ticks.values()), fontsize=7)
    ax.set_ylim(min(ticks) - 0.5, max(ticks) + 0.5)
    ax.set_ylabel(names[0] if len(names) == 1 else "status", fontsize=8)


def coil_heat_map(fig, ax, t, values, label: str = "excitation u (% of i_max)", *, signed: bool = False):
    """Coils as rows of a heat map over time: ``values`` (N, K) already in display units."""
    values = np.asarray(values, dtype=float)
    count = values.shape[1]
    top = 100.0 if not signed else max(float(np.nanmax(np.abs(values), initial=0.0)), 1e-9)
    extent = (float(t[0]), float(t[-1]) if len(t) > 1 else float(t[0]) + 1.0, -0.5, count - 0.5)
    image = ax.imshow(values.T, aspect="auto", origin="lower", extent=extent, interpolation="nearest",
                      cmap="viridis", vmin=-top if signed else 0.0, vmax=top)
    ax.set_ylabel("coil k (index)", fontsize=8)
    ax.set_yticks(range(0, count, max(1, count // 8)))
    fig.colorbar(image, ax=ax, label=label, pad=0.01, fraction=0.04)
    return image


def _draw_map(fig, ax, x, columns, names, quantity: Quantity) -> None:
    names = sorted(names, key=lambda n: int(re.sub(r"\D", "", n) or 0))
    values = np.column_stack([np.asarray(columns[n], dtype=float) for n in names]) * quantity.factor
    excitation = quantity.key == "excitation"
    coil_heat_map(fig, ax, x, values, f"{'excitation u' if excitation else 'current'} ({quantity.unit})",
                  signed=not excitation)


def plot_channels(run: Run, channels: list[str] | None = None) -> Figure:
    """Every channel (all by default) against its time column: a panel per quantity, strips, heat maps."""
    names = [n for n in (channels or list(run.channels)) if n in run.channels]
    rank = {n: i for i, n in enumerate(CHANNEL_ORDER)}
    names.sort(key=lambda n: (rank.get(n, len(rank)), n))
    layout = []
    for name in names:
        columns = run.channels[name]
        time_name = next((c for c in TIME_COLUMNS if c in columns), None)
        for quantity, members in _panels(columns, time_name):
            layout.append((name, time_name, quantity, members))
    heights = [0.9 if q.kind == "strip" else 1.7 for _, _, q, _ in layout] or [1.0]
    fig = Figure(figsize=(11, 0.9 + 1.05 * sum(heights)), layout="constrained")
    axes = fig.subplots(len(heights), 1, squeeze=False, sharex=True, gridspec_kw={"height_ratios": heights})[:, 0]
    for ax, (name, time_name, quantity, members) in zip(axes, layout):
        columns = run.channels[name]
        rows = len(next(iter(columns.values()), []))
        x = np.asarray(columns[time_name], dtype=float) if time_name else np.arange(rows, dtype=float)
        if quantity.kind == "map":
            _draw_map(fig, ax, x, columns, members, quantity)
        elif quantity.kind == "strip":
            _draw_strip(ax, x, columns, members, name)
        else:
            _draw_line(ax, x, columns, members, quantity)
        ax.set_title(f"{name}", fontsize=8, loc="right", pad=2)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("t (s): each channel's time column (camera: arrival)")
    fig.suptitle(f"{run.folder.name} [{run.status}]: every logged channel", fontsize=10)
    return fig
