"""What people see: display units and the one schema of every metric (name, unit, meaning, digits).

Inside magman everything is SI and so are the files (metrics.json, channel files, CSV, .mat):
m, m/s, N, s, rad (a few metric keys say their unit in the name, ``phase_error_deg``). People read
tables, figure titles and axes in the units of the bench instead: positions and errors in mm,
speeds in mm/s or m/s, forces in mN, angles in deg, short times in ms or us, coil excitation in
per cent of i_max. This module holds that policy in one place (``docs/display.md`` explains it):

* :data:`DISPLAY_UNITS` converts an SI value to a display unit (a factor, and the SI unit it
  expects, so a wrong pairing is an error, not a silent factor of 1000);
* :data:`METRICS` describes every metric a run writes: its SI unit, one line of meaning, the unit
  and decimals it is shown with, and whether the scenario's outcome depends on it (``headline``:
  a NaN there means the run could not be scored, see :func:`unmeasured`);
* :func:`metric_rows` gives the (label, text, unit) rows every metric table prints, and
  :func:`metric_summary` the one-line form for figure titles.

A metric not in the schema (a new key) is still shown, with its SI value and unit "SI".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class DisplayUnit:
    """A unit people read: ``display = factor * SI value``; ``si`` names the SI unit it converts."""

    symbol: str
    si: str
    factor: float


DISPLAY_UNITS: dict[str, DisplayUnit] = {
    unit.symbol: unit
    for unit in (
        DisplayUnit("m", "m", 1.0),
        DisplayUnit("mm", "m", 1e3),
        DisplayUnit("m/s", "m/s", 1.0),
        DisplayUnit("mm/s", "m/s", 1e3),
        DisplayUnit("N", "N", 1.0),
        DisplayUnit("mN", "N", 1e3),
        DisplayUnit("deg", "rad", 180.0 / math.pi),
        DisplayUnit("s", "s", 1.0),
        DisplayUnit("ms", "s", 1e3),
        DisplayUnit("us", "s", 1e6),
        DisplayUnit("Hz", "Hz", 1.0),
        DisplayUnit("%", "1", 100.0),
        DisplayUnit("count", "count", 1.0),
        DisplayUnit("yes/no", "bool", 1.0),
    )
}


def to_display(value: Any, si_unit: str, unit: str) -> Any:
    """``value`` (SI, scalar or array) in the display ``unit``; a unit of another quantity is an error."""
    if unit == si_unit:
        return value
    target = DISPLAY_UNITS[unit]
    if target.si != si_unit:
        raise ValueError(f"display unit {unit!r} converts {target.si}, not {si_unit}")
    return value * target.factor


@dataclass(frozen=True)
class Metric:
    """One metric: key in metrics.json, SI unit, meaning, and how a person sees it."""

    name: str
    unit: str
    """SI unit of the stored value: m, m/s, N, s, rad, deg (keys ending in _deg), 1, count, bool."""
    description: str
    display: str
    """Display unit (a key of :data:`DISPLAY_UNITS`, or the SI unit itself)."""
    digits: int
    """Decimals shown in the display unit."""
    headline: bool = False
    """The scenario's outcome rests on it: shown in the tables, and NaN there fails the run."""
    shown: bool = True
    """In the metric table of a simulation (metrics.json and ``runs show`` hold every metric)."""
    worse: str = "high"
    """Which way is worse, for a study's worst cases: "high" (errors, times, forces) or "low" (clearances)."""

    def value(self, value: Any) -> Any:
        """The value in the display unit (booleans and strings unchanged)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value
        if self.display == self.unit or self.display not in DISPLAY_UNITS:
            return value
        return to_display(float(value), self.unit, self.display)

    def text(self, value: Any) -> str:
        """The value as a person reads it, without the unit: ``0.50``, ``yes``, ``n/a`` for NaN/None."""
        if self.unit == "text":
            return str(value) if value not in (None, "") else "none"
        if value is None:
            return "n/a"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, (int, float)):
            shown = self.value(value)
            if not math.isfinite(shown):
                return "n/a"
            return f"{shown:.{self.digits}f}"
        return str(value)


def _m(name, unit, description, display, digits, headline=False, shown=True, worse="high") -> Metric:
    return Metric(name, unit, description, display, digits, headline, shown, worse)


METRICS: dict[str, Metric] = {
    metric.name: metric
    for metric in (
        # every one-ball run
        _m("escaped", "bool", "the ball left the surface (over the rim)", "yes/no", 0),
        _m("duration", "s", "simulated (or wall-clock) time of the run", "s", 2, shown=False),
        _m("sliding_time", "s", "time the ball spent sliding (friction ran out; 0 while it rolls)", "ms", 1),
        _m("slip_capped_fraction", "1", "share of control steps whose force the no-slip cap scaled down", "%", 1),
        # oscillations
        _m("steady_time", "s", "start of the first pass from which every pass has the reference speed (5 %)",
           "s", 2, headline=True),
        _m("speed_mean", "m/s", "mean speed over the flat after steady_time", "mm/s", 0, headline=True),
        _m("speed_std", "m/s", "standard deviation of the flat speed after steady_time", "mm/s", 1),
        _m("reference_speed", "m/s", "speed the passes are compared with (target, or the late median)", "mm/s", 0,
           shown=False),
        _m("pass_speed_min", "m/s", "slowest pass after steady_time", "mm/s", 0, shown=False),
        _m("pass_speed_max", "m/s", "fastest pass after steady_time", "mm/s", 0, shown=False),
        _m("passes", "count", "traverses of the flat region", "count", 0, shown=False, worse="low"),
        _m("amplitude", "m", "mean distance from the centre at the turning points", "mm", 1),
        _m("period", "s", "mean time between turning points on the same side", "s", 3),
        _m("cross_rms", "m", "RMS of the cross-axis coordinate after steady_time", "mm", 2),
        # tracking, regulation, apex
        _m("track_rms", "m", "RMS distance from the reference after the settle time", "mm", 2, headline=True),
        _m("track_max", "m", "largest distance from the reference after the settle time", "mm", 2),
        _m("settle_time", "s", "time after which the error stays below 2 mm", "s", 2),
        _m("apex_count", "count", "climbs counted on the launch side", "count", 0, shown=False, worse="low"),
        _m("apex_error", "m", "largest |apex height - commanded height| after the settle time", "mm", 2,
           headline=True),
        _m("apex_error_mean", "m", "signed mean apex height error", "mm", 2, shown=False),
        _m("apex_mean", "m", "mean apex height", "mm", 2),
        # coils and camera
        _m("coil_mean", "1", "time mean of the coils' mean excitation (share of i_max)", "%", 1),
        _m("coil_max", "1", "largest excitation of any coil (share of i_max)", "%", 0),
        _m("frames_taken", "count", "camera frames exposed", "count", 0, shown=False),
        _m("frames_dropped", "count", "camera frames lost on the way", "count", 0),
        _m("frames_delivered", "count", "camera frames that reached the estimator", "count", 0, shown=False,
           worse="low"),
        # several balls
        _m("success", "bool", "the task was done: in sync in time and held (sync), or swapped, no contact", "yes/no",
           0, headline=True),
        _m("sync_time", "s", "time after which every phase error stays within tolerance", "s", 2),
        _m("phase_error_deg", "deg", "RMS phase error after sync_time", "deg", 1),
        _m("phase_error_max_deg", "deg", "largest phase error after sync_time", "deg", 1, shown=False),
        _m("held_time", "s", "time from sync_time to the end or the first contact", "s", 2, worse="low"),
        _m("collisions", "count", "ball-ball contacts", "count", 0),
        _m("min_distance", "m", "smallest centre distance of any two balls", "mm", 1, worse="low"),
        _m("final_error", "m", "largest distance of a ball from its goal at the end (swap)", "mm", 1),
        _m("estimate_rms", "m", "RMS error of the position estimates", "mm", 2),
        _m("barrier_slack_max", "N", "largest slack of the collision barrier", "mN", 1, shown=False),
        _m("barrier_active_fraction", "1", "share of control steps with the barrier active", "%", 1, shown=False),
        _m("association_misses", "count", "frames whose detections could not be assigned to balls", "count", 0,
           shown=False),
        # wall-clock runs
        _m("ticks", "count", "control steps run", "count", 0, shown=False),
        _m("timing_ticks", "count", "control steps run", "count", 0, shown=False),
        _m("timing_period", "s", "control period", "ms", 3, shown=False),
        _m("timing_wall", "s", "wall-clock time of the loop", "s", 2, shown=False),
        _m("timing_lateness_median", "s", "median lateness of a control step behind its deadline", "us", 1,
           shown=False),
        _m("timing_lateness_mean", "s", "mean lateness of a control step", "us", 1, shown=False),
        _m("timing_lateness_p99", "s", "99th percentile of the lateness", "us", 0, shown=False),
        _m("timing_lateness_max", "s", "largest lateness", "us", 0, shown=False),
        _m("timing_work_median", "s", "median work time of a control step", "us", 0, shown=False),
        _m("timing_work_p99", "s", "99th percentile of the work time", "us", 0, shown=False),
        _m("timing_work_max", "s", "largest work time", "us", 0, shown=False),
        _m("timing_missed", "count", "control slots skipped", "count", 0, shown=False),
        _m("timing_overruns", "count", "steps whose work ran past the next deadline", "count", 0, shown=False),
        _m("timing_cpu_share", "1", "CPU time of the process per wall-clock time", "%", 0, shown=False),
        _m("timing_work_share", "1", "work time per wall-clock time", "%", 0, shown=False),
        _m("fail_safe", "text", "what switched the coils off (none: the run ended by its duration)", "text", 0,
           shown=False),
        _m("fail_safe_message", "text", "the supervisor's reason, in words", "text", 0, shown=False),
        _m("fail_safe_time", "s", "when the supervisor switched the coils off", "s", 3, shown=False),
        _m("fail_safe_off_latency", "s", "from the fault to all coils off", "ms", 2, shown=False),
        _m("final_all_off_ok", "bool", "every coil read back off at the end", "yes/no", 0, shown=False),
        _m("realtime_priority", "bool", "SCHED_FIFO priority was granted", "yes/no", 0, shown=False),
        _m("memory_locked", "bool", "the process memory was locked", "yes/no", 0, shown=False),
        _m("seed", "count", "seed of the start, the camera noise and the plant's bumps", "count", 0, shown=False),
        # replays
        _m("ball_count", "count", "balls on the platform", "count", 0, shown=False),
        _m("frames", "count", "camera frames replayed", "count", 0, shown=False),
        _m("estimate_difference_rms", "m", "RMS of replayed minus logged estimates", "mm", 3, shown=False),
        _m("estimate_difference_max", "m", "largest replayed minus logged estimate", "mm", 3, shown=False),
        _m("force_difference_rms", "N", "RMS of replayed minus logged commanded forces", "mN", 2, shown=False),
        _m("logged_position_error_rms", "m", "RMS error of the logged estimates against the plant", "mm", 2,
           shown=False),
        _m("replay_position_error_rms", "m", "RMS error of the replayed estimates against the plant", "mm", 2,
           shown=False),
        _m("logged_velocity_error_rms", "m/s", "RMS velocity error of the logged estimates", "mm/s", 1, shown=False),
        _m("replay_velocity_error_rms", "m/s", "RMS velocity error of the replayed estimates", "mm/s", 1,
           shown=False),
    )
}


def metric(name: str) -> Metric:
    """The schema entry of ``name``; an unknown key gets a neutral one (SI value, unit "SI")."""
    known = METRICS.get(name)
    if known is not None:
        return known
    return Metric(name, "SI", "", "SI", 4, shown=False)


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


def metric_rows(metrics: dict[str, Any], *, every: bool = False) -> list[tuple[str, str, str]]:
    """(name, text, display unit) rows: the shown metrics in schema order, or ``every`` scalar one.

    The unit column is never empty: "yes/no" for booleans, "count" for counts, "%" for shares of
    i_max, "SI" for a metric the schema does not know, "text" for words.
    """
    names = [n for n in METRICS if n in metrics and (every or METRICS[n].shown)]
    if every:
        names += [n for n in metrics if n not in METRICS]
    rows = []
    for name in names:
        value = metrics[name]
        if not _scalar(value):
            continue
        entry = metric(name)
        if isinstance(value, str) and entry.unit == "SI":
            rows.append((name, value or "-", "text"))
            continue
        if entry.unit == "SI" and isinstance(value, (int, float)) and not isinstance(value, bool):
            rows.append((name, f"{value:.4g}", "SI"))
            continue
        rows.append((name, entry.text(value), entry.display))
    return rows


def metric_summary(metrics: dict[str, Any], names: tuple[str, ...] | None = None, width: int = 0) -> str:
    """``steady_time 1.67 s, speed_mean 243 mm/s, ...``: the shown metrics (figure titles).

    ``width`` > 0 breaks the text into lines of at most that many characters, between metrics only.
    """
    chosen = names or tuple(n for n, m in METRICS.items() if m.shown and n in metrics)
    parts = []
    for name in chosen:
        if name not in metrics or not _scalar(metrics[name]):
            continue
        entry = metric(name)
        unit = "" if entry.display in ("yes/no", "count") else (
            entry.display if entry.display == "%" else f" {entry.display}")
        parts.append(f"{name} {entry.text(metrics[name])}{unit}")
    if width <= 0:
        return ", ".join(parts)
    lines: list[str] = []
    for part in parts:
        if lines and len(lines[-1]) + 2 + len(part) <= width:
            lines[-1] += ", " + part
        else:
            lines.append(part)
    return ",\n".join(lines)


def unmeasured(metrics: dict[str, Any]) -> list[str]:
    """The headline metrics present in ``metrics`` that are NaN (or null): the run could not be scored on them."""
    missing = []
    for name, entry in METRICS.items():
        if not entry.headline or name not in metrics:
            continue
        value = metrics[name]
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            missing.append(name)
    return missing
