"""Pixel -> world: casting viewing rays onto a surface of revolution (physics.md §7).

The blob centre in the image is the image of the ball's *centre*, which moves on the centre
surface z = h(rho) (``magman.geometry.centre_profile``), not on the support. Along a ray
p(s) = o + s d the signed height f(s) = p_z(s) - h(rho(s)) is positive above the surface; the
ball centre is the first root where f goes from + to -, inside the cylinder rho <= rho_max. A
line-torus intersection is a quartic; the bracketed 1-D search here works for any profile and
any camera pose: the ray is clipped to the slab of heights the profile spans and to its
cylinder, sampled, the first sign change is bracketed and refined by the Illinois variant of
regula falsi to ~1e-13 m.

For comparison the thesis method is kept: the image is mapped to the plane z = 0 by a
homography (:func:`cast_to_plane` is the exact equivalent for an undistorted camera) and on the
rim the ray of a camera on the axis is intersected with the centre torus (thesis eq. 4.8,
:func:`thesis_rim_correction`).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import ArcRimProfile, FlatProfile, ParabolicRimProfile, Profile

from .camera import CameraModel, ray_one, sphere_image_centre_one

Array = NDArray[np.float64]


_RANGES: dict[int, tuple[Profile, tuple[float, float]]] = {}


def _height_range(profile: Profile, samples: int = 513) -> tuple[float, float]:
    cached = _RANGES.get(id(profile))
    if cached is not None and cached[0] is profile:
        return cached[1]
    if len(_RANGES) > 64:
        _RANGES.clear()
    value = _sampled_height_range(profile, samples)
    _RANGES[id(profile)] = (profile, value)
    return value


def _sampled_height_range(profile: Profile, samples: int) -> tuple[float, float]:
    rho = np.linspace(0.0, profile.rho_max, samples)
    z = profile.height(rho)
    span = float(np.max(z) - np.min(z))
    margin = 1e-9 + 1e-6 * span
    return float(np.min(z)) - margin, float(np.max(z)) + margin


def _signed_height(profile: Profile, origins: Array, directions: Array, s: Array) -> Array:
    points = origins + s[..., None] * directions
    rho = np.hypot(points[..., 0], points[..., 1])
    return points[..., 2] - profile.height(np.minimum(rho, profile.rho_max))



# -- compiled path for the closed-form profiles ---------------------------------------------------

_FLAT, _ARC, _PARABOLA = 0, 1, 2


def _closed_form(profile: Profile) -> tuple[int, float, float] | None:
    """(kind, flat radius, shape parameter) for profiles the compiled kernel knows, else None."""
    if type(profile) is FlatProfile:
        return _FLAT, profile.rho_max, 0.0
    if type(profile) is ArcRimProfile:
        return _ARC, profile.flat_radius, profile.arc_radius
    if type(profile) is ParabolicRimProfile:
        return _PARABOLA, profile.flat_radius, profile.coefficient
    return None


@numba.njit(cache=True)
def _profile_height(kind, flat_radius, shape, z0, rho):
    if kind == _FLAT:
        return z0
    u = rho - flat_radius
    if u <= 0.0:
        return z0
    if kind == _ARC:
        return z0 + shape - np.sqrt(max(shape * shape - u * u, 0.0))
    return z0 + shape * u * u


@numba.njit(cache=True)
def _first_hit(ox, oy, oz, dx, dy, dz, kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance):
    """First fall of one ray o + s d from above to below the closed-form surface: (x, y, z), NaN if none."""
    nan = np.nan
    # Slab of heights.
    if abs(dz) < 1e-15:
        if oz < z_low or oz > z_high:
            return nan, nan, nan
        s0, s1 = 0.0, np.inf
    else:
        sa = (z_low - oz) / dz
        sb = (z_high - oz) / dz
        s0, s1 = min(sa, sb), max(sa, sb)
    # Cylinder rho <= rho_max.
    a = dx * dx + dy * dy
    b = 2.0 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - rho_max * rho_max
    if a < 1e-30:
        if c > 0.0:
            return nan, nan, nan
    else:
        disc = b * b - 4.0 * a * c
        if disc < 0.0:
            return nan, nan, nan
        root = np.sqrt(disc)
        s0 = max(s0, (-b - root) / (2.0 * a))
        s1 = min(s1, (-b + root) / (2.0 * a))
    s0 = max(s0, 0.0)
    if not (s1 > s0) or not np.isfinite(s1):
        return nan, nan, nan
    # First fall from above to below the surface along the clipped ray.
    previous_s = s0
    previous_f = oz + s0 * dz - _profile_height(
        kind, flat_radius, shape, z0, min(np.hypot(ox + s0 * dx, oy + s0 * dy), rho_max)
    )
    lo = hi = f_lo = f_hi = 0.0
    found = False
    for k in range(1, samples + 1):
        s = s0 + (s1 - s0) * k / samples
        f = oz + s * dz - _profile_height(
            kind, flat_radius, shape, z0, min(np.hypot(ox + s * dx, oy + s * dy), rho_max)
        )
        if previous_f > 0.0 and f <= 0.0:
            lo, hi, f_lo, f_hi = previous_s, s, previous_f, f
            found = True
            break
        previous_s, previous_f = s, f
    if not found:
        return nan, nan, nan
    side = 0
    for _ in range(100):
        if hi - lo <= tolerance * max(1.0, abs(hi)) or f_hi == 0.0:
            break
        s = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not (s > lo and s < hi):
            s = 0.5 * (lo + hi)
        f = oz + s * dz - _profile_height(
            kind, flat_radius, shape, z0, min(np.hypot(ox + s * dx, oy + s * dy), rho_max)
        )
        if f > 0.0:
            lo, f_lo = s, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = s, f
            if side == 1:
                f_lo *= 0.5
            side = 1
    s = lo if abs(f_lo) < abs(f_hi) else hi
    return ox + s * dx, oy + s * dy, oz + s * dz


@numba.njit(cache=True)
def _intersect_closed_form(o, d, kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance, out):
    for n in range(o.shape[0]):
        out[n, 0], out[n, 1], out[n, 2] = _first_hit(
            o[n, 0], o[n, 1], o[n, 2], d[n, 0], d[n, 1], d[n, 2],
            kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance,
        )


@numba.njit(cache=True)
def _cast_pixels(pixels, params, distorted, kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance,
                 ball_radius, iterations, outline_samples, out):
    """cast_to_surface for closed-form profiles, one pixel at a time (same rays, same root finder).

    ``ball_radius`` <= 0 means the pixels are centre projections (no blob-centroid correction).
    """
    origin = params[5]
    ox, oy, oz = origin[0], origin[1], origin[2]
    for n in range(pixels.shape[0]):
        u, v = pixels[n, 0], pixels[n, 1]
        qu, qv = u, v
        dx, dy, dz = ray_one(qu, qv, params, distorted)
        x, y, z = _first_hit(
            ox, oy, oz, dx, dy, dz, kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance
        )
        if ball_radius > 0.0:
            for _ in range(iterations):
                if not np.isfinite(x):
                    break  # the ray misses: nothing to correct
                bu, bv = sphere_image_centre_one(x, y, z, ball_radius, params, distorted, outline_samples)
                if not (np.isfinite(bu) and np.isfinite(bv)):
                    break
                qu += u - bu
                qv += v - bv
                dx, dy, dz = ray_one(qu, qv, params, distorted)
                x, y, z = _first_hit(
                    ox, oy, oz, dx, dy, dz, kind, flat_radius, shape, z0, rho_max, z_low, z_high, samples, tolerance
                )
        out[n, 0], out[n, 1], out[n, 2] = x, y, z


def intersect_profile(
    origins: ArrayLike,
    directions: ArrayLike,
    profile: Profile,
    *,
    samples: int = 48,
    tolerance: float = 1e-13,
    compiled: bool = True,
) -> Array:
    """First point where rays pass from above to below ``profile``'s surface (..., 3); NaN if none.

    Parameters
    ----------
    origins, directions : (..., 3) arrays
        Rays o + s d, s >= 0 (directions need not be unit length).
    profile : Profile
        Surface of revolution z = h(rho) about the world z axis, defined for rho <= rho_max.
    samples : int
        Bracketing samples along the clipped ray: a hit is found unless the ray enters and
        leaves the surface within one sample spacing (a graze).
    tolerance : float
        Bracket width (in units of s) at which the refinement stops.
    compiled : bool
        Use the numba kernel for the closed-form profiles (flat, arc rim, parabolic rim); the
        vectorized numpy path (any profile) is the same algorithm, kept as the cross-check.
    """
    origins = np.asarray(origins, dtype=float)
    directions = np.asarray(directions, dtype=float)
    origins, directions = np.broadcast_arrays(origins, directions)
    batch_shape = origins.shape[:-1]
    o = origins.reshape(-1, 3)
    d = directions.reshape(-1, 3)
    n = len(o)
    z_low, z_high = _height_range(profile)
    closed = _closed_form(profile) if compiled else None
    if closed is not None:
        kind, flat_radius, shape = closed
        out = np.empty((n, 3))
        _intersect_closed_form(
            np.ascontiguousarray(o), np.ascontiguousarray(d), kind, flat_radius, shape, float(profile.z0),
            float(profile.rho_max), z_low, z_high, int(samples), float(tolerance), out,
        )
        return out.reshape(batch_shape + (3,))

    # Clip to the slab z_low <= z <= z_high.
    with np.errstate(divide="ignore", invalid="ignore"):
        s_a = (z_low - o[:, 2]) / d[:, 2]
        s_b = (z_high - o[:, 2]) / d[:, 2]
    level = np.abs(d[:, 2]) < 1e-15
    inside_slab = (o[:, 2] >= z_low) & (o[:, 2] <= z_high)
    s_start = np.where(level, np.where(inside_slab, 0.0, np.inf), np.minimum(s_a, s_b))
    s_end = np.where(level, np.where(inside_slab, np.inf, -np.inf), np.maximum(s_a, s_b))

    # Clip to the cylinder rho <= rho_max: a s^2 + b s + c <= 0.
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - profile.rho_max**2
    discriminant = b * b - 4 * a * c
    vertical = a < 1e-30
    root = np.sqrt(np.maximum(discriminant, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        c_start = np.where(vertical, np.where(c <= 0, -np.inf, np.inf), (-b - root) / (2 * a))
        c_end = np.where(vertical, np.where(c <= 0, np.inf, -np.inf), (-b + root) / (2 * a))
    c_start = np.where(~vertical & (discriminant < 0), np.inf, c_start)
    c_end = np.where(~vertical & (discriminant < 0), -np.inf, c_end)

    s0 = np.maximum.reduce([s_start, c_start, np.zeros(n)])
    s1 = np.minimum(s_end, c_end)
    valid = np.isfinite(s0) & np.isfinite(s1) & (s1 > s0)
    result = np.full((n, 3), np.nan)
    if not np.any(valid):
        return result.reshape(batch_shape + (3,))
    o, d, s0, s1 = o[valid], d[valid], s0[valid], s1[valid]

    fractions = np.linspace(0.0, 1.0, samples + 1)
    s_grid = s0[:, None] + (s1 - s0)[:, None] * fractions
    f = _signed_height(profile, o[:, None, :], d[:, None, :], s_grid)
    above = f > 0
    crossing = above[:, :-1] & ~above[:, 1:]
    found = np.any(crossing, axis=1)
    first = np.argmax(crossing, axis=1)
    rows = np.arange(len(o))
    lo, hi = s_grid[rows, first], s_grid[rows, first + 1]
    f_lo, f_hi = f[rows, first], f[rows, first + 1]

    # Illinois regula falsi: superlinear, never leaves the bracket.
    side = np.zeros(len(o))
    for _ in range(100):
        if np.all(hi - lo <= tolerance * np.maximum(1.0, np.abs(hi))):
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            s_new = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        s_new = np.where(np.isfinite(s_new) & (s_new > lo) & (s_new < hi), s_new, 0.5 * (lo + hi))
        f_new = _signed_height(profile, o, d, s_new)
        move_lo = f_new > 0
        lo = np.where(move_lo, s_new, lo)
        f_lo = np.where(move_lo, f_new, np.where(side == -1, 0.5 * f_lo, f_lo))
        hi = np.where(move_lo, hi, s_new)
        f_hi = np.where(move_lo, np.where(side == 1, 0.5 * f_hi, f_hi), f_new)
        side = np.where(move_lo, 1, -1)
        done = f_new == 0
        lo = np.where(done, s_new, lo)
        hi = np.where(done, s_new, hi)
    s_hit = np.where(np.abs(f_lo) < np.abs(f_hi), lo, hi)
    hits = o + s_hit[:, None] * d
    hits[~found] = np.nan
    result[valid] = hits
    return result.reshape(batch_shape + (3,))


def cast_to_surface(
    camera: CameraModel,
    pixels: ArrayLike,
    profile: Profile,
    *,
    ball_radius: float | None = None,
    iterations: int = 2,
    compiled: bool = True,
) -> Array:
    """World ball centres (..., 3) seen at ``pixels`` (..., 2); NaN rows where the ray misses.

    Parameters
    ----------
    camera : CameraModel
    pixels : (..., 2) array
        Image positions of the ball centres (pixel-centre convention).
    profile : Profile
        The *centre* surface (``centre_profile(platform.surface, ball.radius)``).
    ball_radius : float, optional
        If given, ``pixels`` are read as blob centroids (what a detector measures) instead of
        projections of the centre: the perspective offset between the two (the image of a
        sphere is an ellipse whose centre lies outward of the centre's image, ~0.3 px on the
        thesis rim) is removed by a fixed-point iteration
        q <- q + (pixels - centroid(cast(q))).
    iterations : int
        Fixed-point iterations for the blob-centroid correction (each shrinks the error by the
        offset's relative change across it, ~1e-3: two leave ~1e-6 px).
    compiled : bool
        For the closed-form profiles, run the whole mapping (undistortion, ray, root, blob
        centroid) in one numba kernel, ~20x faster for a frame's few detections; the numpy path
        below is the same mathematics and cross-checks it in the tests.
    """
    pixels = np.asarray(pixels, dtype=float)
    closed = _closed_form(profile) if compiled else None
    if closed is not None:
        kind, flat_radius, shape = closed
        z_low, z_high = _height_range(profile)
        flat = np.ascontiguousarray(pixels.reshape(-1, 2))
        out = np.empty((len(flat), 3))
        _cast_pixels(
            flat, camera.kernel_params, camera.distorted, kind, flat_radius, shape,
            float(profile.z0), float(profile.rho_max), z_low, z_high, 48, 1e-13,
            -1.0 if ball_radius is None else float(ball_radius), int(iterations), 64, out,
        )
        return out.reshape(pixels.shape[:-1] + (3,))
    origins, directions = camera.rays(pixels)
    centres = intersect_profile(origins, directions, profile)
    if ball_radius is None:
        return centres
    query = pixels.copy()
    for _ in range(iterations):
        blob = camera.sphere_image_centre(np.where(np.isfinite(centres), centres, 0.0), ball_radius)
        step = pixels - blob
        # A ray that misses has no centre to correct: its query stays, and its cast stays a miss.
        hit = np.all(np.isfinite(centres), axis=-1, keepdims=True)
        query = np.where(np.isfinite(step) & hit, query + step, query)
        origins, directions = camera.rays(query)
        centres = intersect_profile(origins, directions, profile)
    return centres


def cast_to_plane(camera: CameraModel, pixels: ArrayLike, height: float = 0.0) -> Array:
    """Intersection of the pixels' rays with the plane z = ``height`` (..., 3); NaN behind the camera.

    For an undistorted camera this is the plane homography H^-1 with H = K [r1 r2 (t + h r3)].
    """
    origins, directions = camera.rays(pixels)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (height - origins[..., 2]) / directions[..., 2]
    s = np.where(s > 0, s, np.nan)
    return origins + s[..., None] * directions


def plane_homography(camera: CameraModel, height: float = 0.0) -> Array:
    """Homography H (3x3) from plane points (x, y, 1) at z = ``height`` to pixels (ignores distortion)."""
    r = camera.R
    h = camera.K @ np.column_stack([r[:, 0], r[:, 1], camera.t + height * r[:, 2]])
    return h / h[2, 2]


def apply_homography(homography: ArrayLike, points: ArrayLike) -> Array:
    """Apply a 3x3 homography to points (..., 2)."""
    h = np.asarray(homography, dtype=float)
    p = np.asarray(points, dtype=float)
    q = p @ h[:, :2].T + h[:, 2]
    return q[..., :2] / q[..., 2:3]


def thesis_rim_correction(plane_points: ArrayLike, profile: ArcRimProfile, camera_height: float) -> Array:
    """Thesis eqs. 4.5-4.9: plane measurement (..., 2) -> ball centre (..., 3) on a torus rim.

    The camera is assumed on the axis at ``camera_height`` above the plane z = 0 of ball
    centres on the flat. The ray z1 = z0 (1 - rho / rho_m) through the measured point meets the
    centre rim z2 = r_e - sqrt(r_e^2 - (rho - R)^2); squaring gives
    (1 + k^2) rho^2 + 2 (a k - R) rho + (a^2 + R^2 - r_e^2) = 0 with k = z0 / rho_m,
    a = r_e - z0. Its larger root is where the descending ray leaves the torus's cross-section
    circle through the lower arc (the rim; the other root lies on the upper arc): the thesis
    eq. 4.8, whose transcription garbles the sign and the square root (this is the derived
    form, checked against the exact ray cast in the tests). Inside the flat
    (rho_m <= R) the measurement is returned unchanged at z = 0.
    """
    xy = np.asarray(plane_points, dtype=float)
    rho_m = np.hypot(xy[..., 0], xy[..., 1])
    z0 = float(camera_height)
    big_r, r_e = profile.flat_radius, profile.arc_radius
    with np.errstate(divide="ignore", invalid="ignore"):
        k = z0 / rho_m
        a = r_e - z0
        quad_a = 1 + k * k
        quad_b = 2 * (a * k - big_r)
        quad_c = a * a + big_r * big_r - r_e * r_e
        disc = quad_b * quad_b - 4 * quad_a * quad_c
        rho_w = (-quad_b + np.sqrt(disc)) / (2 * quad_a)
        on_rim = rho_m > big_r
        rho_w = np.where(on_rim, rho_w, rho_m)
        scale = np.where(rho_m > 0, rho_w / np.where(rho_m > 0, rho_m, 1.0), 1.0)
        z = np.where(on_rim, z0 - k * rho_w, 0.0)
    return np.stack([xy[..., 0] * scale, xy[..., 1] * scale, z], axis=-1)
