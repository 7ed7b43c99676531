"""Surface geometry: meridian profiles, design relations and printable parts."""

from .profiles import (
    ArcRimProfile,
    FlatProfile,
    OffsetProfile,
    ParabolicRimProfile,
    Profile,
    centre_profile,
    support_profile,
)

__all__ = [
    "ArcRimProfile",
    "FlatProfile",
    "OffsetProfile",
    "ParabolicRimProfile",
    "Profile",
    "centre_profile",
    "support_profile",
]

# Design relations and printable parts.
from .design import (  # noqa: E402
    Design,
    angle_from_rim_radius,
    climb_height,
    design_table,
    max_flat_speed,
    rim_height,
    rim_radius_from_angle,
    rim_radius_from_speed,
    slip_limit_angle,
    speed_for_height,
)

# The printable parts need manifold3d and trimesh (seconds to import): loaded on first use only.
_PART_EXPORTS = {
    "PrintReport": "mesh", "print_report": "mesh",
    "LinkSpec": "parts", "Shell": "parts", "ShellSpec": "parts",
    "build_link": "parts", "build_shell": "parts", "export_stl": "parts",
}


def __getattr__(name):
    if name in _PART_EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_PART_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ += [
    "Design",
    "LinkSpec",
    "PrintReport",
    "Shell",
    "ShellSpec",
    "angle_from_rim_radius",
    "build_link",
    "build_shell",
    "climb_height",
    "design_table",
    "export_stl",
    "max_flat_speed",
    "print_report",
    "rim_height",
    "rim_radius_from_angle",
    "rim_radius_from_speed",
    "slip_limit_angle",
    "speed_for_height",
]
