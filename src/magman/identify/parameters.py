"""The plant parameters identification can fit: where each lives in the platform, its units and scale.

Tilt is fitted as the two components of the tilt vector (``tilt_x``, ``tilt_y`` in degrees, the
downhill direction's x and y parts): the polar pair (tilt, azimuth) is singular at zero tilt,
where the azimuth means nothing. The report gives tilt and azimuth with their standard deviations
from the components (first-order propagation).

The coil law's ``force_constant`` c and ``field_a`` (a of f(i)^2 = a i^2 - b |i|^3) multiply the
force exactly like the ball's ``force_scale``: only their product is determined by a log, which
the identifiability diagnosis reports when more than one of them is asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magman import config
from magman.errors import MagmanError


@dataclass(frozen=True)
class Parameter:
    """One fitted quantity (SI in the fit; ``unit``/``display`` say how a person sees it)."""

    name: str
    unit: str
    display_unit: str
    display_factor: float
    scale: float
    """Typical size (fit scaling and finite-difference step)."""
    low: float
    high: float
    tolerance: float
    """The precision a controller needs (absolute, SI): 3 std within it counts as well determined."""
    meaning: str
    relative_tolerance: bool = False
    """``tolerance`` is relative to the value (drag, force scale)."""
    in_plant: bool = True
    """False: the parameter does not change the simulation (the latency only shifts the samples)."""


PARAMETERS: dict[str, Parameter] = {p.name: p for p in (
    Parameter("viscous_drag", "kg/s", "kg/s", 1.0, 0.1, 0.0, 5.0, 0.05, "viscous drag b", relative_tolerance=True),
    Parameter("rolling_resistance", "", "", 1.0, 0.002, 0.0, 0.2, 0.001, "rolling-resistance coefficient"),
    Parameter("force_scale", "", "", 1.0, 1.0, 0.05, 5.0, 0.05, "coil force scale of the ball",
              relative_tolerance=True),
    Parameter("tilt_x", "deg", "deg", 1.0, 0.2, -5.0, 5.0, 0.05, "tilt towards +x"),
    Parameter("tilt_y", "deg", "deg", 1.0, 0.2, -5.0, 5.0, 0.05, "tilt towards +y"),
    Parameter("latency", "s", "ms", 1e3, 0.01, 0.0, 0.2, 0.002, "camera latency (exposure start to arrival)",
              in_plant=False),
    Parameter("force_constant", "N m^5", "N m^5", 1.0, 1.85e-9, -1e-6, -1e-13, 0.05, "coil force constant c",
              relative_tolerance=True),
    Parameter("field_a", "A^-2", "A^-2", 1.0, 11.1, 1e-3, 1e4, 0.05, "a of f(i)^2 = a i^2 - b |i|^3",
              relative_tolerance=True),
    Parameter("field_b", "A^-3", "A^-3", 1.0, 13.6, 0.0, 1e4, 0.1, "b of f(i)^2 = a i^2 - b |i|^3",
              relative_tolerance=True),
)}

#: What ``--fit`` names may be (tilt_deg / tilt_azimuth_deg select the tilt vector).
FIT_NAMES = ("viscous_drag", "rolling_resistance", "force_scale", "tilt_deg", "tilt_azimuth_deg", "latency",
             "force_constant", "field_a", "field_b", "coil_law")
DEFAULT_FIT = ("viscous_drag", "rolling_resistance", "force_scale", "tilt_deg", "tilt_azimuth_deg", "latency")
#: Parameters that only scale the coil force together (only their product is identifiable).
FORCE_PRODUCT = ("force_scale", "force_constant", "field_a")


def resolve_fit(names) -> tuple[str, ...]:
    """The internal parameters for ``--fit`` names (tilt -> its two components, coil_law -> c and b)."""
    chosen: list[str] = []
    for raw in names:
        name = str(raw).strip()
        if not name:
            continue
        if name not in FIT_NAMES:
            raise MagmanError(f"--fit {name!r}: unknown parameter (allowed: {', '.join(FIT_NAMES)})")
        expanded = {"tilt_deg": ("tilt_x", "tilt_y"), "tilt_azimuth_deg": ("tilt_x", "tilt_y"),
                    "coil_law": ("force_constant", "field_b")}.get(name, (name,))
        chosen.extend(e for e in expanded if e not in chosen)
    if not chosen:
        raise MagmanError("--fit: no parameter named")
    return tuple(chosen)


def current_values(platform, names) -> np.ndarray:
    """The platform's values of the internal parameters ``names`` (SI, tilt components in deg)."""
    tilt, azimuth = platform.plant.tilt_deg, math.radians(platform.plant.tilt_azimuth_deg)
    ball = platform.balls[0]
    values = {
        "viscous_drag": platform.plant.viscous_drag,
        "rolling_resistance": platform.plant.rolling_resistance,
        "force_scale": ball.force_scale,
        "tilt_x": tilt * math.cos(azimuth),
        "tilt_y": tilt * math.sin(azimuth),
        "latency": platform.camera.latency,
        "force_constant": platform.coils.force_constant,
        "field_a": platform.coils.field_coefficients[0],
        "field_b": platform.coils.field_coefficients[1],
    }
    return np.array([values[n] for n in names], dtype=float)


def tilt_polar(tilt_x: float, tilt_y: float) -> tuple[float, float]:
    """(tilt_deg, azimuth_deg) of the tilt vector components (deg); azimuth in (-180, 180]."""
    return math.hypot(tilt_x, tilt_y), math.degrees(math.atan2(tilt_y, tilt_x))


def apply(platform, names, values):
    """``platform`` with the internal parameters ``names`` set to ``values`` (SI)."""
    given = dict(zip(names, (float(v) for v in values), strict=True))
    plant: dict[str, float] = {}
    coils: dict = {}
    camera: dict[str, float] = {}
    if "viscous_drag" in given:
        plant["viscous_drag"] = max(given["viscous_drag"], 0.0)
    if "rolling_resistance" in given:
        plant["rolling_resistance"] = min(max(given["rolling_resistance"], 0.0), 0.99)
    if "tilt_x" in given or "tilt_y" in given:
        tilt0, azimuth0 = platform.plant.tilt_deg, math.radians(platform.plant.tilt_azimuth_deg)
        tx = given.get("tilt_x", tilt0 * math.cos(azimuth0))
        ty = given.get("tilt_y", tilt0 * math.sin(azimuth0))
        tilt, azimuth = tilt_polar(tx, ty)
        plant["tilt_deg"] = min(tilt, 9.99)
        plant["tilt_azimuth_deg"] = azimuth
    if "latency" in given:
        camera["latency"] = min(max(given["latency"], 0.0), 0.99)
    if "force_constant" in given:
        coils["force_constant"] = min(given["force_constant"], -1e-15)
    if "field_a" in given or "field_b" in given:
        a, b = platform.coils.field_coefficients
        coils["field_coefficients"] = (max(given.get("field_a", a), 1e-6), max(given.get("field_b", b), 0.0))
    sections: dict = {}
    if plant:
        sections["plant"] = plant
    if coils:
        sections["coils"] = coils
    if camera:
        sections["camera"] = camera
    if "force_scale" in given:
        balls = [b.model_dump() for b in platform.balls]
        balls[0]["force_scale"] = max(given["force_scale"], 1e-6)
        sections["balls"] = balls
    if not sections:
        return platform
    return config.replace(platform, **sections)
