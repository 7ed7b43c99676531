"""Measured logs: what identification and verification read, from a run folder or a CSV file.

A :class:`MeasuredLog` is the minimum a model check needs, whatever produced the log:

* the control ticks ``t`` (N,) and the coil currents ``currents`` (N, K) in amperes applied from
  each tick until the next (zero-order hold), coil k in ``platform.coil_positions`` order;
* the camera measurements: ``arrival`` (M,), the time each measured ball centre reached the
  controller side, and ``positions`` (M, 2) in the platform frame (m). The arrival stamp, not an
  exposure time, is what a log of the real platform knows; the camera latency (exposure start to
  arrival) is then one of the parameters to identify;
* the nominal platform the log was recorded with (the identification's starting point).

CSV logs (from elsewhere, e.g. the thesis's Simulink experiments) have the columns
``t,x,y,i0,...,i{K-1}``: one row per control tick, ``x``/``y`` empty on rows without a new
measurement (the row of a measurement is the tick at which it reached the controller). Any
problem is one line naming the row and the column (:class:`LogError`, a ``MagmanError``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magman.errors import MagmanError


class LogError(MagmanError):
    """A measured log that cannot be used: the message names the file, the row and the column."""


@dataclass
class MeasuredLog:
    """Coil currents at the control ticks and camera measurements of one ball (SI)."""

    platform: Any
    t: np.ndarray
    currents: np.ndarray
    arrival: np.ndarray
    positions: np.ndarray
    source: str = ""
    truth: dict[str, np.ndarray] | None = field(default=None, repr=False)
    """The simulated plant's true states (a simulated run only): ``t`` and ``states`` (N, 5)."""

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def tick(self) -> float:
        """The control period (median spacing of the ticks, s)."""
        return float(np.median(np.diff(self.t)))


def _coil_count(platform) -> int:
    return int(platform.coils.count)


def csv_columns(coil_count: int) -> list[str]:
    return ["t", "x", "y", *(f"i{k}" for k in range(coil_count))]


def read_csv(path: str | Path, platform) -> MeasuredLog:
    """A CSV log ``t,x,y,i0..`` as a :class:`MeasuredLog`; refuses a bad file with the row and column named."""
    path = Path(path)
    shown = str(path)
    if not path.is_file():
        raise LogError(f"--csv {shown!r}: no such file")
    K = _coil_count(platform)
    expected = csv_columns(K)
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as error:
        raise LogError(f"{shown}: cannot be read ({error})") from None
    if not rows:
        raise LogError(f"{shown}: empty file (expected the header {','.join(expected[:4])},...)")
    header = [c.strip() for c in rows[0]]
    if header != expected:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        what = (f"missing column {missing[0]!r}" if missing else f"unknown column {extra[0]!r}" if extra
                else "columns out of order")
        raise LogError(f"{shown}: row 1 (header): {what}; expected {','.join(expected[:4])},...,i{K - 1} "
                       f"({K} coils of the platform)")
    body = rows[1:]
    if len(body) < 2:
        raise LogError(f"{shown}: {len(body)} data rows; a log needs at least 2 control ticks")
    t = np.empty(len(body))
    currents = np.empty((len(body), K))
    measured: list[tuple[int, float, float]] = []
    i_limit = 10.0 * platform.coils.i_max
    for n, row in enumerate(body):
        line = n + 2
        if len(row) != len(expected):
            raise LogError(f"{shown}: row {line}: {len(row)} fields, expected {len(expected)}")
        values = []
        for j, text in enumerate(row):
            column = expected[j]
            text = text.strip()
            if text == "":
                if column in ("x", "y"):
                    values.append(math.nan)
                    continue
                raise LogError(f"{shown}: row {line}, column {column}: empty (only x and y may be empty)")
            try:
                value = float(text)
            except ValueError:
                raise LogError(f"{shown}: row {line}, column {column}: {text!r} is not a number") from None
            if not math.isfinite(value):
                raise LogError(f"{shown}: row {line}, column {column}: {text!r} is not finite")
            values.append(value)
        t[n] = values[0]
        if n and not t[n] > t[n - 1]:
            raise LogError(f"{shown}: row {line}, column t: {float(t[n])!r} s does not increase "
                           f"(previous {float(t[n - 1])!r} s)")
        x, y = values[1], values[2]
        if math.isnan(x) != math.isnan(y):
            column = "y" if math.isnan(y) else "x"
            raise LogError(f"{shown}: row {line}, column {column}: empty while the other coordinate is given")
        if not math.isnan(x):
            if math.hypot(x, y) > platform.surface.build_radius * 1.5:
                far = "x" if abs(x) >= abs(y) else "y"
                raise LogError(f"{shown}: row {line}, column {far}: ({x!r}, {y!r}) lies {math.hypot(x, y):.3g} m "
                               f"from the centre, outside the platform (metres expected)")
            measured.append((n, x, y))
        for k in range(K):
            current = values[3 + k]
            if abs(current) > i_limit:
                raise LogError(f"{shown}: row {line}, column i{k}: {current!r} A exceeds 10 x i_max = {i_limit:g} A "
                               "(amperes expected)")
            currents[n, k] = current
    if len(measured) < 2:
        raise LogError(f"{shown}: {len(measured)} rows with x, y; a log needs measurements")
    index = np.array([m[0] for m in measured])
    positions = np.array([[m[1], m[2]] for m in measured])
    grid, held = uniform_ticks(t, currents)
    return MeasuredLog(platform, grid, held, t[index].copy(), positions, source=shown)


def uniform_ticks(t: np.ndarray, currents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The currents on a uniform grid of the median tick from t[0], each held from its row until the next.

    The model steps whole control ticks; a log of the wall clock misses ticks under load (the
    previous currents then stayed on the coils) and jitters. Zero-order hold onto the grid keeps
    what the coils carried.
    """
    tick = float(np.median(np.diff(t)))
    count = int(np.floor((t[-1] - t[0]) / tick + 1e-6)) + 1
    grid = t[0] + tick * np.arange(count)
    rows = np.clip(np.searchsorted(t, grid + 1e-6 * tick, side="right") - 1, 0, len(t) - 1)
    return grid, currents[rows]


def write_csv(log: MeasuredLog, path: str | Path) -> Path:
    """Write ``log`` in the CSV format of :func:`read_csv` (a measurement on the first tick at or after its arrival)."""
    path = Path(path)
    K = log.currents.shape[1]
    rows = np.full((len(log.t), 2), np.nan)
    slot = np.searchsorted(log.t, log.arrival - 1e-9)
    keep = slot < len(log.t)
    rows[slot[keep]] = log.positions[keep]
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(csv_columns(K))
        for n in range(len(log.t)):
            xy = ["" if math.isnan(v) else repr(float(v)) for v in rows[n]]
            writer.writerow([repr(float(log.t[n])), *xy, *(repr(float(c)) for c in log.currents[n])])
    return path


def from_run(run) -> MeasuredLog:
    """The :class:`MeasuredLog` of a run folder (a :class:`magman.io.Run` or its path): one ball only.

    Currents from the ``coils`` channel (u i_max), measurements from the ``camera`` channel (its
    ``arrival`` column), the platform from the folder's ``config.toml`` (the nominal one the run's
    controller used). The simulated plant's ``plant`` channel is kept as ``truth`` when present.
    """
    from magman.io import open_run

    if not hasattr(run, "channels"):
        run = open_run(run)
    where = str(run.folder)
    if run.platform is None:
        raise LogError(f"run {where!r}: no config.toml, the platform of the run is unknown")
    for name in ("coils", "camera"):
        if name not in run.channels:
            raise LogError(f"run {where!r}: no {name!r} channel (a run folder of magman simulate or magman run)")
    coils, camera = run.channels["coils"], run.channels["camera"]
    if "x" not in camera:
        raise LogError(f"run {where!r}: the camera channel has several balls; identification takes one ball")
    platform = run.platform
    K = _coil_count(platform)
    columns = [f"u{k}" for k in range(K)]
    missing = [c for c in columns if c not in coils]
    if missing:
        raise LogError(f"run {where!r}: channel coils has no column {missing[0]!r} ({K} coils in config.toml)")
    t = np.asarray(coils["t"], dtype=float)
    u = np.column_stack([coils[c] for c in columns])
    currents = np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0) * platform.coils.i_max
    arrival = np.asarray(camera["arrival"], dtype=float)
    positions = np.column_stack([camera["x"], camera["y"]])
    found = np.all(np.isfinite(positions), axis=1) & np.isfinite(arrival)
    if found.sum() < 2 or len(t) < 2:
        raise LogError(f"run {where!r}: {int(found.sum())} camera measurements, {len(t)} control ticks; too few")
    truth = None
    plant = run.channels.get("plant")
    if plant is not None and "x" in plant and len(plant["t"]):
        truth = {"t": np.asarray(plant["t"]),
                 "states": np.column_stack([plant[c] for c in ("x", "y", "vx", "vy", "s")])}
    grid, held = uniform_ticks(t, currents)
    return MeasuredLog(platform, grid, held, arrival[found], positions[found], source=where, truth=truth)


def load_logs(runs=(), csv_files=(), *, preset: str | None = None, root=None) -> list[MeasuredLog]:
    """Logs from run folders (names as ``magman runs`` resolves them, or paths) and CSV files.

    ``preset`` (a preset name or platform TOML file) replaces the runs' own platforms and is the
    platform of CSV files (default ``filip2015``).
    """
    from magman import config
    from magman.io.runlog import open_run, resolve_run

    override = config.load(preset) if preset else None
    logs = []
    for spec in runs:
        log = from_run(open_run(resolve_run(spec, root)))
        if override is not None:
            log.platform = override
        logs.append(log)
    for path in csv_files:
        logs.append(read_csv(path, override or config.load("filip2015")))
    if not logs:
        raise MagmanError("no log given: name run folders (RUN ...) or CSV files (--csv FILE)")
    return logs
