"""The thesis's ball detector (§4.1, after its reference [11]), with a sub-pixel peak.

Every pixel is classified by hue and saturation thresholds (:class:`ColorClass`); the binary
image is summed along rows and along columns; each of the two 1-D signals is correlated with
the *secant-length mask* of a circle of the ball's pixel radius R,

    m(k) = 2 sqrt(R^2 - k^2),  k = -R..R

(the number of the circle's pixels in row or column k), and the ball centre is where the
correlations peak. A parabola through the peak and its two neighbours gives the sub-pixel
position. One ball per colour; touching balls of one colour merge (use :class:`BallTracker`).
Its error grows with false positives along the cross through the ball and with holes
(specular highlights), which the thesis notes too.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from .colors import ColorClass, color_classes
from .tracking import Detection


def secant_mask(radius: float) -> NDArray[np.float64]:
    """Secant lengths 2 sqrt(R^2 - k^2) for integer k in [-ceil(R), ceil(R)]."""
    half = int(np.ceil(radius))
    k = np.arange(-half, half + 1, dtype=float)
    return 2.0 * np.sqrt(np.clip(radius**2 - k**2, 0.0, None))


def _peak(signal: NDArray[np.float64], mask: NDArray[np.float64]) -> tuple[float, float]:
    correlation = np.correlate(signal, mask, mode="same")
    i = int(np.argmax(correlation))
    peak = float(correlation[i])
    if 0 < i < len(correlation) - 1:
        left, right = correlation[i - 1], correlation[i + 1]
        curvature = left - 2 * peak + right
        offset = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
        return i + float(np.clip(offset, -0.5, 0.5)), peak
    return float(i), peak


def thesis_detect(
    image: NDArray[np.uint8],
    colors: list[str] | tuple[str, ...] | None = ("blue",),
    radius: float = 31.0,
    *,
    preset: str = "default",
    classes: list[ColorClass] | None = None,
    min_area: float = 0.2,
) -> list[Detection]:
    """Detect one ball per colour in a BGR frame with the thesis algorithm.

    Parameters
    ----------
    image : (H, W, 3) uint8
    colors : colour names (ignored when ``classes`` is given).
    radius : ball radius in pixels (the mask size).
    preset : colour threshold preset.
    classes : explicit colour classes (e.g. with thresholds under evaluation).
    min_area : fewer classified pixels than this fraction of the ball's area = no ball.

    Returns
    -------
    list of Detection
        ``quality`` is the peak correlation relative to that of a perfect disc (mean of the
        row and column ratios, capped at 1).
    """
    classes = classes if classes is not None else color_classes(colors, preset)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    mask = secant_mask(radius)
    ideal = float(np.sum(mask * mask))
    detections = []
    for cls in classes:
        binary = cls.mask(hsv)
        columns = cv2.reduce(binary, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel() / 255.0
        if columns.sum() < min_area * np.pi * radius**2:
            continue
        rows = cv2.reduce(binary, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel() / 255.0
        u, peak_u = _peak(columns, mask)
        v, peak_v = _peak(rows, mask)
        quality = min(1.0, 0.5 * (peak_u + peak_v) / ideal)
        detections.append(Detection(cls.name, u, v, float(radius), quality))
    return detections
