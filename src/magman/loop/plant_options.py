"""``--plant key=value`` options: how the simulated plant differs from the controller's model."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace

from magman.errors import MagmanError

from .runner import PlantMismatch

#: key -> (field of PlantMismatch, lower bound, upper bound, inclusive lower, meaning)
PLANT_KEYS: dict[str, tuple[str, float, float, bool, str]] = {
    "mass_scale": ("mass_scale", 0.0, 10.0, False, "factor on the ball mass"),
    "force_scale": ("force_scale", 0.0, 10.0, False, "factor on the coil force constant"),
    "b": ("b", 0.0, 10.0, True, "viscous drag (kg/s)"),
    "tilt_deg": ("tilt_deg", 0.0, 10.0, True, "surface tilt (deg), < 10"),
    "tilt_azimuth_deg": ("tilt_azimuth_deg", -360.0, 360.0, True, "direction of the tilt (deg)"),
    "latency": ("latency", 0.0, 1.0, True, "camera latency of the plant side (s)"),
    "noise": ("noise", 0.0, 0.01, True, "camera noise per axis (m)"),
    "drop": ("drop", 0.0, 1.0, True, "probability of a dropped frame, < 1"),
    "unevenness": ("unevenness", 0.0, 0.005, True, "amplitude of the surface bumps (m)"),
}
PLANT_KINDS = ("realistic", "ideal")
FLAG_KEYS = ("timestamped", "plant")


def parse_plant_options(items: Iterable[str], base: PlantMismatch | None = None) -> PlantMismatch:
    """Turn ``["mass_scale=1.2", "b=0.15", "plant=ideal"]`` into a :class:`PlantMismatch`.

    Raises :class:`MagmanError` with one line naming the key, the value and what is allowed.
    """
    mismatch = base or PlantMismatch()
    changes: dict[str, object] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise MagmanError(f"--plant {item!r}: expected key=value (keys: {', '.join([*PLANT_KEYS, *FLAG_KEYS])})")
        if key == "timestamped":
            if text not in ("0", "1", "true", "false"):
                raise MagmanError(f"--plant timestamped = {text!r}: allowed 0, 1, true, false")
            changes["timestamped"] = text in ("1", "true")
            continue
        if key == "plant":
            if text not in PLANT_KINDS:
                raise MagmanError(f"--plant plant = {text!r}: allowed {', '.join(PLANT_KINDS)}")
            changes["plant"] = text
            continue
        if key not in PLANT_KEYS:
            allowed = ", ".join([*PLANT_KEYS, *FLAG_KEYS])
            raise MagmanError(f"--plant {key} = {text!r}: unknown key (allowed: {allowed})")
        name, low, high, inclusive, meaning = PLANT_KEYS[key]
        try:
            value = float(text)
        except ValueError:
            raise MagmanError(f"--plant {key} = {text!r}: not a number ({meaning})") from None
        below = value < low if inclusive else value <= low
        upper_ok = value <= high if key not in ("tilt_deg", "drop") else value < high
        if not math.isfinite(value) or below or not upper_ok:
            bracket = "[" if inclusive else "("
            closing = ")" if key in ("tilt_deg", "drop") else "]"
            raise MagmanError(f"--plant {key} = {text}: must be in {bracket}{low:g}, {high:g}{closing} ({meaning})")
        changes[name] = value
    return replace(mismatch, **changes)
