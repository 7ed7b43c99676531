"""What identification and verification hand to people and to files: JSON, TOML, figures.

Nothing here changes a platform file. :func:`toml_snippet` gives the fitted values as TOML
sections to paste into one (``[plant]``, ``[camera]``, ``[coils]``, ``[[balls]]``: each section's
keys merge over the platform's own), and :func:`write_report` also writes the whole fitted
platform as ``platform_identified.toml``, which ``magman config check`` accepts as it is.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from magman import config
from magman.io.runlog import plain

from . import parameters as pm
from .fit import Identification, Verification


def result_json(result: Identification) -> dict[str, Any]:
    """``{"params": {NAME: {"value", "std", ...}}, "rms_before", "rms_after", "windows", ...}`` (SI)."""
    diagnosis = result.diagnosis
    params = result.public_params()
    for name, entry in params.items():
        source = "tilt_x" if name in ("tilt_deg", "tilt_azimuth_deg") else name
        if name == "tilt_azimuth_deg":
            source = "tilt_y" if not diagnosis.get("tilt_y", {}).get("determined", True) else "tilt_x"
        info = diagnosis.get(source, {})
        entry["determined"] = bool(info.get("determined", False))
        if info.get("reason"):
            entry["reason"] = info["reason"]
    return {
        "params": params,
        "rms_before": result.rms_before,
        "rms_after": result.rms_after,
        "windows": result.windows.count,
        "window": result.windows.duration,
        "frames": int(len(result.windows.window)),
        "converged": result.converged,
        "message": result.message,
        "evaluations": result.iterations,
        "seconds": result.seconds,
        "correlation": {"names": list(result.names), "matrix": result.correlation},
        "excitation": result.excitation,
    }


def toml_snippet(result: Identification) -> str:
    """The fitted values as platform TOML sections (with the standard deviations as comments)."""
    params = result.public_params()
    fitted = result.fitted_platform
    lines = ["# magman identify: fitted plant parameters (value +- 1 std); paste over the platform file's keys", ""]

    def entry(key, value, name):
        std = params.get(name, {}).get("std")
        note = f"  # +- {std:.3g}" if std is not None and np.isfinite(std) else ""
        return f"{key} = {value!r}{note}"

    plant = [entry(k, float(getattr(fitted.plant, k)), k)
             for k in ("viscous_drag", "rolling_resistance", "tilt_deg", "tilt_azimuth_deg") if k in params]
    if plant:
        lines += ["[plant]", *plant, ""]
    if "latency" in params:
        lines += ["[camera]", entry("latency", float(fitted.camera.latency), "latency"), ""]
    coils = []
    if "force_constant" in params:
        coils.append(entry("force_constant", float(fitted.coils.force_constant), "force_constant"))
    if "field_a" in params or "field_b" in params:
        a, b = fitted.coils.field_coefficients
        coils.append(f"field_coefficients = [{a!r}, {b!r}]")
    if coils:
        lines += ["[coils]", *coils, ""]
    if "force_scale" in params:
        for ball in fitted.balls:
            lines += ["[[balls]]", f"mass = {ball.mass!r}", f"radius = {ball.radius!r}",
                      entry("force_scale", float(ball.force_scale), "force_scale") if ball is fitted.balls[0]
                      else f"force_scale = {ball.force_scale!r}",
                      f"inertia_factor = {ball.inertia_factor!r}", f'color = "{ball.color}"', ""]
    return "\n".join(lines)


def merge_snippet(platform, snippet: str):
    """``platform`` with the sections of a :func:`toml_snippet` merged over its own (validated)."""
    import tomllib

    data = tomllib.loads(snippet)
    base = platform.model_dump(mode="json", exclude_none=True)
    for section, values in data.items():
        base[section] = values if isinstance(values, list) else {**base.get(section, {}), **values}
    return config.from_dict(base, "snippet")


def write_report(result: Identification, out: str | Path) -> list[Path]:
    """identification.json, identified.toml, platform_identified.toml and the figures into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    path = out / "identification.json"
    path.write_text(json.dumps(plain(result_json(result)), indent=2))
    written.append(path)
    path = out / "identified.toml"
    path.write_text(toml_snippet(result))
    written.append(path)
    path = out / "platform_identified.toml"
    path.write_text(config.to_toml(result.fitted_platform))
    written.append(path)
    from magman.viz.identify_figures import plot_correlations, plot_fit, plot_residuals

    for name, figure in (("fit", plot_fit(result)), ("residuals", plot_residuals(result)),
                         ("correlations", plot_correlations(result))):
        path = out / f"{name}.png"
        figure.savefig(path, dpi=110)
        written.append(path)
        import matplotlib.pyplot as plt

        plt.close(figure)
    return written


def parameter_rows(result: Identification) -> list[tuple[str, str, str, str, str]]:
    """(name, value, std, unit, verdict) rows in display units for the table."""
    rows = []
    diagnosis = result.diagnosis
    for name, entry in result.public_params().items():
        if name in ("tilt_deg", "tilt_azimuth_deg"):
            factor, unit = 1.0, "deg"
            source = "tilt_x"
        else:
            parameter = pm.PARAMETERS[name]
            factor, unit, source = parameter.display_factor, parameter.display_unit, name
        info = diagnosis.get(source, {})
        verdict = "ok" if info.get("determined") else "poor"
        rows.append((name, f"{entry['value'] * factor:.4g}", f"{entry['std'] * factor:.2g}", unit, verdict))
    return rows


def verification_json(check: Verification) -> dict[str, Any]:
    return check.summary()
