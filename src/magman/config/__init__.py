"""Platform configuration: validated, immutable TOML-backed descriptions and bundled presets."""

from .loader import from_dict, load, preset_names, replace, to_toml
from .models import Ball, Camera, CoilArray, Plant, Platform, Rates, Surface
from .plausibility import check_serial_coil_count
from .ranges import Range, field_ranges

__all__ = [
    "Ball",
    "Camera",
    "CoilArray",
    "Plant",
    "Platform",
    "Range",
    "Rates",
    "Surface",
    "check_serial_coil_count",
    "field_ranges",
    "from_dict",
    "load",
    "preset_names",
    "replace",
    "to_toml",
]
