"""Automatic annotation and evaluation of detectors (thesis §4.5).

The thesis annotated frames offline with a circular Hough transform on the saturation channel
(Matlab's ``imfindcircles``; here ``cv2.HoughCircles``), where a ball's outline stands out from
the white surface whatever its colour, and used the annotations (or, here, rendered ground
truth) to measure a detector's error and to choose its hue/saturation thresholds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from .colors import ColorClass
from .detection import thesis_detect

Array = NDArray[np.float64]


def saturation_channel(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return cv2.cvtColor(image, cv2.COLOR_BGR2HSV)[:, :, 1]


def hough_annotate(
    image: NDArray[np.uint8],
    radius_range: tuple[float, float],
    *,
    max_circles: int | None = None,
    accumulator_threshold: float = 18.0,
    edge_threshold: float = 120.0,
    blur: int = 5,
) -> Array:
    """Circles (n, 3) = (u, v, radius) px found by ``cv2.HoughCircles`` on the saturation channel.

    Parameters
    ----------
    image : BGR frame.
    radius_range : smallest and largest ball radius (px).
    max_circles : keep the strongest ones only.
    accumulator_threshold, edge_threshold : HoughCircles' param2 and param1 (Canny high threshold).
    blur : median-blur aperture applied to the saturation channel first (0 = none).
    """
    saturation = saturation_channel(image)
    if blur:
        saturation = cv2.medianBlur(saturation, blur)
    low, high = radius_range
    circles = cv2.HoughCircles(
        saturation,
        cv2.HOUGH_GRADIENT,
        dp=1,
        minDist=max(1.0, 1.5 * low),
        param1=edge_threshold,
        param2=accumulator_threshold,
        minRadius=int(np.floor(low)),
        maxRadius=int(np.ceil(high)),
    )
    if circles is None:
        return np.zeros((0, 3))
    circles = circles[0].astype(float)
    return circles[:max_circles] if max_circles else circles


@dataclass
class ErrorStatistics:
    """Errors of detections against references (pixels or metres, whatever the inputs were)."""

    frames: int
    references: int
    matched: int
    missed: int
    false_positives: int
    mean: tuple[float, float]
    mean_abs: float
    rms: float
    p95: float
    max: float

    @property
    def detection_rate(self) -> float:
        return self.matched / self.references if self.references else float("nan")

    def as_dict(self) -> dict:
        values = asdict(self)
        values["detection_rate"] = self.detection_rate
        return values


def match_points(detected: ArrayLike, reference: ArrayLike, max_distance: float) -> list[tuple[int, int]]:
    """Pairs (i_detected, j_reference) by minimum total distance, each closer than ``max_distance``."""
    a = np.asarray(detected, dtype=float).reshape(-1, 2)
    b = np.asarray(reference, dtype=float).reshape(-1, 2)
    if len(a) == 0 or len(b) == 0:
        return []
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
    return [(int(i), int(j)) for i, j in zip(rows, cols) if cost[i, j] <= max_distance]


def error_statistics(
    detected: Sequence[ArrayLike], reference: Sequence[ArrayLike], max_distance: float
) -> tuple[ErrorStatistics, Array]:
    """Statistics of detected minus reference positions over frames; also the (n, 2) error vectors.

    ``detected`` and ``reference`` hold one (k, 2) array per frame.
    """
    errors = []
    total_ref = matched = false_pos = 0
    for det, ref in zip(detected, reference):
        det = np.asarray(det, dtype=float).reshape(-1, 2)
        ref = np.asarray(ref, dtype=float).reshape(-1, 2)
        pairs = match_points(det, ref, max_distance)
        total_ref += len(ref)
        matched += len(pairs)
        false_pos += len(det) - len(pairs)
        errors.extend(det[i] - ref[j] for i, j in pairs)
    vectors = np.array(errors).reshape(-1, 2)
    norms = np.linalg.norm(vectors, axis=-1)
    nan = float("nan")
    stats = ErrorStatistics(
        frames=len(detected),
        references=total_ref,
        matched=matched,
        missed=total_ref - matched,
        false_positives=false_pos,
        mean=tuple(float(x) for x in vectors.mean(axis=0)) if len(vectors) else (nan, nan),
        mean_abs=float(norms.mean()) if len(norms) else nan,
        rms=float(np.sqrt(np.mean(norms**2))) if len(norms) else nan,
        p95=float(np.percentile(norms, 95)) if len(norms) else nan,
        max=float(norms.max()) if len(norms) else nan,
    )
    return stats, vectors


def pick_thresholds(
    frames: Sequence[NDArray[np.uint8]],
    references: Sequence[ArrayLike],
    color: ColorClass,
    radius: float,
    *,
    saturation_grid: Sequence[float] = (40, 60, 80, 100, 120, 140, 160, 180),
    value_grid: Sequence[float] = (20, 40, 60),
    max_distance: float | None = None,
    detector: Callable | None = None,
) -> tuple[ColorClass, list[dict]]:
    """Choose saturation/value thresholds of ``color`` for the thesis detector from annotated frames.

    Every (saturation_min, value_min) pair is scored on the frames: the best finds every
    annotated ball with no false positives and the smallest RMS error (ties: the most permissive
    thresholds, which tolerate dimmer light). Returns the chosen class and the table of scores.

    ``detector(frame, color_class, radius) -> list[Detection]`` may replace the thesis detector.
    """
    max_distance = radius if max_distance is None else max_distance
    detector = detector or (lambda frame, cls, r: thesis_detect(frame, classes=[cls], radius=r))
    table = []
    for s_min in saturation_grid:
        for v_min in value_grid:
            candidate = color.with_thresholds(s_min, v_min)
            found = [[(d.u, d.v) for d in detector(frame, candidate, radius)] for frame in frames]
            stats, _ = error_statistics(found, references, max_distance)
            table.append({"saturation_min": s_min, "value_min": v_min, **stats.as_dict()})

    def score(row):
        rms = row["rms"] if np.isfinite(row["rms"]) else np.inf
        rate = -row["detection_rate"] if np.isfinite(row["detection_rate"]) else 0.0
        return (rate, row["false_positives"], rms, row["saturation_min"])

    best = min(table, key=score)
    return color.with_thresholds(best["saturation_min"], best["value_min"]), table
