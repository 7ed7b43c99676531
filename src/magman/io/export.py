"""Export a run log to the lab's tools: CSV files (one per channel) and a MATLAB ``.mat`` file."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from magman.errors import MagmanError

from .runlog import Run, plain

_MATLAB_NAME_LENGTH = 63


def matlab_name(name: str) -> str:
    """A valid MATLAB identifier for a channel or column name (letters first, [A-Za-z0-9_], <= 63 chars)."""
    cleaned = re.sub(r"\W", "_", str(name))
    if not cleaned or not cleaned[0].isalpha():
        cleaned = f"x{cleaned}"
    return cleaned[:_MATLAB_NAME_LENGTH]


def export_csv(run: Run, out: str | Path) -> list[Path]:
    """Write ``<out>/<channel>.csv`` (header row = column names, full float precision) and events.csv.

    Returns the written paths. Values are written with ``repr`` precision (17 significant digits), so
    reading them back gives the logged float64 values bit for bit.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, columns in run.channels.items():
        path = out / f"{name}.csv"
        names = list(columns)
        table = np.column_stack([columns[c] for c in names]) if names else np.zeros((0, 0))
        with open(path, "w", newline="") as handle:
            handle.write(",".join(names) + "\n")
            np.savetxt(handle, table, delimiter=",", fmt="%.17g")
        written.append(path)
    path = out / "events.csv"
    extra = sorted({key for event in run.events for key in event} - {"t", "kind", "message"})
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t", "kind", "message", *extra])
        for event in run.events:
            writer.writerow([event.get("t"), event.get("kind"), event.get("message"),
                             *[json.dumps(event[k]) if isinstance(event.get(k), (dict, list)) else event.get(k, "")
                               for k in extra]])
    written.append(path)
    if run.metrics:
        path = out / "metrics.json"
        path.write_text(json.dumps(plain(run.metrics), indent=2))
        written.append(path)
    return written


def export_mat(run: Run, path: str | Path) -> Path:
    """Write one MATLAB file: a struct per channel (fields = columns, column vectors), ``events`` (struct
    array fields t, kind, message), ``metrics`` (struct of the numeric/text metrics) and ``meta_json``.

    In MATLAB: ``r = load('run.mat'); plot(r.plant.t, r.plant.x)``.
    """
    from scipy.io import savemat

    path = Path(path)
    if path.suffix != ".mat":
        path = path.with_suffix(".mat")
    path.parent.mkdir(parents=True, exist_ok=True)
    content: dict[str, object] = {}
    for name, columns in run.channels.items():
        key = matlab_name(name)
        if key in content:
            raise MagmanError(f"channel {name!r}: its MATLAB name {key!r} collides with another channel")
        content[key] = {matlab_name(c): np.asarray(v, dtype=float).reshape(-1, 1) for c, v in columns.items()}
    if run.events:
        content["events"] = {
            "t": np.array([float(e.get("t") if e.get("t") is not None else np.nan) for e in run.events]).reshape(-1, 1),
            "kind": np.array([str(e.get("kind", "")) for e in run.events], dtype=object).reshape(-1, 1),
            "message": np.array([str(e.get("message", "")) for e in run.events], dtype=object).reshape(-1, 1),
        }
    metrics = {}
    for key, value in run.metrics.items():
        value = plain(value)
        if isinstance(value, bool):
            metrics[matlab_name(key)] = float(value)
        elif isinstance(value, (int, float)):
            metrics[matlab_name(key)] = float(value)
        elif value is None:
            metrics[matlab_name(key)] = np.nan
        elif isinstance(value, str):
            metrics[matlab_name(key)] = value
        else:
            metrics[matlab_name(key)] = json.dumps(value)
    if metrics:
        content["metrics"] = metrics
    content["meta_json"] = json.dumps(plain(run.meta))
    savemat(path, content, long_field_names=True, do_compression=True, oned_as="column")
    return path
