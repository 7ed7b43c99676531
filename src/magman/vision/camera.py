"""Pinhole camera with lens distortion, in OpenCV's conventions.

A world point X maps to camera coordinates x_cam = R X + t, to normalized coordinates
(x, y) = (x_cam / z_cam, y_cam / z_cam), is distorted by the Brown-Conrady model with
``dist = (k1, k2, p1, p2, k3)``::

    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

and lands on the pixel (u, v) = K (x_d, y_d, 1). Pixel centres sit at integer coordinates
(the top-left pixel covers [-0.5, 0.5]^2), exactly like ``cv2.projectPoints``; projection is
reimplemented in vectorized numpy (any batch shape, NaN behind the camera) and checked against
``cv2.projectPoints`` in the tests. Back-projection inverts the distortion with
``cv2.undistortPoints`` followed by Newton steps on the exact model, so a round trip is
exact to ~1e-10 px even for strong distortion.

A camera file is TOML with the keys of :class:`magman.config.Camera`: ``K`` (3x3), ``dist``
(5), ``R`` (3x3), ``t`` (m), ``resolution`` (width, height), ``rate`` (Hz), ``exposure`` (s),
``latency`` (s). A ``[camera]`` table (as in a platform file) is accepted as well.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import cv2
import numba
import numpy as np
import tomli_w
from numpy.typing import ArrayLike, NDArray
from pydantic import ValidationError

from magman.config import Camera
from magman.errors import ConfigError

Array = NDArray[np.float64]


def _readonly(values: ArrayLike, shape: tuple[int, ...]) -> Array:
    array = np.array(values, dtype=float).reshape(shape)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Calibrated camera: intrinsics ``K``, distortion ``dist``, pose ``R``, ``t`` and timing.

    Parameters
    ----------
    K : (3, 3) array
        Intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels.
    dist : (5,) array
        OpenCV distortion coefficients (k1, k2, p1, p2, k3).
    R, t : (3, 3), (3,) arrays
        World-to-camera rotation and translation (m): x_cam = R x_world + t.
    resolution : (int, int)
        Image width and height in pixels.
    rate, exposure, latency : float
        Frame rate (Hz), exposure time (s), time from exposure start to measurement (s).
    """

    K: Array
    dist: Array = field(default_factory=lambda: np.zeros(5))
    R: Array = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    t: Array = field(default_factory=lambda: np.array([0.0, 0.0, 0.385]))
    resolution: tuple[int, int] = (640, 480)
    rate: float = 45.0
    exposure: float = 0.0075
    latency: float = 0.0261

    def __post_init__(self):
        object.__setattr__(self, "K", _readonly(self.K, (3, 3)))
        object.__setattr__(self, "dist", _readonly(self.dist, (5,)))
        object.__setattr__(self, "R", _readonly(self.R, (3, 3)))
        object.__setattr__(self, "t", _readonly(self.t, (3,)))
        object.__setattr__(self, "resolution", (int(self.resolution[0]), int(self.resolution[1])))

    # -- construction and files --------------------------------------------------------------------

    @classmethod
    def from_config(cls, camera: Camera) -> CameraModel:
        """The camera of a platform description (``platform.camera``)."""
        return cls(
            K=np.array(camera.K),
            dist=np.array(camera.dist),
            R=np.array(camera.R),
            t=np.array(camera.t),
            resolution=tuple(camera.resolution),
            rate=camera.rate,
            exposure=camera.exposure,
            latency=camera.latency,
        )

    def to_config(self) -> Camera:
        """A validated :class:`magman.config.Camera` (raises ConfigError if the values are invalid)."""
        return _validated(self.to_dict(), "camera")

    def to_dict(self) -> dict:
        """Plain TOML-ready values (lists and floats)."""
        return {
            "resolution": list(self.resolution),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "rate": float(self.rate),
            "exposure": float(self.exposure),
            "latency": float(self.latency),
        }

    @classmethod
    def load(cls, path: str | Path) -> CameraModel:
        """Read a camera TOML file (top-level keys or a ``[camera]`` table); ConfigError if invalid."""
        from magman.config.loader import read_toml_file

        path = Path(path)
        if not path.exists():
            raise ConfigError(f"{path}: no such camera file")
        data = read_toml_file(path)  # the platform files' guards: size, UTF-8, TOML, nesting
        if "camera" in data and isinstance(data["camera"], dict):
            data = data["camera"]
        return cls.from_config(_validated(data, str(path)))

    def save(self, path: str | Path) -> Path:
        """Write the camera as TOML (validated first, so a saved file always loads)."""
        self.to_config()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = "# magman camera: x_cam = R x_world + t (m), OpenCV pixel conventions\n"
        path.write_text(header + tomli_w.dumps(self.to_dict()))
        return path

    @classmethod
    def look_at(
        cls,
        eye: ArrayLike,
        target: ArrayLike = (0.0, 0.0, 0.0),
        up: ArrayLike = (0.0, 1.0, 0.0),
        *,
        focal: float = 800.0,
        resolution: tuple[int, int] = (640, 480),
        dist: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
        **timing,
    ) -> CameraModel:
        """A camera at ``eye`` looking at ``target``; image "up" (-v) towards ``up`` (tests, studies).

        The principal point is the image centre ((w - 1) / 2, (h - 1) / 2) in pixel-centre
        coordinates.
        """
        eye, target, up = (np.asarray(a, dtype=float) for a in (eye, target, up))
        forward = target - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-9:
            raise ConfigError(f"up = {up.tolist()}: parallel to the viewing direction")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.vstack([right, down, forward])  # rows: camera x (right), y (down), z (forward)
        width, height = resolution
        k = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
        return cls(
            K=k, dist=np.asarray(dist, dtype=float), R=rotation, t=-rotation @ eye, resolution=resolution, **timing
        )

    def with_pose(self, R: ArrayLike, t: ArrayLike) -> CameraModel:
        return replace(self, R=np.asarray(R, dtype=float), t=np.asarray(t, dtype=float))

    def scaled(self, factor: float) -> CameraModel:
        """The same camera for an image resized by ``factor`` (pixel centres stay at integers).

        A pixel coordinate maps as u' = (u + 0.5) factor - 0.5, so fx' = factor fx and
        cx' = (cx + 0.5) factor - 0.5.
        """
        k = self.K.copy()
        k[:2, :] *= factor
        k[0, 2] += 0.5 * factor - 0.5
        k[1, 2] += 0.5 * factor - 0.5
        width, height = self.resolution
        return replace(self, K=k, resolution=(round(width * factor), round(height * factor)))

    # -- geometry -------------------------------------------------------------------------------

    @cached_property
    def centre(self) -> Array:
        """Projection centre in world coordinates, -R^T t (m)."""
        centre = -self.R.T @ self.t
        centre.setflags(write=False)
        return centre

    @cached_property
    def _k_inverse(self) -> Array:
        return np.linalg.inv(self.K)

    @cached_property
    def kernel_params(self) -> tuple[Array, Array, Array, Array, Array, Array]:
        """(K, K^-1, dist, R, t, centre) as contiguous arrays, for the compiled single-point kernels."""
        arrays = (self.K, self._k_inverse, self.dist, self.R, self.t, self.centre)
        return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)

    @cached_property
    def distorted(self) -> bool:
        """True if any distortion coefficient is non-zero."""
        return bool(np.any(self.dist))

    @property
    def focal(self) -> float:
        """Mean focal length (fx + fy) / 2 in pixels."""
        return 0.5 * (self.K[0, 0] + self.K[1, 1])

    def to_camera(self, points_world: ArrayLike) -> Array:
        """Camera coordinates R X + t, shape (..., 3)."""
        points = np.asarray(points_world, dtype=float)
        return points @ self.R.T + self.t

    def distort(self, normalized: ArrayLike) -> Array:
        """Undistorted normalized coordinates (..., 2) -> distorted normalized coordinates."""
        xy = np.asarray(normalized, dtype=float)
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _distortion_jacobian(self, x: Array, y: Array) -> Array:
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        j = np.empty(x.shape + (2, 2))
        j[..., 0, 0] = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j[..., 0, 1] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j[..., 1, 0] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j[..., 1, 1] = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        return j

    def project_normalized(self, normalized: ArrayLike) -> Array:
        """Undistorted normalized coordinates (..., 2) -> pixels (..., 2)."""
        xd = self.distort(normalized) if self.distorted else np.asarray(normalized, dtype=float)
        k = self.K
        u = k[0, 0] * xd[..., 0] + k[0, 1] * xd[..., 1] + k[0, 2]
        v = k[1, 1] * xd[..., 1] + k[1, 2]
        return np.stack([u, v], axis=-1)

    def project(self, points_world: ArrayLike) -> Array:
        """World points (..., 3) -> pixels (..., 2); NaN for points not in front of the camera."""
        cam = self.to_camera(points_world)
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z_safe = np.where(z > 1e-12, z, np.nan)
            normalized = cam[..., :2] / z_safe[..., None]
        return self.project_normalized(normalized)

    def normalized(self, pixels: ArrayLike) -> Array:
        """Pixels (..., 2) -> undistorted normalized coordinates (..., 2) (inverse of project_normalized)."""
        pixels = np.asarray(pixels, dtype=float)
        shape = pixels.shape
        flat = np.ascontiguousarray(pixels.reshape(-1, 2))
        kinv = self._k_inverse
        if not self.distorted:
            xy = flat @ kinv[:2, :2].T + kinv[:2, 2]
            return xy.reshape(shape)
        if len(flat) == 0:
            return flat.reshape(shape)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-12)
        guess = cv2.undistortPoints(flat[:, None, :], self.K, self.dist, criteria=criteria)[:, 0, :].astype(float)
        # Newton on the exact forward model: cv2's fixed-point iteration stalls at strong distortion.
        target = flat @ kinv[:2, :2].T + kinv[:2, 2]
        xy = guess
        for _ in range(3):
            residual = self.distort(xy) - target
            j = self._distortion_jacobian(xy[:, 0], xy[:, 1])
            det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
            # Explicit 2x2 inverse: far faster than a batched solve for many points.
            dx = (j[:, 1, 1] * residual[:, 0] - j[:, 0, 1] * residual[:, 1]) / det
            dy = (j[:, 0, 0] * residual[:, 1] - j[:, 1, 0] * residual[:, 0]) / det
            xy = xy - np.column_stack([dx, dy])
        return xy.reshape(shape)

    def rays(self, pixels: ArrayLike) -> tuple[Array, Array]:
        """Viewing rays of pixels (..., 2): origins (..., 3) (the camera centre) and unit directions (..., 3)."""
        xy = self.normalized(pixels)
        direction_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        direction = direction_cam @ self.R  # R^T d for row vectors
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        origins = np.broadcast_to(self.centre, direction.shape).copy()
        return origins, direction

    def in_image(self, pixels: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """True where a pixel lies inside the image (at least ``margin`` from the border)."""
        pixels = np.asarray(pixels, dtype=float)
        width, height = self.resolution
        u, v = pixels[..., 0], pixels[..., 1]
        return (u >= -0.5 + margin) & (u <= width - 0.5 - margin) & (v >= -0.5 + margin) & (v <= height - 0.5 - margin)

    def sphere_outline(self, centres: ArrayLike, radius: float, samples: int = 64) -> Array:
        """Image outline of spheres of ``radius`` at ``centres`` (..., 3): (..., samples, 2) pixels.

        The silhouette of a sphere is the circle where the tangent cone from the camera centre
        touches it: centre C' = C - (r^2 / D^2) (C - O), radius r sqrt(1 - r^2 / D^2), in the plane
        normal to C - O (D = |C - O|). Its projection (an ellipse without distortion) is the blob a
        perfect detector sees; its centroid is not the projection of C (perspective bias, ~0.3 px
        at the thesis rim).
        """
        centres = np.asarray(centres, dtype=float)
        offset = centres - self.centre
        distance2 = np.sum(offset**2, axis=-1, keepdims=True)
        axis = offset / np.sqrt(distance2)
        ratio = radius**2 / distance2
        touch_centre = centres - ratio * offset
        touch_radius = radius * np.sqrt(np.clip(1.0 - ratio, 0.0, None))
        helper = np.where(np.abs(axis[..., 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
        e1 = np.cross(axis, helper)
        e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
        e2 = np.cross(axis, e1)
        angles = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
        ring = np.cos(angles)[:, None] * e1[..., None, :] + np.sin(angles)[:, None] * e2[..., None, :]
        points = touch_centre[..., None, :] + touch_radius[..., None, :] * ring
        return self.project(points)

    def sphere_image_centre(self, centres: ArrayLike, radius: float, samples: int = 64) -> Array:
        """Area centroid of the image of spheres (..., 3) -> (..., 2) pixels (what a blob detector measures).

        Without distortion the image is the conic (d . a)^2 = cos^2(alpha) |d|^2 on the plane
        z_cam = 1 (a the unit direction to the centre in camera coordinates, alpha = asin(r / D)),
        whose centre is (a_x, a_y) a_z / (a_z^2 - sin^2 alpha): closed form. With distortion the
        distorted outline is sampled (``samples`` points) and its polygon centroid taken.
        """
        if self.distorted:
            return polygon_centroid(self.sphere_outline(centres, radius, samples))
        cam = self.to_camera(centres)
        distance2 = np.sum(cam**2, axis=-1)
        a = cam / np.sqrt(distance2)[..., None]
        sin2 = radius**2 / distance2
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = a[..., 2] / (a[..., 2] ** 2 - sin2)
            normalized = a[..., :2] * scale[..., None]
        # Only spheres wholly in front of the camera have an ellipse for an image.
        normalized = np.where((a[..., 2] ** 2 > sin2)[..., None] & (a[..., 2:3] > 0), normalized, np.nan)
        return self.project_normalized(normalized)

    def sphere_pixel_radius(self, centres: ArrayLike, radius: float) -> Array:
        """Approximate image radius (pixels) of spheres at ``centres`` (..., 3): f tan(asin(r / D))."""
        offset = np.asarray(centres, dtype=float) - self.centre
        distance = np.linalg.norm(offset, axis=-1)
        return self.focal * radius / np.sqrt(np.maximum(distance**2 - radius**2, 1e-300))


# -- compiled single-point kernels (the world mapping of a detection in the hot path) ----------------
# The same model as the vectorized methods above, one point at a time: for a handful of pixels the
# numpy versions spend their time in array overhead (~0.2 ms for a corrected cast), these in ~10 us.
# ``params`` is CameraModel.kernel_params: K (3, 3), K^-1 (3, 3), dist (5,), R (3, 3), t (3,), centre (3,).


@numba.njit(cache=True)
def _distort_one(x, y, dist):
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y


@numba.njit(cache=True)
def normalized_one(u, v, kinv, dist, distorted):
    """Pixel -> undistorted normalized (x, y): OpenCV's fixed-point iteration, then Newton on the exact model."""
    xd = kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2]
    yd = kinv[1, 1] * v + kinv[1, 2]
    if not distorted:
        return xd, yd
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    x, y = xd, yd
    for _ in range(20):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if radial <= 0.0:
            x, y = xd, yd
            break
        x = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / radial
        y = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / radial
    for _ in range(6):
        fx, fy = _distort_one(x, y, dist)
        rx = fx - xd
        ry = fy - yd
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        j00 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j01 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j11 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j00 * j11 - j01 * j01
        if det == 0.0:
            break
        dx = (j11 * rx - j01 * ry) / det
        dy = (j00 * ry - j01 * rx) / det
        x -= dx
        y -= dy
        if abs(dx) + abs(dy) < 1e-17:
            break
    return x, y


@numba.njit(cache=True)
def ray_one(u, v, params, distorted):
    """Unit world direction (dx, dy, dz) of the viewing ray of pixel (u, v) (origin: the camera centre)."""
    kinv, dist, rotation = params[1], params[2], params[3]
    x, y = normalized_one(u, v, kinv, dist, distorted)
    # R^T (x, y, 1)
    dx = rotation[0, 0] * x + rotation[1, 0] * y + rotation[2, 0]
    dy = rotation[0, 1] * x + rotation[1, 1] * y + rotation[2, 1]
    dz = rotation[0, 2] * x + rotation[1, 2] * y + rotation[2, 2]
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    return dx / norm, dy / norm, dz / norm


@numba.njit(cache=True)
def _pixel_of_normalized(x, y, k, dist, distorted):
    if distorted:
        x, y = _distort_one(x, y, dist)
    return k[0, 0] * x + k[0, 1] * y + k[0, 2], k[1, 1] * y + k[1, 2]


@numba.njit(cache=True)
def project_one(px, py, pz, params, distorted):
    """World point -> pixel (u, v); NaN when not in front of the camera (as :meth:`CameraModel.project`)."""
    k, dist, rotation, t = params[0], params[2], params[3], params[4]
    cx = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz + t[0]
    cy = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz + t[1]
    cz = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz + t[2]
    if not cz > 1e-12:
        return np.nan, np.nan
    return _pixel_of_normalized(cx / cz, cy / cz, k, dist, distorted)


@numba.njit(cache=True)
def sphere_image_centre_one(px, py, pz, radius, params, distorted, samples):
    """Area centroid (u, v) of the image of a sphere (as :meth:`CameraModel.sphere_image_centre`)."""
    k, dist, rotation, t, origin = params[0], params[2], params[3], params[4], params[5]
    if not distorted:
        cx = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz + t[0]
        cy = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz + t[1]
        cz = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz + t[2]
        distance = np.sqrt(cx * cx + cy * cy + cz * cz)
        ax, ay, az = cx / distance, cy / distance, cz / distance
        sin2 = radius * radius / (distance * distance)
        if not (az * az > sin2 and az > 0.0):
            return np.nan, np.nan
        scale = az / (az * az - sin2)
        return _pixel_of_normalized(ax * scale, ay * scale, k, dist, False)
    # Distorted: the polygon centroid of the projected silhouette circle (see sphere_outline).
    ox, oy, oz = px - origin[0], py - origin[1], pz - origin[2]
    distance2 = ox * ox + oy * oy + oz * oz
    distance = np.sqrt(distance2)
    ax, ay, az = ox / distance, oy / distance, oz / distance
    ratio = radius * radius / distance2
    tx, ty, tz = px - ratio * ox, py - ratio * oy, pz - ratio * oz
    touch = radius * np.sqrt(max(1.0 - ratio, 0.0))
    if abs(az) < 0.9:
        hx, hy, hz = 0.0, 0.0, 1.0
    else:
        hx, hy, hz = 1.0, 0.0, 0.0
    e1x, e1y, e1z = ay * hz - az * hy, az * hx - ax * hz, ax * hy - ay * hx
    norm = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x, e1y, e1z = e1x / norm, e1y / norm, e1z / norm
    e2x, e2y, e2z = ay * e1z - az * e1y, az * e1x - ax * e1z, ax * e1y - ay * e1x
    area = sx = sy = 0.0
    first_u = first_v = previous_u = previous_v = 0.0
    for n in range(samples + 1):
        if n < samples:
            angle = 2.0 * np.pi * n / samples
            c = np.cos(angle)
            s = np.sin(angle)
            u, v = project_one(tx + touch * (c * e1x + s * e2x), ty + touch * (c * e1y + s * e2y),
                               tz + touch * (c * e1z + s * e2z), params, True)
        else:
            u, v = first_u, first_v
        if n == 0:
            first_u, first_v = u, v
        else:
            cross = previous_u * v - u * previous_v
            area += cross
            sx += (previous_u + u) * cross
            sy += (previous_v + v) * cross
        previous_u, previous_v = u, v
    return sx / (3.0 * area), sy / (3.0 * area)


def polygon_centroid(polygon: ArrayLike) -> Array:
    """Area centroid of closed polygons (..., N, 2) given by their vertices in order."""
    p = np.asarray(polygon, dtype=float)
    x, y = p[..., 0], p[..., 1]
    xn, yn = np.roll(x, -1, axis=-1), np.roll(y, -1, axis=-1)
    cross = x * yn - xn * y
    area = 0.5 * np.sum(cross, axis=-1)
    cx = np.sum((x + xn) * cross, axis=-1) / (6 * area)
    cy = np.sum((y + yn) * cross, axis=-1) / (6 * area)
    return np.stack([cx, cy], axis=-1)


def _validated(data: dict, source: str) -> Camera:
    from magman.config.loader import describe_validation_error  # the platform loader's one-line error wording

    try:
        return Camera(**data)
    except ValidationError as error:
        raise ConfigError(f"{source}: {describe_validation_error(error, Camera)}") from None
    except TypeError as error:
        raise ConfigError(f"{source}: {error}") from None
