"""Vision: camera model and calibration, ball detection and tracking, ray cast onto the surface, renderer."""

from .camera import CameraModel, polygon_centroid
from .coarse import coarse_blobs
from .colors import DEFAULT_COLORS, PRESETS, ColorClass, color_classes
from .locate import BallLocator, Located
from .raycast import (
    apply_homography,
    cast_to_plane,
    cast_to_surface,
    intersect_profile,
    plane_homography,
    thesis_rim_correction,
)
from .refine import refine_balls
from .render import BALL_COLORS_BGR, RenderedFrame, Renderer, render_frame
from .tracking import BallTracker, Detection, detect_balls

__all__ = [
    "BALL_COLORS_BGR",
    "BallLocator",
    "BallTracker",
    "CameraModel",
    "ColorClass",
    "DEFAULT_COLORS",
    "Detection",
    "Located",
    "PRESETS",
    "RenderedFrame",
    "Renderer",
    "apply_homography",
    "cast_to_plane",
    "cast_to_surface",
    "coarse_blobs",
    "color_classes",
    "detect_balls",
    "intersect_profile",
    "plane_homography",
    "polygon_centroid",
    "refine_balls",
    "render_frame",
    "thesis_rim_correction",
]
