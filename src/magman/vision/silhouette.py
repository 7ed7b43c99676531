"""Image centroid of a ball from the viewing rays through its outline (the silhouette cone).

The outline of a sphere seen off the optical axis is an ellipse, and a ball cut by the image
border shows only part of it: a circle fitted to such an arc is biased by up to a pixel. The
rays through the outline, however, form a circular cone about the ray to the sphere's centre
whatever part of it is visible, and fitting that cone is a linear problem. The tracker uses this
for balls cut by the image border, whose edge points :func:`magman.vision.refine_balls` returns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .camera import CameraModel

Array = NDArray[np.float64]


def fit_cone(directions: Array) -> tuple[Array, float] | None:
    """Axis (3,) and half-angle of the circular cone through unit ``directions`` (n, 3).

    The silhouette of a sphere is such a cone about the ray to its centre: d . a = cos(alpha)
    for every edge ray d. With w = a / cos(alpha) this is the linear least-squares problem
    D w = 1, exact for any part of the outline (unlike a circle fit in the image, where the
    outline is an ellipse). Two passes; the second drops rays more than 4 MADs off.
    """
    d = np.asarray(directions, dtype=float)
    keep = np.ones(len(d), dtype=bool)
    for _ in range(2):
        if keep.sum() < 5:
            return None
        w, *_ = np.linalg.lstsq(d[keep], np.ones(keep.sum()), rcond=None)
        norm = np.linalg.norm(w)
        axis, cos_alpha = w / norm, 1.0 / norm
        residual = np.abs(d @ axis - cos_alpha)
        mad = np.median(residual[keep])
        keep = residual <= max(4 * 1.4826 * mad, 1e-7)
    return axis, float(np.arccos(np.clip(cos_alpha, -1.0, 1.0)))


def silhouette_centroid(camera: CameraModel, edge_pixels: Array) -> Array | None:
    """Image centroid (2,) of the sphere whose outline passes through ``edge_pixels`` (n, 2), from its cone."""
    _, directions = camera.rays(edge_pixels)
    cone = fit_cone(directions)
    if cone is None:
        return None
    axis, alpha = cone
    # Any sphere inscribed in the cone has the same outline: take unit distance.
    centre = camera.centre + axis
    return camera.sphere_image_centre(centre, float(np.sin(alpha)))
