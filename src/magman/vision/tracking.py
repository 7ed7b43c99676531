"""Fast sub-pixel ball detection and window-only tracking.

Pipeline (the aa4cc/raspi-ballpos idea, with a sub-pixel edge fit instead of moments):

1. **Coarse** (full frame, only when a ball is not being tracked): every ``factor``-th pixel
   (a ball keeps >= 5 px of radius, the grid ~160 px of width) is classified per colour by
   hue/saturation/value lookup tables (:mod:`magman.vision.colors`, one numba pass) and each
   class mask is split into connected components. Components are rejected
   by area and roundness; a component whose area is k times a ball's (k >= 2: touching balls
   of one colour) is split into k seeds by k-means on its pixel coordinates.
2. **Refine** (numba, in a window around each seed): the colour membership
   m = chroma (max - min of B, G, R) where the hue matches, else 0, is linear in the ball's
   coverage of a pixel, because mixing a colour with the neutral white surface keeps its hue.
   A few mean-shift steps move the seed into the blob; then rays walk inward from outside the
   ball and the first rise of m above 20 % of the ball's level marks the *outermost* edge, which
   is located to sub-pixel precision as the centroid of m's gradient across it (0.5 px samples,
   bilinear). Taking the outermost edge ignores holes punched by the specular highlight; a ray
   that starts on a ball (a touching neighbour, or the ball running out of the image) has no
   visible edge and is dropped. A circle is fitted to the edge points (algebraic fit, then
   Gauss-Newton on the geometric distance, with outlier rejection by the median absolute
   deviation), twice: 16 rays from the mean-shift point (their coarse threshold crossings
   only), then 32 from the fitted centre (gradient centroids). For a ball cut by the image
   border the silhouette cone is fitted to the edge rays instead (:func:`fit_cone`), since a
   circle fit of part of an ellipse is biased.
3. **Track**: while a ball is found, the next frame is only searched in a window around its
   constant-velocity prediction.

Each detection carries a quality in [0, 1]: the fraction of rays that found the edge times
exp(-(rms / 0.5 px)^2), rms the residual of the circle fit once its second harmonic (the
elliptical image of a sphere off the optical axis) is removed. The returned centre is the
centroid of the ball's image (a circle fit of the silhouette ellipse), to be turned into a world
centre by :func:`magman.vision.cast_to_surface` with ``ball_radius`` (perspective correction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from magman.geometry.profiles import Profile

from .camera import CameraModel
from .colors import LUT_BITS, ColorClass, class_lut, color_classes, hue_lut
from .raycast import cast_to_surface

Array = NDArray[np.float64]

RAYS = 32
RESULT_FIELDS = 7  # u, v, radius, quality, edge count, rms, rays cut by the image border


LUT_SHIFT = 8 - LUT_BITS


@numba.njit(cache=True)
def _membership(image, x, y, lut, min_chroma):
    """Chroma (max - min of B, G, R) where the hue table accepts the pixel and chroma >= min_chroma, else 0.

    Integer arithmetic and no branches: the pixels around an edge make a data-dependent branch
    mispredict often, which cost more than the arithmetic (~3x in the refinement).
    """
    b = np.int32(image[y, x, 0])
    g = np.int32(image[y, x, 1])
    r = np.int32(image[y, x, 2])
    chroma = max(b, max(g, r)) - min(b, min(g, r))
    accept = np.int32(lut[b >> LUT_SHIFT, g >> LUT_SHIFT, r >> LUT_SHIFT]) * np.int32(chroma >= min_chroma)
    return float(chroma * accept)


@numba.njit(cache=True)
def _cell(image, x0, y0, i, j, lut, min_chroma):
    """Membership of window cell (i, j) (image pixel (x0 + i, y0 + j)); -1 outside the image.

    Recomputing it (a max, a min and a table look-up) is as cheap as caching it.
    """
    x = x0 + i
    y = y0 + j
    if x < 0 or y < 0 or x >= image.shape[1] or y >= image.shape[0]:
        return -1.0
    return _membership(image, x, y, lut, min_chroma)


@numba.njit(cache=True)
def _sample(size, image, x0, y0, x, y, lut, min_chroma):
    """Bilinear sample of the membership at window coordinates (x, y); -1 outside the window or image."""
    if x < 0.0 or y < 0.0 or x > size - 1.0 or y > size - 1.0:
        return -1.0
    i = min(int(x), size - 2)
    j = min(int(y), size - 2)
    fx = x - i
    fy = y - j
    # The four cells lie in the image iff the first and the last do (one bounds check, not four).
    xi = x0 + i
    yj = y0 + j
    if xi < 0 or yj < 0 or xi + 1 >= image.shape[1] or yj + 1 >= image.shape[0]:
        return -1.0
    a = _membership(image, xi, yj, lut, min_chroma)
    b = _membership(image, xi + 1, yj, lut, min_chroma)
    c = _membership(image, xi, yj + 1, lut, min_chroma)
    d = _membership(image, xi + 1, yj + 1, lut, min_chroma)
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


@numba.njit(cache=True)
def _circle_fit(xs, ys, keep, cx, cy, radius):
    """Algebraic (Kasa) fit, then Gauss-Newton on sum (|p - c| - R)^2, over points with keep."""
    n = 0
    mx = 0.0
    my = 0.0
    for i in range(len(xs)):
        if keep[i]:
            n += 1
            mx += xs[i]
            my += ys[i]
    if n < 3:
        return cx, cy, radius, False
    mx /= n
    my /= n
    suu = suv = svv = suuu = svvv = suvv = svuu = 0.0
    for i in range(len(xs)):
        if keep[i]:
            u = xs[i] - mx
            v = ys[i] - my
            suu += u * u
            suv += u * v
            svv += v * v
            suuu += u * u * u
            svvv += v * v * v
            suvv += u * v * v
            svuu += v * u * u
    det = suu * svv - suv * suv
    if abs(det) < 1e-12:
        return cx, cy, radius, False
    rhs1 = 0.5 * (suuu + suvv)
    rhs2 = 0.5 * (svvv + svuu)
    uc = (rhs1 * svv - rhs2 * suv) / det
    vc = (rhs2 * suu - rhs1 * suv) / det
    cx = uc + mx
    cy = vc + my
    radius = np.sqrt(uc * uc + vc * vc + (suu + svv) / n)
    for _ in range(3):
        # Normal equations of the geometric residual d_i = |p_i - c| - R.
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        b0 = b1 = b2 = 0.0
        for i in range(len(xs)):
            if keep[i]:
                dx = cx - xs[i]
                dy = cy - ys[i]
                dist = np.sqrt(dx * dx + dy * dy)
                if dist < 1e-9:
                    continue
                jx = dx / dist
                jy = dy / dist
                res = dist - radius
                a00 += jx * jx
                a01 += jx * jy
                a02 -= jx
                a11 += jy * jy
                a12 -= jy
                a22 += 1.0
                b0 -= jx * res
                b1 -= jy * res
                b2 += res
        # Solve the symmetric 3x3 system by Cramer's rule: LAPACK through numba costs ~10 us a call.
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        if abs(det) < 1e-12:
            break
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        cx += (c00 * b0 + c01 * b1 + c02 * b2) / det
        cy += (c01 * b0 + c11 * b1 + c12 * b2) / det
        radius += (c02 * b0 + c12 * b1 + c22 * b2) / det
    return cx, cy, radius, True


@numba.njit(cache=True)
def _shape_rms(xs, ys, keep, cx, cy, radius, residuals):
    """RMS of the edge points' radial residuals about the circle once their second harmonic is removed.

    Off the optical axis a sphere's image is an ellipse, whose radial deviation from the fitted
    circle is (to first order) a cos 2 theta + b sin 2 theta: up to ~0.6 px for a 62 px ball on the
    rim. That is geometry, not a bad edge, so the quality must not count it; the centre is not
    moved by it (the circle fit of a symmetric ellipse outline has the ellipse's centre).
    """
    n = 0
    scc = scs = sss = sdc = sds = 0.0
    for k in range(len(xs)):
        if keep[k]:
            dx = xs[k] - cx
            dy = ys[k] - cy
            dist = np.sqrt(dx * dx + dy * dy)
            d = dist - radius
            # cos 2 theta and sin 2 theta from the direction, without trigonometric calls.
            c2 = (dx * dx - dy * dy) / max(dist * dist, 1e-12)
            s2 = 2.0 * dx * dy / max(dist * dist, 1e-12)
            residuals[n] = d
            scc += c2 * c2
            scs += c2 * s2
            sss += s2 * s2
            sdc += d * c2
            sds += d * s2
            n += 1
    if n == 0:
        return 0.0
    det = scc * sss - scs * scs
    a = b = 0.0
    if n >= 5 and det > 1e-9 * n * n:
        a = (sdc * sss - sds * scs) / det
        b = (sds * scc - sdc * scs) / det
    total = 0.0
    m = 0
    for k in range(len(xs)):
        if keep[k]:
            dx = xs[k] - cx
            dy = ys[k] - cy
            dist2 = max(dx * dx + dy * dy, 1e-12)
            e = residuals[m] - a * (dx * dx - dy * dy) / dist2 - b * 2.0 * dx * dy / dist2
            total += e * e
            m += 1
    return np.sqrt(total / n)


@numba.njit(cache=True)
def _refine_one(image, u0, v0, expected_radius, search, lut, min_chroma, rays, out, edges):
    """Refine one ball near (u0, v0); writes the RESULT_FIELDS into ``out``, edge points into ``edges``."""
    out[:] = np.nan
    out[3] = 0.0
    out[4] = 0.0
    out[6] = 0.0
    edges[:] = np.nan
    half = int(np.ceil(1.45 * expected_radius + search + 3.0))
    x0 = int(np.floor(u0)) - half
    y0 = int(np.floor(v0)) - half
    size = 2 * half + 2
    # Mean shift on the membership, on a sparse grid (only a start point is needed).
    cx = u0 - x0
    cy = v0 - y0
    for iteration in range(2):
        reach = expected_radius + search if iteration == 0 else expected_radius
        reach2 = reach * reach
        stride = max(2, int(expected_radius / 6))  # ~6 samples across the radius place the first scan well enough
        sw = sx = sy = 0.0
        for j in range(max(0, int(cy - reach)), min(size, int(cy + reach) + 2), stride):
            for i in range(max(0, int(cx - reach)), min(size, int(cx + reach) + 2), stride):
                if (i - cx) ** 2 + (j - cy) ** 2 <= reach2:
                    m = _cell(image, x0, y0, i, j, lut, min_chroma)
                    if m > 0.0:
                        sw += m
                        sx += m * i
                        sy += m * j
        if sw <= 0.0:
            return
        cx = sx / sw
        cy = sy / sw
    # Typical membership inside the ball (holes ignored), for the coarse edge threshold.
    level = 0.0
    count = 0
    inner = 0.6 * expected_radius
    stride = max(2, int(expected_radius / 8))
    for j in range(max(0, int(cy - inner)), min(size, int(cy + inner) + 2), stride):
        for i in range(max(0, int(cx - inner)), min(size, int(cx + inner) + 2), stride):
            if (i - cx) ** 2 + (j - cy) ** 2 <= inner * inner:
                m = _cell(image, x0, y0, i, j, lut, min_chroma)
                if m > 0.0:
                    level += m
                    count += 1
    if count == 0:
        return
    level /= count
    coarse = max(0.2 * level, 2.0 * min_chroma)

    fine = 0.5  # px between samples across an edge
    # The walk to the edge takes steps growing with the ball (1.5 px for a 31 px ball); the fine
    # window then spans one step plus 0.5 px outside the hit to 4 px inside it.
    coarse_step = max(1.5, expected_radius / 25.0)
    window = int((coarse_step + 4.5) / fine) + 1
    xs = np.empty(rays)
    ys = np.empty(rays)
    keep = np.zeros(rays, dtype=np.bool_)
    residuals = np.empty(rays)
    values = np.empty(window)
    radius = expected_radius
    rms = 0.0
    used = 0
    cut = 0
    for scan in range(2):
        cut = 0
        # Walk each ray inward from outside the ball in coarse steps: the first rise above the coarse
        # threshold is the outermost edge, so holes inside the ball never matter. The second scan
        # starts from the fitted centre and radius and has less ground to cover.
        outer_r = 1.4 * expected_radius + 2.0 if scan == 0 else radius + 4.0
        inner_r = 0.35 * expected_radius if scan == 0 else 0.6 * radius
        steps = int((outer_r - inner_r) / coarse_step) + 1
        # The first scan only has to find the centre to ~1 px: every second ray will do.
        ray_step = 2 if scan == 0 and rays >= 24 else 1
        for k in range(rays):
            keep[k] = False
            if k % ray_step:
                continue
            angle = 2.0 * np.pi * k / rays
            c = np.cos(angle)
            s = np.sin(angle)
            seen_valid = False
            hit_r = -1.0
            value = previous = 0.0
            for q in range(steps):
                rr = outer_r - q * coarse_step
                value = _sample(size, image, x0, y0, cx + rr * c, cy + rr * s, lut, min_chroma)
                if value < 0.0:
                    if seen_valid:
                        break  # left the image again inside the ray: give up on it
                    continue
                if value >= coarse:
                    if not seen_valid:
                        if q > 0:
                            cut += 1  # the ball continues beyond the image border
                        break  # the ray starts on a ball (touching neighbour or image border)
                    hit_r = rr
                    break
                seen_valid = True
                previous = value
            if hit_r < 0.0:
                continue
            if scan == 0:
                # The first scan only places the second one's rays (to ~0.5 px): the threshold
                # crossing between the last two coarse samples will do, without the fine window.
                rr = hit_r + coarse_step * (value - coarse) / max(value - previous, 1e-9)
                xs[k] = cx + rr * c
                ys[k] = cy + rr * s
                keep[k] = True
                continue
            # Fine samples across the edge, outside to inside (the half-level edge lies inward of
            # the coarse hit at 20 %, so the window reaches further in than out).
            start = hit_r + coarse_step + 0.5
            bad = False
            for q in range(window):
                rr = start - q * fine
                values[q] = _sample(size, image, x0, y0, cx + rr * c, cy + rr * s, lut, min_chroma)
                if values[q] < 0.0:
                    bad = True
                    break
            if bad:
                continue
            # The edge is the centroid of the inward rise of m (its gradient), in a window that is
            # re-centred on it: unlike a mid-level crossing it does not depend on how bright the
            # shaded ball is just inside its outline.
            found = (coarse_step + 1.0) / fine  # start 0.5 px inside the coarse hit
            for _ in range(3):
                lo = max(int(found - 4.0), 0)
                hi = min(int(found + 5.0), window - 1)
                weight = 0.0
                moment = 0.0
                for q in range(lo, hi):
                    rise = values[q + 1] - values[q]
                    if rise > 0.0:
                        weight += rise
                        moment += rise * (q + 0.5)
                if weight <= 0.0:
                    found = -1.0
                    break
                found = moment / weight
            if found < 0.0:
                continue
            rr = start - found * fine
            xs[k] = cx + rr * c
            ys[k] = cy + rr * s
            keep[k] = True
        fx, fy, fr, ok = _circle_fit(xs, ys, keep, cx, cy, radius)
        if not ok:
            return
        # Reject outliers (touching ball, highlight on the rim) by the median absolute deviation.
        for _ in range(3):
            n = 0
            for k in range(rays):
                if keep[k]:
                    residuals[n] = abs(np.sqrt((xs[k] - fx) ** 2 + (ys[k] - fy) ** 2) - fr)
                    n += 1
            if n < 3:
                return
            mad = np.median(residuals[:n])
            limit = max(4.0 * 1.4826 * mad, 0.35)
            changed = False
            for k in range(rays):
                if keep[k] and abs(np.sqrt((xs[k] - fx) ** 2 + (ys[k] - fy) ** 2) - fr) > limit:
                    keep[k] = False
                    changed = True
            if not changed:
                break
            fx, fy, fr, ok = _circle_fit(xs, ys, keep, fx, fy, fr)
            if not ok:
                return
        cx, cy, radius = fx, fy, fr
        if radius < 0.5 * expected_radius or radius > 1.6 * expected_radius:
            return
        used = 0
        for k in range(rays):
            if keep[k]:
                used += 1
        rms = _shape_rms(xs, ys, keep, cx, cy, radius, residuals)
    if used < max(8, rays // 4) or radius < 0.6 * expected_radius or radius > 1.5 * expected_radius:
        return
    out[0] = cx + x0
    out[1] = cy + y0
    out[2] = radius
    out[3] = (used / rays) * np.exp(-((rms / 0.5) ** 2))
    out[4] = used
    out[5] = rms
    out[6] = cut
    for k in range(rays):
        if keep[k]:
            edges[k, 0] = xs[k] + x0
            edges[k, 1] = ys[k] + y0


@numba.njit(cache=True)
def refine_balls(image, seeds, expected_radii, search, luts, lut_index, min_chroma, rays=RAYS):
    """Sub-pixel refinement of several balls, one per row of ``seeds`` (B, 2).

    Returns (B, 7) results and (B, rays, 2) edge points (NaN where rejected). Result columns:
    u, v, radius (px), quality, edge points used, fit rms (px, about the circle plus its second
    harmonic: see :func:`_shape_rms`), rays cut by the image border; NaN
    position when the ball was not found near its seed. ``luts`` (C, 32, 32, 32) are hue tables
    (:func:`magman.vision.colors.hue_lut`), ``lut_index`` (B,) picks each ball's table.
    """
    result = np.empty((seeds.shape[0], RESULT_FIELDS))
    edges = np.empty((seeds.shape[0], rays, 2))
    for b in range(seeds.shape[0]):
        _refine_one(
            image, seeds[b, 0], seeds[b, 1], expected_radii[b], search[b], luts[lut_index[b]], min_chroma, rays, result[b], edges[b]
        )
    return result, edges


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


@dataclass
class Detection:
    """One ball found in a frame: image centroid (px), radius (px), quality, optional world centre (m)."""

    color: str
    u: float
    v: float
    radius: float
    quality: float
    world: Array | None = None
    track: int = -1

    def as_dict(self) -> dict:
        x, y, z = (float("nan"),) * 3 if self.world is None else (float(c) for c in self.world)
        return {"color": self.color, "u": self.u, "v": self.v, "x": x, "y": y, "z": z, "radius": self.radius, "quality": self.quality}


@dataclass
class CoarseBlob:
    color: str
    u: float
    v: float
    radius: float


@lru_cache(maxsize=64)
def _class_bits(classes: tuple[ColorClass, ...]) -> NDArray[np.uint32]:
    """(32, 32, 32) table with bit c set where ``classes[c]`` accepts the colour cell."""
    if len(classes) > 32:
        raise ValueError(f"{len(classes)} colour classes: at most 32")
    bits = np.zeros((2**LUT_BITS,) * 3, dtype=np.uint32)
    for index, cls in enumerate(classes):
        bits |= class_lut(cls).astype(np.uint32) << np.uint32(index)
    return bits


@lru_cache(maxsize=64)
def _hue_luts(classes: tuple[ColorClass, ...]) -> NDArray[np.uint8]:
    return np.stack([hue_lut(c) for c in classes])


def _shrink_factor(width: int, expected_radius: float) -> int:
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
    factor = factor or _shrink_factor(width, expected_radius)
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
                # Grid cell i samples the full-resolution pixel i * factor + factor // 2.
                blob = CoarseBlob(cls.name, float(cu) * factor + factor // 2, float(cv_) * factor + factor // 2, expected_radius)
                found.append((float(area) / k, blob))
        found.sort(key=lambda item: -item[0])
        blobs.extend(blob for _, blob in found[:wanted])
    return blobs


@dataclass
class _Track:
    color: str
    u: float
    v: float
    radius: float
    du: float = 0.0
    dv: float = 0.0
    found: bool = False
    ident: int = 0


@dataclass
class BallTracker:
    """Detects and tracks balls of given colours in frames; optionally maps them to world centres.

    Parameters
    ----------
    colors : list of str
        One entry per ball (repeat a colour for several balls of one colour), e.g.
        ``["blue"]`` or ``["green", "green"]``.
    expected_radius : float, optional
        Image radius of a ball (px). Default: from ``camera`` and ``ball_radius`` at the world origin.
    camera : CameraModel, optional
    profile : Profile, optional
        Centre surface; with ``camera`` each detection also gets its world centre.
    ball_radius : float
        Ball radius (m), for the expected image radius and the perspective correction.
    preset : str
        Colour threshold preset (:data:`magman.vision.colors.PRESETS`).
    min_quality : float
        Detections below this quality are dropped.
    min_chroma : float
        Smallest chroma (max - min of B, G, R) whose hue is trusted in the refinement.
    search : float
        Extra search radius (px) around a track's prediction.
    """

    colors: list[str]
    expected_radius: float | None = None
    camera: CameraModel | None = None
    profile: Profile | None = None
    ball_radius: float = 0.015
    preset: str = "default"
    min_quality: float = 0.2
    min_chroma: float = 12.0
    search: float = 10.0
    classes: dict[str, ColorClass] = field(init=False)
    tracks: list[_Track] = field(init=False)

    def __post_init__(self):
        self.colors = list(self.colors)
        self.classes = {c.name: c for c in color_classes(sorted(set(self.colors)), self.preset)}
        if self.expected_radius is None:
            if self.camera is None:
                raise ValueError("expected_radius or camera is needed")
            self.expected_radius = float(self.camera.sphere_pixel_radius(np.zeros(3), self.ball_radius))
        self.tracks = [_Track(c, np.nan, np.nan, self.expected_radius, ident=i) for i, c in enumerate(self.colors)]
        self._class_order = tuple(self.classes.values())
        self._lut_of = {c.name: i for i, c in enumerate(self._class_order)}
        self._luts = _hue_luts(self._class_order)

    def reset(self) -> None:
        for track in self.tracks:
            track.found = False
            track.du = track.dv = 0.0

    def _refine(self, image, seeds: Array, radii: Array, search: Array, colors: list[str]) -> Array:
        image = np.ascontiguousarray(image)
        index = np.array([self._lut_of[c] for c in colors], dtype=np.int64)
        result, edges = refine_balls(image, seeds, radii, search, self._luts, index, self.min_chroma)
        if self.camera is not None:
            # A ball cut by the image border shows only part of its (elliptical) outline, where a
            # circle fit is biased by up to a pixel: fit the silhouette cone to the edge rays instead.
            for b in np.flatnonzero(result[:, 6] > 0):
                if np.isfinite(result[b, 0]):
                    points = edges[b]
                    centroid = silhouette_centroid(self.camera, points[np.isfinite(points[:, 0])])
                    if centroid is not None:
                        result[b, 0], result[b, 1] = centroid
        return result

    def _world(self, detections: list[Detection]) -> None:
        if self.camera is None or self.profile is None or not detections:
            return
        pixels = np.array([[d.u, d.v] for d in detections])
        centres = cast_to_surface(self.camera, pixels, self.profile, ball_radius=self.ball_radius)
        for d, c in zip(detections, centres):
            d.world = c
        return centres

    def detect(self, image: NDArray[np.uint8]) -> list[Detection]:
        """Full-frame detection, no tracking state used or changed."""
        counts: dict[str, int] = {}
        for c in self.colors:
            counts[c] = counts.get(c, 0) + 1
        blobs = coarse_blobs(image, list(self.classes.values()), self.expected_radius, counts)
        detections = self._refine_blobs(image, blobs)
        self._world(detections)
        return detections

    def _refine_blobs(self, image, blobs: list[CoarseBlob]) -> list[Detection]:
        if not blobs:
            return []
        seeds = np.array([[b.u, b.v] for b in blobs])
        radii = np.full(len(blobs), float(self.expected_radius))
        factor = _shrink_factor(image.shape[1], self.expected_radius)
        search = np.full(len(blobs), 2.0 * factor + 2.0)
        result = self._refine(image, seeds, radii, search, [b.color for b in blobs])
        detections = [
            Detection(b.color, float(r[0]), float(r[1]), float(r[2]), float(r[3]))
            for b, r in zip(blobs, result)
            if np.isfinite(r[0]) and r[3] >= self.min_quality
        ]
        return _unique(detections, 0.8 * self.expected_radius)

    def update(self, image: NDArray[np.uint8], t: float | None = None) -> list[Detection]:
        """Track in a window around each found ball; run the full-frame search for lost balls.

        Returns the detections of this frame (at most one per configured ball), with
        ``track`` set to the ball's index in ``colors``.
        """
        found_tracks = [tr for tr in self.tracks if tr.found]
        detections: list[Detection] = []
        if found_tracks:
            seeds = np.array([[tr.u + tr.du, tr.v + tr.dv] for tr in found_tracks])
            radii = np.array([tr.radius for tr in found_tracks])
            search = np.array([self.search + 0.5 * math.hypot(tr.du, tr.dv) for tr in found_tracks])
            result = self._refine(image, seeds, radii, search, [tr.color for tr in found_tracks])
            # Plain floats from here: per-element numpy scalars cost more than the refinement of a ball.
            for tr, (u, v, radius, quality, *_) in zip(found_tracks, result.tolist()):
                if math.isfinite(u) and quality >= self.min_quality:
                    tr.du, tr.dv = u - tr.u, v - tr.v
                    tr.u, tr.v, tr.radius = u, v, radius
                else:
                    tr.found = False
            _drop_duplicate_tracks(self.tracks, 0.8 * self.expected_radius)
            # A track dropped as a duplicate reports nothing (the ball is reported by the other one).
            detections = [
                Detection(tr.color, tr.u, tr.v, tr.radius, quality, track=tr.ident)
                for tr, quality in zip(found_tracks, result[:, 3].tolist())
                if tr.found
            ]
        lost = [tr for tr in self.tracks if not tr.found]
        if lost:
            counts: dict[str, int] = {}
            for tr in lost:
                counts[tr.color] = counts.get(tr.color, 0) + 1
            blobs = coarse_blobs(image, [self.classes[c] for c in counts], self.expected_radius, counts)
            fresh = self._refine_blobs(image, blobs)
            taken = [(d.u, d.v) for d in detections]
            for d in fresh:
                if any(np.hypot(d.u - u, d.v - v) < 0.8 * self.expected_radius for u, v in taken):
                    continue
                candidates = [tr for tr in lost if tr.color == d.color and not tr.found]
                if not candidates:
                    continue
                # Re-acquire the lost track of this colour that was last seen nearest.
                def distance(tr, d=d):
                    return np.hypot(tr.u - d.u, tr.v - d.v) if np.isfinite(tr.u) else 0.0

                tr = min(candidates, key=distance)
                tr.u, tr.v, tr.radius, tr.du, tr.dv, tr.found = d.u, d.v, d.radius, 0.0, 0.0, True
                d.track = tr.ident
                detections.append(d)
                taken.append((d.u, d.v))
        detections.sort(key=lambda d: d.track)
        self._world(detections)
        return detections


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


def _unique(detections: list[Detection], min_distance: float) -> list[Detection]:
    """Drop detections that converged onto the same ball (keep the better one)."""
    kept: list[Detection] = []
    for d in sorted(detections, key=lambda d: -d.quality):
        if all(np.hypot(d.u - k.u, d.v - k.v) >= min_distance for k in kept):
            kept.append(d)
    return kept


def _drop_duplicate_tracks(tracks: list[_Track], min_distance: float) -> None:
    alive = [tr for tr in tracks if tr.found]
    for i, a in enumerate(alive):
        for b in alive[i + 1 :]:
            if a.found and b.found and math.hypot(a.u - b.u, a.v - b.v) < min_distance:
                b.found = False


def detect_balls(
    image: NDArray[np.uint8],
    colors: list[str] | None = None,
    *,
    max_balls: int | None = None,
    expected_radius: float | None = None,
    camera: CameraModel | None = None,
    profile: Profile | None = None,
    ball_radius: float = 0.015,
    preset: str = "default",
) -> list[Detection]:
    """Full-frame detection of balls (the ``magman vision detect`` command).

    With ``colors`` None every default colour is searched, up to ``max_balls`` balls in all
    (default 4) and up to ``max_balls`` of any one colour; the best ``max_balls`` detections by
    quality are returned.
    """
    max_balls = 4 if max_balls is None else int(max_balls)
    names = colors if colors is not None else [c.name for c in color_classes(None, preset)]
    if colors is None:
        per_colour = [name for name in names for _ in range(max_balls)]
    else:
        per_colour = list(colors)
    tracker = BallTracker(per_colour, expected_radius, camera, profile, ball_radius, preset)
    detections = tracker.detect(image)
    detections.sort(key=lambda d: -d.quality)
    return detections[:max_balls] if colors is None else detections
