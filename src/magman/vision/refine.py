"""Sub-pixel refinement of a ball in a window around a seed (numba).

The colour membership m = chroma (max - min of B, G, R) where the hue matches, else 0, is linear
in the ball's coverage of a pixel, because mixing a colour with the neutral white surface keeps
its hue. A few mean-shift steps move the seed into the blob; then rays walk inward from outside
the ball and the first rise of m above 20 % of the ball's level marks the *outermost* edge, which
is located to sub-pixel precision as the centroid of m's gradient across it (0.5 px samples,
bilinear). Taking the outermost edge ignores holes punched by the specular highlight; a ray that
starts on a ball (a touching neighbour, or the ball running out of the image) has no visible edge
and is dropped. A circle is fitted to the edge points (algebraic fit, then Gauss-Newton on the
geometric distance, with outlier rejection by the median absolute deviation), twice: 16 rays from
the mean-shift point (their coarse threshold crossings only), then 32 from the fitted centre
(gradient centroids). The edge points are returned too, so that a ball cut by the image border
can be re-fitted by its silhouette cone (:mod:`magman.vision.silhouette`).

Each result carries a quality in [0, 1]: the fraction of rays that found the edge times
exp(-(rms / 0.5 px)^2), rms the residual of the circle fit once its second harmonic (the
elliptical image of a sphere off the optical axis) is removed.

Every kernel of the refinement lives in this one file on purpose: numba's on-disk cache
(``cache=True``) is invalidated only by a change of the cached function's own source file, so a
helper kernel kept in another file could change without its callers being recompiled.
"""

from __future__ import annotations

import numba
import numpy as np

from .colors import LUT_SHIFT

RAYS = 32
RESULT_FIELDS = 7  # u, v, radius, quality, edge count, rms, rays cut by the image border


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
            image, seeds[b, 0], seeds[b, 1], expected_radii[b], search[b], luts[lut_index[b]], min_chroma, rays,
            result[b], edges[b],
        )
    return result, edges
