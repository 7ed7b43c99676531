"""The metrics a study can judge and plot: their names, how people see them, how a row stores them.

The scenarios' metrics are defined in :mod:`magman.loop.metrics` (one ball) and
:mod:`magman.loop.multiball_metrics` (several); this module lists their names so that a spec's
criteria are checked before anything runs, and gives each its display unit (the Parquet rows
stay SI). A test keeps the list in step with what the scenarios return.
"""

from __future__ import annotations

import math
from typing import Any

#: metric -> (display unit, factor from SI to that unit)
DISPLAY: dict[str, tuple[str, float]] = {
    # one ball (magman.loop.metrics, scenarios.score)
    "escaped": ("", 1.0),
    "duration": ("s", 1.0),
    "passes": ("", 1.0),
    "reference_speed": ("mm/s", 1e3),
    "steady_time": ("s", 1.0),
    "speed_mean": ("mm/s", 1e3),
    "speed_std": ("mm/s", 1e3),
    "pass_speed_min": ("mm/s", 1e3),
    "pass_speed_max": ("mm/s", 1e3),
    "amplitude": ("mm", 1e3),
    "period": ("s", 1.0),
    "cross_rms": ("mm", 1e3),
    "track_rms": ("mm", 1e3),
    "track_max": ("mm", 1e3),
    "settle_time": ("s", 1.0),
    "apex_count": ("", 1.0),
    "apex_error": ("mm", 1e3),
    "apex_error_mean": ("mm", 1e3),
    "apex_mean": ("mm", 1e3),
    "coil_mean": ("%", 100.0),
    "coil_max": ("%", 100.0),
    "frames_taken": ("", 1.0),
    "frames_dropped": ("", 1.0),
    "frames_delivered": ("", 1.0),
    # several balls (magman.loop.multiball_metrics, scenarios.score_several)
    "collisions": ("", 1.0),
    "min_distance": ("mm", 1e3),
    "barrier_slack_max": ("", 1.0),
    "estimate_rms": ("mm", 1e3),
    "final_error": ("mm", 1e3),
    "sync_time": ("s", 1.0),
    "phase_error_deg": ("deg", 1.0),
    "phase_error_max_deg": ("deg", 1.0),
    "held_time": ("s", 1.0),
    "success": ("", 1.0),
    "barrier_active_fraction": ("", 1.0),
    "association_misses": ("", 1.0),
}
KNOWN_METRICS = frozenset(DISPLAY)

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
}


def display(name: str) -> tuple[str, float]:
    """(unit, factor) of a metric or a parameter column."""
    if name in DISPLAY:
        return DISPLAY[name]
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
