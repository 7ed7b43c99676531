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
