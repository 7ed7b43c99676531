"""The metrics a study can judge and plot: their names, how people see them, how a row stores them.

The scenarios' metrics are computed in :mod:`magman.loop.metrics` (one ball) and
:mod:`magman.loop.multiball_metrics` (several) and described, with their display units, by the one
metric schema :mod:`magman.quantities`; a spec's criteria are checked against it before anything
runs (the Parquet rows stay SI). A test keeps the schema in step with what the scenarios return.
"""

from __future__ import annotations

import math
from typing import Any

from magman.quantities import DISPLAY_UNITS, METRICS

#: The metrics a spec may judge: every metric of the one schema (:mod:`magman.quantities`).
KNOWN_METRICS = frozenset(METRICS)

#: Metrics that count something: drawn with integer bins and printed without decimals.
COUNTS = frozenset({"passes", "apex_count", "frames_taken", "frames_dropped", "frames_delivered", "collisions",
                    "association_misses"})

def contact_limit(platform) -> tuple[float, str]:
    """The centre distance at which the two largest balls touch (the line on ``min_distance`` plots)."""
    radii = sorted(b.radius for b in platform.balls)
    distance = radii[-1] + (radii[-2] if len(radii) > 1 else radii[-1])
    return distance, f"contact ({1e3 * distance:.0f} mm)"


#: Parameters a study sweeps: display unit and factor (``plant.latency`` in ms, ``plant.noise`` in mm, ...).
PARAMETER_DISPLAY: dict[str, tuple[str, float]] = {
    "plant.mass_scale": ("x", 1.0),
    "plant.force_scale": ("x", 1.0),
    "plant.b": ("kg/s", 1.0),
    "plant.tilt_deg": ("deg", 1.0),
    "plant.tilt_azimuth_deg": ("deg", 1.0),
    "plant.latency": ("ms", 1e3),
    "plant.noise": ("mm", 1e3),
    "plant.drop": ("", 1.0),
    "plant.unevenness": ("mm", 1e3),
    "stack.lead": ("periods", 1.0),
    "stack.barrier_rate": ("1/s", 1.0),
    "stack.association_gate": ("mm", 1e3),
    "stack.cross_bandwidth": ("rad/s", 1.0),
    "stack.along_bandwidth": ("rad/s", 1.0),
    "stack.tracking_bandwidth": ("rad/s", 1.0),
}


def display(name: str) -> tuple[str, float]:
    """(unit, factor) of a metric (from the metric schema) or a parameter column; "" for counts and flags."""
    if name in METRICS:
        known = METRICS[name]
        unit = known.display
        factor = DISPLAY_UNITS[unit].factor if unit in DISPLAY_UNITS and unit != known.unit else 1.0
        return ("" if unit in ("count", "yes/no") else unit), factor
    return PARAMETER_DISPLAY.get(name, ("", 1.0))


def label(name: str) -> str:
    unit, _ = display(name)
    return f"{name} ({unit})" if unit else name


def flatten(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalar columns of a metrics dict: nested dicts as ``a.b``, lists as ``a.0``, ``a.1``;
    numbers as float (NaN for missing), so every batch's Parquet file has the same column types."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            out.update(flatten({str(i): v for i, v in enumerate(value)}, f"{name}."))
        elif isinstance(value, str):
            out[name] = value
        elif isinstance(value, bool) or type(value).__name__ == "bool_":
            out[name] = bool(value)
        elif value is None:
            out[name] = math.nan
        else:
            out[name] = float(value)
    return out
