"""Figures of merit of closed-loop runs, computed from sampled signals.

All functions take plain arrays: times ``t`` (N,), positions ``p`` (N, 2), velocities ``v``
(N, 2) of one ball (true state, SI), sampled uniformly enough (the control rate). An
oscillation is described along a unit ``axis`` (2,) through the centre; the cross axis is the
axis turned by +90 deg.

Definitions (the thesis measures them by eye on Fig. 5.6; these make them precise):

pass
    A maximal stretch of samples inside the flat region (rho < R) that enters on one side of
    the cross axis and leaves on the other (a traverse of the flat, not a graze).
pass speed
    Mean speed |v| over a pass.
steady_time
    Start time of the first pass from which on every pass speed is within ``tolerance``
    (relative) of the reference speed (the target if given, else the median pass speed of the
    second half of the run). NaN when fewer than ``min_passes`` passes qualify.
speed_mean, speed_std
    Mean and standard deviation of |v| over the flat-region samples after ``steady_time``.
amplitude, period
    Mean |along| at the turning points (v_along changes sign) and mean time between
    turning points on the same side, after ``steady_time``.
cross_rms
    RMS of the cross-axis coordinate after ``steady_time`` (all samples, rim included).
track_rms
    RMS of |p - p_ref| after a settle time.
apex_error
    Largest |z_apex - h_cmd| over the apexes after a settle time (the signed mean is
    ``apex_error_mean``).
coil_mean, coil_max
    Time mean of the coils' mean excitation, and the largest excitation of any coil.
"""

from __future__ import annotations

import numpy as np

NAN = float("nan")


def rms(values: np.ndarray) -> float:
    """Root mean square over the first axis of norms (vectors) or values (scalars); NaN if empty."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return NAN
    if values.ndim > 1:
        values = np.linalg.norm(values, axis=-1)
    return float(np.sqrt(np.mean(values**2)))


def _axes(axis) -> tuple[np.ndarray, np.ndarray]:
    along = np.asarray(axis, dtype=float)
    along = along / np.linalg.norm(along)
    cross = np.array([-along[1], along[0]])
    return along, cross


def flat_passes(t, p, flat_radius: float, axis=(1.0, 0.0)) -> list[tuple[int, int]]:
    """Index ranges [start, stop) of the passes through the flat region (see the module docstring)."""
    along, _ = _axes(axis)
    inside = np.hypot(p[:, 0], p[:, 1]) < flat_radius
    coordinate = p @ along
    edges = np.flatnonzero(np.diff(inside.astype(np.int8)))
    starts = list(edges[inside[edges + 1]] + 1)
    stops = list(edges[~inside[edges + 1]] + 1)
    if inside[0]:
        starts.insert(0, 0)
    if inside[-1]:
        stops.append(len(inside))
    passes = []
    for start, stop in zip(starts, stops):
        if stop - start < 2:
            continue
        # Entry and exit must lie on opposite sides of the cross axis, well away from it.
        first, last = coordinate[start], coordinate[stop - 1]
        if first * last < 0 and min(abs(first), abs(last)) > 0.5 * flat_radius:
            passes.append((start, stop))
    return passes


def oscillation_metrics(
    t,
    p,
    v,
    *,
    flat_radius: float,
    axis=(1.0, 0.0),
    target_speed: float | None = None,
    tolerance: float = 0.05,
    min_passes: int = 3,
) -> dict[str, float]:
    """Steady time, flat-region speed, amplitude, period and cross-axis RMS of an oscillation."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    along, cross = _axes(axis)
    speed = np.hypot(v[:, 0], v[:, 1])
    passes = flat_passes(t, p, flat_radius, axis)
    pass_speeds = np.array([speed[a:b].mean() for a, b in passes])
    pass_starts = np.array([t[a] for a, _ in passes])
    result = {"passes": len(passes)}
    if target_speed is not None:
        reference = float(target_speed)
    elif len(passes):
        late = pass_starts >= t[0] + 0.5 * (t[-1] - t[0])
        reference = float(np.median(pass_speeds[late])) if late.any() else float(np.median(pass_speeds))
    else:
        reference = NAN
    result["reference_speed"] = reference
    steady = NAN
    if len(passes) >= min_passes and np.isfinite(reference) and reference > 0:
        good = np.abs(pass_speeds / reference - 1) <= tolerance
        # First index from which all remaining passes are good.
        bad_after = np.flatnonzero(~good)
        first = 0 if bad_after.size == 0 else bad_after[-1] + 1
        if len(passes) - first >= min_passes:
            steady = float(pass_starts[first])
    result["steady_time"] = steady
    settled = t >= (steady if np.isfinite(steady) else t[0] + 0.5 * (t[-1] - t[0]))
    inside = np.hypot(p[:, 0], p[:, 1]) < flat_radius
    flat_samples = speed[settled & inside]
    result["speed_mean"] = float(flat_samples.mean()) if flat_samples.size else NAN
    result["speed_std"] = float(flat_samples.std()) if flat_samples.size else NAN
    if len(passes):
        late = pass_starts >= (steady if np.isfinite(steady) else t[0] + 0.5 * (t[-1] - t[0]))
        chosen = pass_speeds[late] if late.any() else pass_speeds
        result["pass_speed_min"] = float(chosen.min())
        result["pass_speed_max"] = float(chosen.max())
    else:
        result["pass_speed_min"] = result["pass_speed_max"] = NAN
    coordinate = p @ along
    velocity_along = v @ along
    turns = np.flatnonzero(np.sign(velocity_along[1:]) * np.sign(velocity_along[:-1]) < 0) + 1
    turns = turns[settled[turns] & (np.abs(coordinate[turns]) > flat_radius)]
    result["amplitude"] = float(np.abs(coordinate[turns]).mean()) if turns.size else NAN
    positive = turns[coordinate[turns] > 0]
    result["period"] = float(np.diff(t[positive]).mean()) if positive.size >= 2 else NAN
    result["cross_rms"] = rms((p @ cross)[settled])
    return result


def tracking_rms(t, p, reference, settle_time: float = 0.0) -> float:
    """RMS of |p - reference| over the samples with t >= settle_time."""
    t = np.asarray(t, dtype=float)
    error = np.asarray(p, dtype=float) - np.asarray(reference, dtype=float)
    return rms(error[t >= settle_time])


def settling_time(t, error_norm, threshold: float) -> float:
    """Time after which |error| stays below threshold for the rest of the run (NaN if never)."""
    t = np.asarray(t, dtype=float)
    error_norm = np.asarray(error_norm, dtype=float)
    above = np.flatnonzero(~(error_norm < threshold))
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return NAN
    return float(t[above[-1] + 1])


def apex_heights(t, z, vz=None) -> tuple[np.ndarray, np.ndarray]:
    """Times and heights of the local maxima of z (the apexes of the rim climbs)."""
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    if z.size < 3:
        return np.empty(0), np.empty(0)
    rising = np.diff(z) > 0
    peaks = np.flatnonzero(rising[:-1] & ~rising[1:]) + 1
    return t[peaks], z[peaks]


def apex_metrics(t, z, commanded_height: float, settle_time: float = 0.0, min_height: float = 1e-3,
                 where=None) -> dict[str, float]:
    """Error of the apex heights of the climbs (those above ``min_height``) after ``settle_time``.

    ``where`` (N,) bool, optional: only apexes at samples where it is true count (e.g. the
    launch side of the bowl).
    """
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    times, heights = apex_heights(t, z)
    keep = (times >= settle_time) & (heights > min_height)
    if where is not None:
        keep &= np.asarray(where, dtype=bool)[np.searchsorted(t, times)]
    errors = heights[keep] - commanded_height
    return {
        "apex_count": int(keep.sum()),
        "apex_error": float(np.abs(errors).max()) if errors.size else NAN,
        "apex_error_mean": float(errors.mean()) if errors.size else NAN,
        "apex_mean": float(heights[keep].mean()) if errors.size else NAN,
    }


def coil_metrics(excitation) -> dict[str, float]:
    """coil_mean (time mean of the mean excitation over coils) and coil_max (largest excitation)."""
    u = np.asarray(excitation, dtype=float)
    if u.size == 0:
        return {"coil_mean": NAN, "coil_max": NAN}
    return {"coil_mean": float(u.mean()), "coil_max": float(u.max())}


def status_counts(codes) -> dict[str, int]:
    """How many control steps ended with each allocation status (from the control channel's codes)."""
    from .channels import status_name

    values, counts = np.unique(np.asarray(codes, dtype=float), return_counts=True)
    return {status_name(v): int(c) for v, c in zip(values, counts)}


def slip_capped_fraction(codes) -> float:
    """Share of the control steps whose allocation the no-slip cap scaled down (status "slip-capped")."""
    from .channels import status_code

    codes = np.asarray(codes, dtype=float)
    return float(np.mean(codes == status_code("slip-capped"))) if codes.size else NAN
