"""Synthetic camera frames of the platform with exact ground truth (for tests, benchmarks, the simulator).

The renderer casts every pixel's ray (through the calibrated camera, distortion included) onto
the printed support surface once and shades it as white plastic (Lambert, one distant light
plus ambient); beyond the build radius it shows a grey table. Balls are spheres drawn with
analytic anti-aliasing: a pixel whose ray makes the angle theta with the direction to the
ball centre, seen under the half-angle alpha = asin(r / D), is covered by the fraction
clip(1/2 + (alpha - theta) f, 0, 1), f the focal length in pixels. Covered pixels are shaded by
the sphere normal (Lambert + a Blinn-Phong highlight that can saturate to white and punch a hole
in a colour mask, as the thesis's reflections did) and composited far-to-near. Motion blur
averages sub-frames over the exposure, a Gaussian point-spread function models the optics;
sensor noise is Gaussian, then quantized to 8 bits.

Ground truth per ball: the world centre at mid-exposure, the image centroid of the sphere's
silhouette averaged over the exposure (what a perfect blob detector reports; it is not the
projection of the centre, see :meth:`CameraModel.sphere_outline`) and the projection of the
centre itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import Profile, support_profile

from .camera import CameraModel, polygon_centroid
from .raycast import intersect_profile

Array = NDArray[np.float64]

BALL_COLORS_BGR: dict[str, tuple[float, float, float]] = {
    "blue": (200.0, 70.0, 25.0),
    "red": (35.0, 30.0, 200.0),
    "green": (45.0, 165.0, 35.0),
    "yellow": (30.0, 200.0, 215.0),
}
"""Albedo (B, G, R) of the painted balls, 0-255."""

SURFACE_BGR = np.array([232.0, 238.0, 240.0])
TABLE_BGR = np.array([70.0, 72.0, 75.0])


@dataclass
class RenderedFrame:
    """A synthetic frame and its ground truth.

    Attributes
    ----------
    image : (H, W, 3) uint8
        BGR image (OpenCV order).
    centres : (B, 3)
        World ball centres at mid-exposure (m).
    pixels : (B, 2)
        Image centroid of each ball's silhouette, averaged over the exposure (px).
    centre_pixels : (B, 2)
        Projection of each ball centre at mid-exposure (px).
    radii : (B,)
        Image radius of each ball (px).
    colors : list of str
    in_frame : (B,) float
        Fraction of each ball's silhouette inside the image.
    t : float
        Time stamp of the exposure start (s).
    """

    image: NDArray[np.uint8]
    centres: Array
    pixels: Array
    centre_pixels: Array
    radii: Array
    colors: list[str]
    in_frame: Array
    t: float = 0.0
    meta: dict = field(default_factory=dict)

    def truth(self) -> dict:
        """Ground truth as plain JSON-ready values."""
        return {
            "t": self.t,
            "balls": [
                {
                    "color": color,
                    "u": float(p[0]),
                    "v": float(p[1]),
                    "centre_u": float(q[0]),
                    "centre_v": float(q[1]),
                    "x": float(c[0]),
                    "y": float(c[1]),
                    "z": float(c[2]),
                    "radius_px": float(r),
                    "in_frame": float(f),
                }
                for color, p, q, c, r, f in zip(
                    self.colors, self.pixels, self.centre_pixels, self.centres, self.radii, self.in_frame
                )
            ],
        }


class Renderer:
    """Renders frames of one camera looking at one surface; the static background is computed once.

    Parameters
    ----------
    camera : CameraModel
    surface : magman.config.Surface or Profile
        The printed surface (a config ``Surface``, or a support Profile with z = 0 on the flat).
    ball_radius : float
        Radius of the balls (m); the support lies ``ball_radius`` below the world origin.
    light : (3,) array
        Direction towards the (distant) light, world frame.
    specular : float
        Strength of the highlight (1 saturates its core to white).
    shininess : float
        Blinn-Phong exponent (larger = smaller highlight).
    noise : float
        Standard deviation of the Gaussian sensor noise (8-bit units).
    blur_samples : int
        Sub-frames averaged over the exposure when balls move.
    optics_sigma : float
        Standard deviation (px) of the Gaussian point-spread function of lens and sensor
        (demosaicing); real frames are never sharper than about a pixel.
    ambient : float
        Share of the ball's shading that does not depend on the light direction (diffuse room
        light); the rest follows Lambert's law. Darker limbs bias edge detectors towards the light.
    seed : int
        Seed of the noise generator.
    """

    def __init__(
        self,
        camera: CameraModel,
        surface,
        ball_radius: float = 0.015,
        *,
        light: ArrayLike = (0.3, -0.4, 1.0),
        specular: float = 0.6,
        shininess: float = 60.0,
        noise: float = 1.5,
        blur_samples: int = 7,
        optics_sigma: float = 0.7,
        ambient: float = 0.6,
        seed: int = 0,
    ):
        self.camera = camera
        self.surface = surface
        self.support = surface if isinstance(surface, Profile) else support_profile(surface)
        self.ball_radius = float(ball_radius)
        light = np.asarray(light, dtype=float)
        self.light = light / np.linalg.norm(light)
        self.specular = float(specular)
        self.shininess = float(shininess)
        self.noise = float(noise)
        self.blur_samples = int(blur_samples)
        self.optics_sigma = float(optics_sigma)
        self.ambient = float(ambient)
        self.rng = np.random.default_rng(seed)
        self.directions = pixel_rays(camera)  # (H, W, 3) unit rays
        self.background = self._background()

    def _background(self) -> Array:
        height, width = self.camera.resolution[1], self.camera.resolution[0]
        origin = self.camera.centre + np.array([0.0, 0.0, self.ball_radius])  # support frame: z = 0 on the flat
        flat_dirs = self.directions.reshape(-1, 3)
        hits = np.empty_like(flat_dirs)
        chunk = 65536
        for start in range(0, len(flat_dirs), chunk):
            part = flat_dirs[start : start + chunk]
            origins = np.broadcast_to(origin, part.shape)
            hits[start : start + chunk] = intersect_profile(origins, part, self.support, samples=24)
        hit = np.isfinite(hits[:, 0])
        normals = np.zeros_like(hits)
        normals[hit] = self.support.normal_xy(hits[hit, :2])
        lambert = np.clip(normals @ self.light, 0.0, None)
        shade = 0.78 + 0.22 * lambert
        image = np.where(hit[:, None], shade[:, None] * SURFACE_BGR, TABLE_BGR)
        return image.reshape(height, width, 3)

    def pixel_radius(self, centres: ArrayLike) -> Array:
        return self.camera.sphere_pixel_radius(centres, self.ball_radius)

    def render(
        self,
        centres: ArrayLike,
        colors: list[str] | None = None,
        *,
        velocities: ArrayLike | None = None,
        noise: float | None = None,
        specular: float | None = None,
        t: float = 0.0,
    ) -> RenderedFrame:
        """Render balls at world ``centres`` (B, 3) (mid-exposure) moving with ``velocities`` (B, 3) m/s.

        ``colors`` defaults to blue, red, green, yellow in turn; ``noise`` and ``specular``
        override the renderer's settings for this frame.
        """
        cam = self.camera
        centres = np.atleast_2d(np.asarray(centres, dtype=float)).reshape(-1, 3)
        count = len(centres)
        names = list(BALL_COLORS_BGR)
        colors = list(colors) if colors is not None else [names[i % len(names)] for i in range(count)]
        if velocities is None:
            velocities = np.zeros_like(centres)
        else:
            velocities = np.asarray(velocities, dtype=float).reshape(-1, 3)
        moving = count > 0 and np.any(velocities != 0)
        steps = self.blur_samples if moving else 1
        offsets = (np.arange(steps) + 0.5) / steps - 0.5 if steps > 1 else np.zeros(1)
        # (S, B, 3) centre positions over the exposure.
        path = centres[None] + offsets[:, None, None] * cam.exposure * velocities[None]
        specular = self.specular if specular is None else float(specular)
        noise = self.noise if noise is None else float(noise)

        height, width = cam.resolution[1], cam.resolution[0]
        image = self.background.copy()
        if count:
            radius_px = self.pixel_radius(path)  # (S, B)
            centre_px = cam.project(path)
            margin = radius_px * 1.25 + 3
            u0 = np.clip(np.floor(np.nanmin(centre_px[..., 0] - margin)), 0, width).astype(int)
            u1 = np.clip(np.ceil(np.nanmax(centre_px[..., 0] + margin)) + 1, 0, width).astype(int)
            v0 = np.clip(np.floor(np.nanmin(centre_px[..., 1] - margin)), 0, height).astype(int)
            v1 = np.clip(np.ceil(np.nanmax(centre_px[..., 1] + margin)) + 1, 0, height).astype(int)
            if u1 > u0 and v1 > v0:
                crop_bg = self.background[v0:v1, u0:u1]
                dirs = self.directions[v0:v1, u0:u1]
                accumulated = np.zeros_like(crop_bg)
                order = np.argsort(-np.linalg.norm(centres - cam.centre, axis=-1))  # far to near
                for step in range(steps):
                    frame = crop_bg.copy()
                    for ball in order:
                        # Paint each ball only inside its own box (the crop may span the image).
                        cu, cv_, m = centre_px[step, ball, 0], centre_px[step, ball, 1], margin[step, ball]
                        if not np.isfinite(cu + cv_):
                            continue
                        bu0, bu1 = (np.clip([np.floor(cu - m), np.ceil(cu + m) + 1], u0, u1) - u0).astype(int)
                        bv0, bv1 = (np.clip([np.floor(cv_ - m), np.ceil(cv_ + m) + 1], v0, v1) - v0).astype(int)
                        if bu1 > bu0 and bv1 > bv0:
                            self._paint_ball(
                                frame[bv0:bv1, bu0:bu1], dirs[bv0:bv1, bu0:bu1], path[step, ball],
                                BALL_COLORS_BGR[colors[ball]], specular,
                            )
                    accumulated += frame
                accumulated /= steps
                if self.optics_sigma > 0:
                    # The crop has a margin of background around the balls, so blurring it alone is exact
                    # up to the (static, already smooth) background.
                    accumulated = cv2.GaussianBlur(
                        accumulated, (0, 0), self.optics_sigma, borderType=cv2.BORDER_REPLICATE
                    )
                image[v0:v1, u0:u1] = accumulated
        if noise > 0:
            image = image + self.rng.normal(0.0, noise, image.shape)
        frame_image = np.clip(np.rint(image), 0, 255).astype(np.uint8)

        if count:
            outline = cam.sphere_outline(path, self.ball_radius)  # (S, B, N, 2)
            pixels = polygon_centroid(outline).mean(axis=0)
            inside = cam.in_image(outline)
            in_frame = inside.mean(axis=(0, 2))
            centre_pixels = cam.project(centres)
            radii = self.pixel_radius(centres)
        else:
            pixels = centre_pixels = np.zeros((0, 2))
            radii = in_frame = np.zeros(0)
        return RenderedFrame(frame_image, centres, pixels, centre_pixels, radii, colors, in_frame, t)

    def _paint_ball(self, frame: Array, dirs: Array, centre: Array, albedo, specular: float) -> None:
        cam = self.camera
        offset = centre - cam.centre
        distance = float(np.linalg.norm(offset))
        r = self.ball_radius
        if distance <= r:
            return
        axis = offset / distance
        cos_theta = np.clip(dirs @ axis, -1.0, 1.0)
        theta = np.arccos(cos_theta)
        alpha = np.arcsin(r / distance)
        coverage = np.clip(0.5 + (alpha - theta) * cam.focal, 0.0, 1.0)
        mask = coverage > 0
        if not np.any(mask):
            return
        d = dirs[mask]
        along = d @ offset
        perp2 = np.maximum(distance**2 - along**2, 0.0)
        s = along - np.sqrt(np.maximum(r * r - perp2, 0.0))
        points = cam.centre + s[:, None] * d
        normals = (points - centre) / r
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        diffuse = self.ambient + (1.1 - self.ambient) * np.clip(normals @ self.light, 0.0, None)
        half = self.light - d
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        highlight = specular * np.clip(np.sum(normals * half, axis=-1), 0.0, None) ** self.shininess
        colour = diffuse[:, None] * np.asarray(albedo) + highlight[:, None] * 255.0
        colour = np.minimum(colour, 255.0)
        a = coverage[mask][:, None]
        frame[mask] = a * colour + (1 - a) * frame[mask]


_RENDERERS: dict[tuple, Renderer] = {}


def render_frame(
    camera: CameraModel,
    surface,
    centres: ArrayLike,
    colors: list[str] | None = None,
    *,
    ball_radius: float = 0.015,
    velocities: ArrayLike | None = None,
    noise: float = 1.5,
    specular: float = 0.6,
    seed: int = 0,
    t: float = 0.0,
) -> RenderedFrame:
    """One synthetic frame (convenience wrapper; the renderer and its background are cached).

    Parameters are those of :class:`Renderer` and :meth:`Renderer.render`.
    """
    key = (id(camera), id(surface), float(ball_radius), int(seed))
    renderer = _RENDERERS.get(key)
    if renderer is None or renderer.camera is not camera or renderer.surface is not surface:
        if len(_RENDERERS) > 8:
            _RENDERERS.clear()
        renderer = Renderer(camera, surface, ball_radius, seed=seed)
        _RENDERERS[key] = renderer
    return renderer.render(centres, colors, velocities=velocities, noise=noise, specular=specular, t=t)


_GRID_RAYS: dict[int, tuple[CameraModel, Array]] = {}


def pixel_rays(camera: CameraModel) -> Array:
    """Unit ray directions (H, W, 3) of every pixel centre, computed once per camera object."""
    cached = _GRID_RAYS.get(id(camera))
    if cached is not None and cached[0] is camera:
        return cached[1]
    width, height = camera.resolution
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    _, directions = camera.rays(np.stack([u, v], axis=-1))
    if len(_GRID_RAYS) > 8:
        _GRID_RAYS.clear()
    _GRID_RAYS[id(camera)] = (camera, directions)
    return directions


def _square_wave(x: Array, footprint: Array) -> Array:
    """Anti-aliased (-1)^floor(x): a linear ramp of one pixel's footprint across each integer."""
    distance = np.abs(x - np.round(x))  # to the nearest edge, in squares
    sign = np.where(np.floor(x) % 2 == 0, 1.0, -1.0)
    return sign * np.clip(distance / np.maximum(footprint, 1e-12), 0.0, 0.5) * 2.0


def _board_coordinates(
    camera: CameraModel, board_rotation: ArrayLike, board_translation: ArrayLike
) -> tuple[Array, Array, Array]:
    """Where every pixel's ray meets a board plane: board (x, y) (m) and the ray length s (H, W) each.

    Board points map to the world as X = R_b x + t_b; in board coordinates the ray is
    R_b^T (O - t_b) + s R_b^T d and meets the plane z = 0 at s = -o_z / d_z (s <= 0: behind).
    """
    rotation = np.asarray(board_rotation, dtype=float)
    translation = np.asarray(board_translation, dtype=float)
    directions = pixel_rays(camera)
    o = (camera.centre - translation) @ rotation
    d = directions @ rotation
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[2] / d[..., 2]
    return o[0] + s * d[..., 0], o[1] + s * d[..., 1], s


def render_board_image(
    camera: CameraModel,
    board_rotation: ArrayLike,
    board_translation: ArrayLike,
    texture: NDArray[np.uint8],
    texels_per_metre: float,
    texture_origin: tuple[float, float] = (0.0, 0.0),
    *,
    supersample: int = 3,
    black: float = 30.0,
    white: float = 225.0,
    background: float = 110.0,
    psf_sigma: float = 0.5,
    noise: float = 1.0,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """Grey image of a printed planar target (a ChArUco board) seen by ``camera``.

    ``texture`` (h, w) is the print, 0 = black, 255 = white; its x (columns) and y (rows) run
    along the board's x and y axes at ``texels_per_metre``, its top-left texel corner lies at
    board coordinates ``texture_origin`` (m). Each pixel averages ``supersample``^2 sub-pixel samples, placed with
    the local Jacobian of the pixel -> board mapping and read bilinearly from the texture (its
    texel size should be at most a sub-sample's footprint); then a Gaussian PSF and noise.
    """
    board_x, board_y, s = _board_coordinates(camera, board_rotation, board_translation)
    # Texture coordinates with texel centres at integers (the cv2.remap convention).
    tx = (board_x - texture_origin[0]) * texels_per_metre - 0.5
    ty = (board_y - texture_origin[1]) * texels_per_metre - 0.5
    seen = np.isfinite(tx) & np.isfinite(ty) & (s > 0)
    tx = np.where(seen, tx, -1e6)
    ty = np.where(seen, ty, -1e6)
    dtx_dv, dtx_du = (g.astype(np.float32) for g in np.gradient(tx))
    dty_dv, dty_du = (g.astype(np.float32) for g in np.gradient(ty))
    tx32, ty32 = tx.astype(np.float32), ty.astype(np.float32)
    print_ = (texture.astype(np.float32) / 255.0) * (white - black) + black
    total = np.zeros(tx.shape, np.float32)
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    for dv in np.float32(offsets):
        for du in np.float32(offsets):
            map_x = tx32 + (du * dtx_du + dv * dtx_dv)
            map_y = ty32 + (du * dty_du + dv * dty_dv)
            total += cv2.remap(
                print_, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=float(background)
            )
    value = np.where(seen, total / np.float32(supersample**2), np.float32(background))
    if psf_sigma > 0:
        value = cv2.GaussianBlur(value, (0, 0), psf_sigma)
    if noise > 0:
        value = value + np.random.default_rng(seed).normal(0.0, noise, value.shape)
    return np.clip(np.rint(value), 0, 255).astype(np.uint8)


def render_chessboard(
    camera: CameraModel,
    board_rotation: ArrayLike,
    board_translation: ArrayLike,
    pattern: tuple[int, int] = (9, 6),
    square: float = 0.02,
    *,
    noise: float = 1.0,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """Grey image of a chessboard seen by ``camera`` (for calibration tests), via this camera's own rays.

    The board lies in its own x-y plane with ``pattern`` = (columns, rows) inner corners at
    (i square, j square, 0); board points map to the world as X = R_b x + t_b. The
    (columns + 1) x (rows + 1) squares have a one-square white margin. Edges are anti-aliased
    analytically: each checker edge ramps over the pixel's footprint on the board.
    """
    board_x, board_y, s = _board_coordinates(camera, board_rotation, board_translation)
    x = board_x / square + 1.0  # in squares; inner corner (0, 0) sits at 1
    y = board_y / square + 1.0
    columns, rows = pattern
    footprint_x = np.hypot(*np.gradient(x))
    footprint_y = np.hypot(*np.gradient(y))
    checker = -_square_wave(x, footprint_x) * _square_wave(y, footprint_y)
    inner = (x >= 0) & (x < columns + 1) & (y >= 0) & (y < rows + 1)
    on_board = (s > 0) & (x >= -1) & (x < columns + 2) & (y >= -1) & (y < rows + 2)
    value = np.where(inner, 127.5 + 97.5 * checker, 225.0)
    value = np.where(on_board, value, 110.0)
    if noise > 0:
        value = value + np.random.default_rng(seed).normal(0.0, noise, value.shape)
    return np.clip(np.rint(value), 0, 255).astype(np.uint8)


def render_charuco(
    camera: CameraModel,
    board_rotation: ArrayLike,
    board_translation: ArrayLike,
    spec,
    *,
    texels_per_square: int = 160,
    noise: float = 1.0,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """Grey image of the ChArUco board ``spec`` (:class:`magman.vision.calibration.CharucoSpec`) seen by ``camera``.

    The board maps to the world as X = R_b x + t_b (board coordinates as in ``spec.corners``),
    printed with a half-square white margin; see :func:`render_board_image`.
    """
    texture, margin = spec.texture(texels_per_square)
    return render_board_image(
        camera, board_rotation, board_translation, texture, texels_per_square / spec.square, (-margin, -margin),
        noise=noise, seed=seed,
    )
