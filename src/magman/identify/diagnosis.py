"""Is every fitted parameter determined by the log, and if not, why.

A parameter counts as *well determined* when three standard deviations (the larger of the
Jacobian's and the bootstrap's) stay within the precision a controller needs
(:attr:`~magman.identify.parameters.Parameter.tolerance`). Otherwise the report names the reason
it can find: a strong correlation with another fitted parameter (they trade off against each
other in the data: only a combination is determined), the force product (force scale, force
constant and field coefficient a multiply the force the same way), a bound the fit ran into, or
what the log lacks for this parameter (from :func:`excitation_summary`: speeds, slow motion,
coil activity and current changes, the area covered).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from magman.actuation.coils import field_weight

from . import parameters as pm
from .windows import Windows

#: |correlation| above which two parameters are reported as confounded.
CONFOUNDED = 0.9
SLOW_SPEED = 0.02


def excitation_summary(windows: Windows, states: np.ndarray, platform) -> dict[str, Any]:
    """What the log offers the fit: speeds, slow motion, coil activity, current changes, coverage."""
    speeds = []
    for w in range(windows.count):
        index = windows.frames_of(w)
        if len(index) > 1:
            dt = np.diff(windows.arrival[index])
            speeds.append(np.linalg.norm(np.diff(windows.measured[index], axis=0), axis=1) / dt)
    speed = np.concatenate(speeds) if speeds else np.zeros(1)
    i_max = platform.coils.i_max
    weights = field_weight(windows.currents, platform.coils.field_coefficients)
    w_max = float(field_weight(i_max, platform.coils.field_coefficients))
    changes = np.abs(np.diff(windows.currents, axis=1)) > 0.05 * i_max
    radius = np.linalg.norm(windows.measured, axis=1)
    return {
        "frames": int(len(windows.window)),
        "windows": int(windows.count),
        "speed_p95": float(np.percentile(speed, 95)),
        "speed_median": float(np.median(speed)),
        "slow_fraction": float(np.mean(speed < SLOW_SPEED)),
        "coil_activity": float(weights.mean() / w_max) if w_max > 0 else 0.0,
        "current_changes": int(changes.sum()),
        "radius_p95": float(np.percentile(radius, 95)),
        "spread": float(np.sqrt(np.mean(np.sum((windows.measured - windows.measured.mean(axis=0)) ** 2, axis=1)))),
    }


def _lacks(name: str, ex: dict[str, Any]) -> str:
    if name == "viscous_drag":
        return (f"drag needs speed: 95 % of the speeds are below {1e2 * ex['speed_p95']:.1f} cm/s"
                if ex["speed_p95"] < 0.1 else "the drag's effect is small against the noise over these windows")
    if name == "rolling_resistance":
        return (f"rolling resistance shows at low speed: {100 * ex['slow_fraction']:.0f} % of the motion is below "
                f"{1e2 * SLOW_SPEED:.0f} cm/s, and it is a small force (mu m g = a few mN) next to the drag")
    if name in ("force_scale", "force_constant", "field_a", "field_b"):
        return (f"the coils were little used (mean weight {100 * ex['coil_activity']:.1f} % of the maximum)"
                if ex["coil_activity"] < 0.02 else "the coil force varies too little to separate its parts")
    if name in ("tilt_x", "tilt_y"):
        return (f"tilt needs slow motion over a wide area: positions spread {1e3 * ex['spread']:.0f} mm, "
                f"{100 * ex['slow_fraction']:.0f} % slow")
    if name == "latency":
        return (f"latency shows only where the currents change: {ex['current_changes']} current steps in the log"
                if ex["current_changes"] < 200 else "the response to the current changes is too weak to time it")
    return "the log carries too little information on it"


def diagnose(result, at_bound=()) -> dict[str, dict[str, Any]]:
    """Per internal parameter: determined or not, the needed precision, and the reason."""
    names = result.names
    out: dict[str, dict[str, Any]] = {}
    force_terms = [n for n in names if n in pm.FORCE_PRODUCT]
    for i, name in enumerate(names):
        parameter = pm.PARAMETERS[name]
        std = float(np.nanmax([result.std[i], result.bootstrap_std[i]]))
        tolerance = parameter.tolerance * (abs(result.values[i]) if parameter.relative_tolerance else 1.0)
        determined = bool(np.isfinite(std) and 3 * std <= tolerance)
        reason = ""
        if not determined:
            row = np.abs(np.nan_to_num(result.correlation[i], nan=0.0))
            row[i] = 0.0
            j = int(np.argmax(row)) if len(row) > 1 else i
            if name in force_terms and len(force_terms) > 1:
                reason = (f"only the product of {', '.join(force_terms)} scales the coil force: fit one of them "
                          "and keep the others")
            elif len(row) > 1 and row[j] > CONFOUNDED:
                reason = (f"confounded with {names[j]} (correlation {result.correlation[i, j]:+.2f}): the log "
                          "determines a combination of the two")
            else:
                reason = _lacks(name, result.excitation)
        if name in at_bound:
            reason = (reason + "; " if reason else "") + "the fit stopped at the parameter's bound"
            determined = False
        out[name] = {"determined": determined, "std": std, "needed": tolerance, "reason": reason}
    return out
