"""Vision: camera model and calibration, ball detection and tracking, ray cast onto the surface, renderer."""

from .camera import CameraModel, polygon_centroid
from .raycast import (
    apply_homography,
    cast_to_plane,
    cast_to_surface,
    intersect_profile,
    plane_homography,
    thesis_rim_correction,
)

__all__ = [
    "CameraModel",
    "apply_homography",
    "cast_to_plane",
    "cast_to_surface",
    "intersect_profile",
    "plane_homography",
    "polygon_centroid",
    "thesis_rim_correction",
]
