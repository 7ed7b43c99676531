"""Platform configuration: validated, immutable TOML-backed descriptions and bundled presets."""

from .loader import from_dict, load, preset_names, replace, to_toml
from .models import Ball, Camera, CoilArray, Plant, Platform, Rates, Surface

__all__ = [
    "Ball",
    "Camera",
    "CoilArray",
    "Plant",
    "Platform",
    "Rates",
    "Surface",
    "from_dict",
    "load",
    "preset_names",
    "replace",
    "to_toml",
]
