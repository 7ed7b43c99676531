"""Full-frame search for candidate balls on a coarse grid of the frame.

Every ``factor``-th pixel (the factor keeps a ball >= 5 px in radius and the grid ~160 px wide) is
classified for all colours at once by one look-up in a 32^3 bit table built from the classes'
hue/saturation/value thresholds (:mod:`magman.vision.colors`). Each class mask is split into
connected components, labelled only inside the bounding box of its set pixels. Components are
rejected by area and roundness; a component whose area is k times a ball's (k >= 2: touching
balls of one colour) is split into k seeds by k-means on its pixel coordinates. The seeds are
only good to a grid cell or two; :mod:`magman.vision.refine` finds the balls' edges from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from .colors import LUT_BITS, LUT_SHIFT, ColorClass, class_lut


@dataclass
class CoarseBlob:
    """A candidate ball: colour, full-resolution seed (px) for the refinement, expected image radius (px)."""

    color: str
    u: float
    v: float
    radius: float


@numba.njit(cache=True)
def classify_grid(image, factor, class_bits, classes):
    """Coarse classification on every ``factor``-th pixel.

    ``class_bits`` (32, 32, 32) has bit c set where class c accepts the colour cell (one look-up
    per pixel for all classes). Returns (C, H // factor, W // factor) masks (0/255) and (C, 4)
    bounding boxes (x_min, y_min, x_max, y_max) of each mask's set pixels, (-1, -1, -2, -2) when
    empty, so the connected components need only label the part of the grid that has any.
    """
    height = image.shape[0] // factor
    width = image.shape[1] // factor
    masks = np.zeros((classes, height, width), dtype=np.uint8)
    boxes = np.empty((classes, 4), dtype=np.int64)
    boxes[:, 0] = width
    boxes[:, 1] = height
    boxes[:, 2] = -1
    boxes[:, 3] = -1
    offset = factor // 2
    for j in range(height):
        y = j * factor + offset
        for i in range(width):
            x = i * factor + offset
            bits = class_bits[image[y, x, 0] >> LUT_SHIFT, image[y, x, 1] >> LUT_SHIFT, image[y, x, 2] >> LUT_SHIFT]
            if bits == 0:
                continue
            for c in range(classes):
                if bits & (1 << c):
                    masks[c, j, i] = 255
                    boxes[c, 0] = min(boxes[c, 0], i)
                    boxes[c, 1] = min(boxes[c, 1], j)
                    boxes[c, 2] = max(boxes[c, 2], i)
                    boxes[c, 3] = max(boxes[c, 3], j)
    for c in range(classes):
        if boxes[c, 2] < 0:
            boxes[c, 0] = boxes[c, 1] = -1
            boxes[c, 2] = boxes[c, 3] = -2
    return masks, boxes


@lru_cache(maxsize=64)
def _class_bits(classes: tuple[ColorClass, ...]) -> NDArray[np.uint32]:
    """(32, 32, 32) table with bit c set where ``classes[c]`` accepts the colour cell."""
    if len(classes) > 32:
        raise ValueError(f"{len(classes)} colour classes: at most 32")
    bits = np.zeros((2**LUT_BITS,) * 3, dtype=np.uint32)
    for index, cls in enumerate(classes):
        bits |= class_lut(cls).astype(np.uint32) << np.uint32(index)
    return bits


def shrink_factor(width: int, expected_radius: float) -> int:
    """Integer shrink keeping a ball at least ~5 px in radius and the frame around 160 px wide."""
    by_width = max(1, round(width / 160))
    by_radius = max(1, int(expected_radius / 5))
    return int(max(1, min(by_width, by_radius)))


def coarse_blobs(
    image: NDArray[np.uint8],
    classes: list[ColorClass],
    expected_radius: float,
    counts: dict[str, int] | None = None,
    *,
    factor: int | None = None,
    min_area_ratio: float = 0.2,
    min_roundness: float = 0.45,
) -> list[CoarseBlob]:
    """Candidate balls on a shrunk frame: colour classes, connected components, area and roundness checks.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR frame.
    classes : colour classes to look for.
    expected_radius : image radius of a ball (px, full resolution).
    counts : at most this many balls of each colour (default: 1 each). A component of k ball
        areas (k <= count) is split into k seeds by k-means.
    factor : shrink factor (default from the frame width and the ball size).
    min_area_ratio, min_roundness : a component smaller than min_area_ratio ball areas, or
        filling less than min_roundness of the circle spanning its bounding box (a component
        cut by the frame border is measured against its visible part), is rejected.
    """
    height, width = image.shape[:2]
    factor = factor or shrink_factor(width, expected_radius)
    offset = factor // 2  # grid cell i samples the full-resolution pixel i * factor + offset
    image = np.ascontiguousarray(image)
    masks, boxes = classify_grid(image, factor, _class_bits(tuple(classes)), len(classes))
    small_shape = masks.shape[1:]
    radius_small = expected_radius / factor
    ball_area = np.pi * radius_small**2
    blobs: list[CoarseBlob] = []
    for index, cls in enumerate(classes):
        wanted = 1 if counts is None else counts.get(cls.name, 0)
        x_min, y_min, x_max, y_max = (int(value) for value in boxes[index])
        if wanted <= 0 or x_max < 0:
            continue
        # Label only the bounding box of the set pixels (BBDT: ~3x faster than OpenCV's default here).
        crop = masks[index, y_min : y_max + 1, x_min : x_max + 1]
        n, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(crop, 8, cv2.CV_32S, cv2.CCL_BBDT)
        found: list[tuple[float, CoarseBlob]] = []
        for label in range(1, n):
            x, y, w, h, area = stats[label]
            if area < min_area_ratio * ball_area:
                continue
            x, y = x + x_min, y + y_min
            at_border = x == 0 or y == 0 or x + w >= small_shape[1] or y + h >= small_shape[0]
            balls_in_blob = max(1, int(np.floor(area / ball_area + 0.35)))
            if balls_in_blob == 1 and not at_border:
                roundness = area / (np.pi * (max(w, h) / 2) ** 2)
                if roundness < min_roundness:
                    continue
            k = min(balls_in_blob, wanted)
            if k == 1:
                centres = centroids[label][None, :] + (x_min, y_min)
            else:
                # Touching balls of one colour: split the component into k seeds.
                ys, xs = np.nonzero(labels[y - y_min : y - y_min + h, x - x_min : x - x_min + w] == label)
                points = np.column_stack([xs + x, ys + y]).astype(np.float32)
                criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 0.05)
                _, _, centres = cv2.kmeans(points, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
            for cu, cv_ in centres:
                blob = CoarseBlob(cls.name, float(cu) * factor + offset, float(cv_) * factor + offset, expected_radius)
                found.append((float(area) / k, blob))
        found.sort(key=lambda item: -item[0])
        blobs.extend(blob for _, blob in found[:wanted])
    return blobs
