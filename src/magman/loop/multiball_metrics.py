"""Metrics of multi-ball runs, computed from the true (plant) trajectories.

Phase is measured from events, independently of the controller's estimator: every crossing of a
ball's axis centre (s_b = p_b . e_b changes sign, time by linear interpolation) in either
direction is a sample. A crossing of ball b at t in [t0_k, t0_{k+1}) between two same-direction
crossings of the reference ball 0 has the lag 2 pi (t - t0_k) / (t0_{k+1} - t0_k); its phase
error is wrap(lag - psi_b), psi_b the commanded lag. Two samples per period per ball.

* ``sync_time``: the earliest sample time after which every sample is within the tolerance
  (10 deg) up to the end of the run; NaN if the run ends out of tolerance.
* ``phase_error_deg``: RMS of the errors after ``sync_time``; ``phase_error_max_deg`` their max.
* ``held_time``: time from ``sync_time`` to the end of the run, or to the first contact after it.
* ``collisions``: ball-ball contacts counted by the plant; ``min_distance``: smallest centre
  distance over the run (m).
* ``amplitude_m``: per ball, the median apex distance |s| over the last half of the run.
* ``coil_mean``: mean excitation over coils and time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.control.cascade import wrap_angle

PHASE_TOLERANCE_DEG = 10.0
SYNC_DEADLINE = 15.0
HOLD_REQUIRED = 60.0


def centre_crossings(t: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(times, directions +1/-1) where ``s`` changes sign, linearly interpolated."""
    sign = np.signbit(s)
    idx = np.flatnonzero(sign[1:] != sign[:-1])
    s0, s1 = s[idx], s[idx + 1]
    frac = s0 / np.where(s0 - s1 == 0, 1.0, s0 - s1)
    times = t[idx] + frac * (t[idx + 1] - t[idx])
    return times, np.where(s1 > s0, 1, -1)


def phase_error_samples(t: np.ndarray, axial: np.ndarray, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sample times, errors rad) of balls 1.. against ball 0, from centre crossings.

    ``axial`` (N, B) positions along each ball's axis; ``lags`` (B,) commanded lags (rad); only
    the lags relative to ball 0's count (the controller may hand ball 0 any slot of the pattern).
    """
    ref_t, ref_dir = centre_crossings(t, axial[:, 0])
    times, errors = [], []
    for b in range(1, axial.shape[1]):
        bt, bdir = centre_crossings(t, axial[:, b])
        for direction in (1, -1):
            rt = ref_t[ref_dir == direction]
            mine = bt[bdir == direction]
            if rt.size < 2 or mine.size == 0:
                continue
            k = np.searchsorted(rt, mine, side="right") - 1
            ok = (k >= 0) & (k < rt.size - 1)
            k, mine = k[ok], mine[ok]
            lag = 2 * np.pi * (mine - rt[k]) / (rt[k + 1] - rt[k])
            times.append(mine)
            errors.append(wrap_angle(lag - (lags[b] - lags[0])))
    if not times:
        return np.zeros(0), np.zeros(0)
    times = np.concatenate(times)
    errors = np.concatenate(errors)
    order = np.argsort(times)
    return times[order], errors[order]


def sync_time(times: np.ndarray, errors: np.ndarray, tolerance: float) -> float:
    """Earliest sample time after which every |error| <= tolerance; NaN if the last is outside."""
    if times.size == 0:
        return float("nan")
    bad = np.flatnonzero(np.abs(errors) > tolerance)
    if bad.size == 0:
        return float(times[0])
    if bad[-1] == times.size - 1:
        return float("nan")
    return float(times[bad[-1] + 1])


def amplitudes(t: np.ndarray, axial: np.ndarray) -> np.ndarray:
    """(B,) median apex |s| over the second half of the run (NaN for a ball without apexes)."""
    half = axial[axial.shape[0] // 2:]
    out = np.full(axial.shape[1], np.nan)
    for b in range(axial.shape[1]):
        a = np.abs(half[:, b])
        peaks = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:]) & (a[1:-1] > 0.02)) + 1
        if peaks.size:
            out[b] = float(np.median(a[peaks]))
    return out


def pair_distances(positions: np.ndarray) -> np.ndarray:
    """(N, P) centre distances of every pair over time, positions (N, B, 2)."""
    i, j = np.triu_indices(positions.shape[1], 1)
    return np.linalg.norm(positions[:, i] - positions[:, j], axis=-1)


@dataclass
class MultiBallRun:
    """A several-ball run as the metrics and figures see it: traces at the control rate."""

    scenario: str
    seed: int
    platform: Any
    t: np.ndarray
    states: np.ndarray  # (N, B, 5) true
    estimates: np.ndarray  # (N, B, 2) estimated positions
    excitation: np.ndarray  # (N, K)
    slack: np.ndarray  # (N,) largest barrier slack per step
    lags: np.ndarray  # (B,) phase lags the controller held (sync scenarios)
    axes: np.ndarray  # (B, 2) oscillation axes (sync scenarios)
    start: np.ndarray  # (B, 2)
    metrics: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    contacts: int = 0
    min_distance: float = float("nan")
    reference: Any = None


def run_view(name: str, seed: int, platform, task, record) -> MultiBallRun:
    """The :class:`MultiBallRun` of a recorded run (``magman.loop.recorder.LoopRecord``) of a task."""
    B = record.ball_count
    plant = record.channels["plant"]
    control = record.channels["control"]
    rows = slice(1, None)  # the plant's first row is the initial state; the control rows follow the steps
    t = plant["t"][rows]
    states = record.plant_states()[rows]
    estimates = np.stack([np.column_stack([control[f"x_est{b}"], control[f"y_est{b}"]]) for b in range(B)], axis=1)
    barrier = record.channels.get("barrier")
    slack = barrier["slack"] if barrier is not None else np.zeros(0)
    plant_summary = next((s for s in record.summaries.values() if "contacts" in s), {})
    controller = task.controller
    is_sync = task.kind == "sync"
    return MultiBallRun(
        scenario=name, seed=seed, platform=platform, t=t, states=states, estimates=estimates,
        excitation=record.excitation(), slack=slack,
        lags=np.asarray(controller.lags if is_sync else np.zeros(B)),
        axes=np.asarray(controller.axes if is_sync else np.zeros((B, 2))),
        start=task.initial_states[:, :2].copy(), events=list(record.events),
        contacts=int(plant_summary.get("contacts", 0)), min_distance=float(plant_summary.get("min_distance", np.nan)),
        reference=None if is_sync else controller,
    )


def scenario_metrics(run: MultiBallRun) -> dict:
    """The metrics dict of a :class:`MultiBallRun`."""
    t = run.t
    positions = run.states[:, :, :2]
    contact_times = [e.t for e in run.events if getattr(e, "kind", "") == "collision"]
    distances = pair_distances(positions)
    min_distance = float(np.min(distances)) if distances.size else float("nan")
    if np.isfinite(run.min_distance):
        min_distance = min(min_distance, run.min_distance)
    escaped = any(getattr(e, "kind", "") == "escaped" for e in run.events)
    metrics: dict = {
        "scenario": run.scenario,
        "seed": int(run.seed),
        "duration": float(t[-1]) if t.size else 0.0,
        "collisions": int(run.contacts),
        "min_distance": min_distance,
        "escaped": bool(escaped),
        "coil_mean": float(np.mean(run.excitation)) if run.excitation.size else 0.0,
        "coil_max": float(np.max(run.excitation)) if run.excitation.size else 0.0,
        "barrier_slack_max": float(np.max(run.slack)) if run.slack.size else 0.0,
        "estimate_rms": float(np.sqrt(np.mean(np.sum((run.estimates - positions) ** 2, axis=-1)))),
    }
    if run.scenario == "swap":
        goal = run.start[::-1]
        final = positions[-1]
        metrics["final_error"] = float(np.max(np.linalg.norm(final - goal, axis=1)))
        metrics["success"] = bool(metrics["collisions"] == 0 and not escaped)
        return metrics
    axial = np.einsum("nbi,bi->nb", positions, run.axes)
    times, errors = phase_error_samples(t, axial, run.lags)
    tolerance = np.radians(PHASE_TOLERANCE_DEG)
    ts = sync_time(times, errors, tolerance)
    after = errors[times >= ts] if np.isfinite(ts) else np.zeros(0)
    held = float("nan")
    if np.isfinite(ts):
        later = [c for c in contact_times if c >= ts]
        held = float((min(later) if later else t[-1]) - ts)
    metrics.update(
        sync_time=ts,
        phase_error_deg=float(np.degrees(np.sqrt(np.mean(after**2)))) if after.size else float("nan"),
        phase_error_max_deg=float(np.degrees(np.max(np.abs(after)))) if after.size else float("nan"),
        phase_lags_deg=np.degrees(run.lags).tolist(),
        held_time=held,
        amplitude_m=amplitudes(t, axial).tolist(),
        success=bool(np.isfinite(ts) and ts <= SYNC_DEADLINE
                     and held >= min(HOLD_REQUIRED, t[-1] - SYNC_DEADLINE - 1e-9)
                     and metrics["collisions"] == 0 and not escaped),
    )
    return metrics
