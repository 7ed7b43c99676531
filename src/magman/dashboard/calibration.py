"""The calibration wizard behind the page, on the vision layer's own calibration code.

Three steps, each usable alone, each reporting its reprojection error in pixels:

1. **Intrinsics** (K and distortion) from board images the page uploads: a chessboard
   (``calibrate_intrinsics``) or a ChArUco board (``calibrate_intrinsics_charuco``), exactly as
   ``magman vision calibrate --images`` does.
2. **Platform pose** (R, t) from at least four known points clicked on a captured camera image: the
   coil centres, marked on the printed surface above them (``pose_from_markers``: SQPnP, refined).
3. **Ball colour** thresholds (OpenCV HSV units, ``magman.vision.colors.ColorClass``) with a mask of
   the captured image as preview.

``save`` writes ``camera.toml`` (loads with ``CameraModel.load`` / ``--camera``), ``platform.toml``
(the platform with this camera, loads with ``magman.config.load`` / ``--preset``) and ``colors.toml``
(the picked thresholds per colour) into the wizard's folder.
"""

from __future__ import annotations

import base64
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from magman.errors import MagmanError


def decode_image(data: str | bytes) -> np.ndarray:
    """A BGR image from bytes or a base64 data URL (``data:image/png;base64,...``)."""
    if isinstance(data, str):
        data = base64.b64decode(data.split(",", 1)[1] if data.startswith("data:") else data)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise MagmanError("calibration: an uploaded file is not a readable image")
    return image


def _grid(text: str, what: str) -> tuple[int, int]:
    try:
        columns, rows = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise MagmanError(f"{what} = {text!r}: expected COLUMNSxROWS, e.g. 9x6") from None
    if columns < 2 or rows < 2:
        raise MagmanError(f"{what} = {text!r}: need at least 2x2")
    return columns, rows


class CalibrationWizard:
    """State of one calibration: the camera so far, the captured image, the picked thresholds."""

    def __init__(self, platform: Any, out: Path):
        from magman.vision import CameraModel

        self.platform = platform
        self.out = Path(out)
        self.camera = CameraModel.from_config(platform.camera)
        self.image: np.ndarray | None = None
        self.colors: dict[str, dict[str, float]] = {}
        self.report: dict[str, Any] = {}

    # -- step 1 -------------------------------------------------------------------------------------------
    def intrinsics(self, images: list[Any], *, board: str = "chessboard", pattern: str = "9x6",
                   squares: str = "7x5", square: float = 0.02, marker: float | None = None,
                   dictionary: str = "DICT_5X5_100") -> dict[str, Any]:
        from magman.vision.calibration import CharucoSpec, calibrate_intrinsics, calibrate_intrinsics_charuco

        if not images:
            raise MagmanError("intrinsics: upload at least 3 board images")
        if not square > 0:
            raise MagmanError(f"square = {square}: must be > 0 m")
        frames = [decode_image(image) for image in images]
        if board == "charuco":
            spec = CharucoSpec(_grid(squares, "squares"), square, 0.75 * square if marker is None else marker,
                               dictionary)
            result = calibrate_intrinsics_charuco(frames, spec)
        elif board == "chessboard":
            result = calibrate_intrinsics(frames, _grid(pattern, "pattern"), square)
        else:
            raise MagmanError(f"board = {board!r}: must be chessboard or charuco")
        self.camera = result.camera(like=self.camera)
        self.report["intrinsics"] = report = {
            "board": board, "images": len(frames), "used": len(result.used), "rms_px": float(result.rms),
            "worst_view_px": float(result.view_errors.max()), "K": result.K.tolist(),
            "dist": result.dist.tolist(), "resolution": list(result.resolution)}
        return report

    # -- step 2 -------------------------------------------------------------------------------------------
    def known_points(self) -> list[dict[str, Any]]:
        """The points the page offers to click: coil centres on the printed surface (m)."""
        from magman.geometry import support_profile

        support = support_profile(self.platform.surface)
        positions = np.asarray(self.platform.coil_positions, dtype=float)
        z = support.height_xy(positions)
        return [{"name": f"coil {k}", "x": float(p[0]), "y": float(p[1]), "z": float(h)}
                for k, (p, h) in enumerate(zip(positions, z))]

    def capture(self, image: np.ndarray) -> None:
        """The image the clicks and the mask refer to."""
        self.image = image.copy()

    def pose(self, clicks: list[dict[str, Any]]) -> dict[str, Any]:
        """``clicks``: [{"name": "coil 5", "u": px, "v": px}, ...] (>= 4) -> pose and errors (px)."""
        from magman.vision.calibration import pose_from_markers

        points = {p["name"]: p for p in self.known_points()}
        unknown = [c.get("name") for c in clicks if c.get("name") not in points]
        if unknown:
            raise MagmanError(f"pose: unknown point {unknown[0]!r}")
        if len(clicks) < 4:
            raise MagmanError(f"pose: click at least 4 known points (got {len(clicks)})")
        pixels = np.array([[float(c["u"]), float(c["v"])] for c in clicks])
        world = np.array([[points[c["name"]][k] for k in ("x", "y", "z")] for c in clicks])
        result = pose_from_markers(self.camera, pixels, world)
        self.camera = self.camera.with_pose(result.R, result.t)
        self.report["pose"] = report = {
            "points": len(clicks), "rms_px": result.rms, "worst_px": float(result.errors.max()),
            "errors_px": result.errors.tolist(), "R": result.R.tolist(), "t": result.t.tolist(),
            "camera_height_m": float((-result.R.T @ result.t)[2])}
        return report

    # -- step 3 -------------------------------------------------------------------------------------------
    def mask(self, color: str, hue_low: float, hue_high: float, saturation_min: float,
             value_min: float) -> tuple[bytes, float]:
        """PNG of the thresholds' mask on the captured image, and the share of pixels it accepts."""
        from magman.vision.colors import THRESHOLD_KEYS, ColorClass

        if self.image is None:
            raise MagmanError("colour: capture a camera image first")
        values = dict(zip(THRESHOLD_KEYS, (hue_low, hue_high, saturation_min, value_min)))
        for name, top in THRESHOLD_KEYS.items():
            if not 0 <= values[name] <= top:
                raise MagmanError(f"{name} = {values[name]}: must be between 0 and {top}")
        colour = ColorClass(color, *(float(values[name]) for name in THRESHOLD_KEYS))
        hsv = cv2.cvtColor(self.image, cv2.COLOR_BGR2HSV)
        mask = colour.mask(hsv)
        self.colors[color] = {name: float(value) for name, value in values.items()}
        preview = self.image.copy() // 3
        preview[mask > 0] = (255, 255, 255)
        ok, encoded = cv2.imencode(".png", preview)
        return encoded.tobytes(), float(np.count_nonzero(mask)) / mask.size

    # -- files --------------------------------------------------------------------------------------------
    def save(self) -> dict[str, str]:
        import tomli_w

        from magman import config

        self.out.mkdir(parents=True, exist_ok=True)
        camera_path = self.camera.save(self.out / "camera.toml")
        platform = config.replace(self.platform, camera=self.camera.to_dict())
        platform_path = self.out / "platform.toml"
        platform_path.write_text(config.to_toml(platform))
        written = {"camera": str(camera_path), "platform": str(platform_path)}
        if self.colors:
            colors_path = self.out / "colors.toml"
            colors_path.write_text("# ball colour thresholds, OpenCV HSV units (hue 0..180)\n" +
                                   tomli_w.dumps(self.colors))
            written["colors"] = str(colors_path)
        return written
