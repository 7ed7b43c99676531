"""Camera calibration: intrinsics from chessboard or ChArUco images, the platform pose from markers,
and the thesis-style plane homography for comparison.

* Intrinsics: ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` on each image, or
  ``cv2.aruco.CharucoDetector`` for a ChArUco board (a chessboard whose white squares carry ArUco
  markers: every corner is identified, so boards seen partly, cut by the image border or at
  steep angles still count), then ``cv2.calibrateCamera`` (K and the five distortion
  coefficients k1 k2 p1 p2 k3).
* Pose: markers (or ball positions) at known world points on or around the surface and their
  measured pixels; ``cv2.solvePnP`` (SQPnP for the start, Levenberg-Marquardt refinement) gives
  R, t with x_cam = R x_world + t.
* Plane homography: ``cv2.findHomography`` between pixels and plane coordinates (x, y), what the
  thesis's vision used; it cannot represent points off the plane (the rim).

Marker files are CSV with a header ``u,v,x,y,z`` (pixels, metres); ``#`` starts a comment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .camera import CameraModel

Array = NDArray[np.float64]


def board_points(pattern: tuple[int, int], square: float) -> Array:
    """Inner-corner coordinates (N, 3) of a chessboard with ``pattern`` = (columns, rows), z = 0, row-major."""
    columns, rows = pattern
    j, i = np.mgrid[0:rows, 0:columns]
    return np.column_stack([i.ravel() * square, j.ravel() * square, np.zeros(i.size)])


def find_chessboard(image: NDArray[np.uint8], pattern: tuple[int, int]) -> Array | None:
    """Sub-pixel inner corners (N, 2) in the order of :func:`board_points`, or None if not found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    corners = corners.reshape(-1, 2).astype(float)
    # OpenCV may report the grid starting from either end; make the first corner the top-left one.
    if corners[0, 1] + corners[0, 0] > corners[-1, 1] + corners[-1, 0]:
        corners = corners[::-1].copy()
    return corners


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares`` = (columns, rows) of chessboard squares of side ``square`` (m),
    ArUco markers of side ``marker`` (m) from the OpenCV dictionary ``dictionary`` in the white ones.

    Board coordinates (OpenCV's): origin at the outer top-left corner of the printed squares,
    x along the columns, y along the rows, z = 0 on the board; the (columns - 1) x (rows - 1)
    inner corners are :attr:`corners`, indexed by the ids the detector reports.
    """

    squares: tuple[int, int] = (7, 5)
    square: float = 0.03
    marker: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        columns, rows = (int(n) for n in self.squares)
        object.__setattr__(self, "squares", (columns, rows))
        if columns < 3 or rows < 3:
            raise MagmanError(f"charuco squares = {columns}x{rows}: need at least 3x3 squares")
        if not 0 < self.marker < self.square:
            raise MagmanError(
                f"charuco marker = {self.marker} m: must be > 0 and smaller than the square ({self.square} m)"
            )
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            known = ", ".join(name for name in dir(cv2.aruco) if name.startswith("DICT_"))
            raise MagmanError(f"charuco dictionary = {self.dictionary!r}: unknown (known: {known})")
        markers = len(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList)
        if markers < columns * rows // 2:
            raise MagmanError(
                f"charuco dictionary {self.dictionary} has {markers} markers: "
                f"a {columns}x{rows} board needs {columns * rows // 2}"
            )

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (made afresh: OpenCV objects are not shared between threads)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, float(self.square), float(self.marker), dictionary)

    @property
    def corners(self) -> Array:
        """Inner-corner coordinates (N, 3) on the board (m), row by row; row i has id i."""
        return np.asarray(self.board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def texture(self, texels_per_square: int = 100, margin_squares: float = 0.5) -> tuple[NDArray[np.uint8], float]:
        """The print (rows, columns of texels) with a white margin, and the margin (m) around the squares.

        Squares span exactly ``texels_per_square`` texels, so their corners lie on texel edges.
        """
        columns, rows = self.squares
        margin = int(round(margin_squares * texels_per_square))
        size = (columns * texels_per_square + 2 * margin, rows * texels_per_square + 2 * margin)
        image = self.board().generateImage(size, marginSize=margin, borderBits=1)
        return image, margin * self.square / texels_per_square


def find_charuco(
    image: NDArray[np.uint8], spec: CharucoSpec, min_corners: int = 6
) -> tuple[Array, NDArray[np.int64]] | None:
    """Sub-pixel ChArUco corners (N, 2) and their ids (N,), or None if fewer than ``min_corners`` are found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(gray)
    if corners is None or ids is None or len(ids) < min_corners:
        return None
    corners = corners.reshape(-1, 2).astype(np.float32)
    # The detector's own refinement leaves up to ~0.3 px on steep views; cornerSubPix in a window
    # that stays inside the white gap between the corner and the nearest marker (a marker edge
    # in the window would pull the corner) brings it to ~0.05-0.1 px on rendered boards.
    gaps = np.linalg.norm(corners[:, None] - corners[None], axis=-1) + np.eye(len(corners)) * 1e9
    square_px = float(np.median(gaps.min(axis=1)))
    gap_px = 0.5 * (spec.square - spec.marker) / spec.square * square_px
    half = int(np.clip(np.floor(0.8 * gap_px), 2, 5))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(float), ids.reshape(-1).astype(np.int64)


@dataclass
class IntrinsicCalibration:
    """Result of :func:`calibrate_intrinsics`: K, dist, the RMS reprojection error and per-view errors (px)."""

    K: Array
    dist: Array
    rms: float
    view_errors: Array
    used: list[int]
    resolution: tuple[int, int]

    def camera(self, like: CameraModel | None = None) -> CameraModel:
        """A camera with these intrinsics; pose and timing from ``like``, else the camera frame as world."""
        if like is None:
            return CameraModel(K=self.K, dist=self.dist, R=np.eye(3), t=np.zeros(3), resolution=self.resolution)
        return CameraModel(self.K, self.dist, like.R, like.t, self.resolution, like.rate, like.exposure, like.latency)


def calibrate_intrinsics(
    images: Sequence[NDArray[np.uint8]],
    pattern: tuple[int, int],
    square: float,
    *,
    fix_k3: bool = False,
) -> IntrinsicCalibration:
    """Calibrate K and dist from chessboard images (``cv2.calibrateCamera``); MagmanError if < 3 boards found."""
    object_points, image_points, used = [], [], []
    resolution = None
    template = board_points(pattern, square).astype(np.float32)
    for index, image in enumerate(images):
        resolution = (image.shape[1], image.shape[0])
        corners = find_chessboard(image, pattern)
        if corners is not None:
            object_points.append(template)
            image_points.append(corners.astype(np.float32)[:, None, :])
            used.append(index)
    if len(used) < 3:
        raise MagmanError(
            f"chessboard {pattern[0]}x{pattern[1]} found in {len(used)} of {len(images)} images: need at least 3"
        )
    return _calibrate(object_points, image_points, used, resolution, fix_k3)


def calibrate_intrinsics_charuco(
    images: Sequence[NDArray[np.uint8]],
    spec: CharucoSpec,
    *,
    fix_k3: bool = False,
    min_corners: int = 6,
) -> IntrinsicCalibration:
    """Calibrate K and dist from ChArUco images (each view may show part of the board).

    A view counts if at least ``min_corners`` identified corners are found; MagmanError if
    fewer than 3 views count.
    """
    object_points, image_points, used = [], [], []
    resolution = None
    template = spec.corners.astype(np.float32)
    for index, image in enumerate(images):
        resolution = (image.shape[1], image.shape[0])
        found = find_charuco(image, spec, min_corners)
        if found is not None:
            corners, ids = found
            object_points.append(template[ids])
            image_points.append(corners.astype(np.float32)[:, None, :])
            used.append(index)
    if len(used) < 3:
        columns, rows = spec.squares
        raise MagmanError(
            f"charuco board {columns}x{rows} squares ({spec.dictionary}) found in {len(used)} of {len(images)} images: "
            "need at least 3"
        )
    return _calibrate(object_points, image_points, used, resolution, fix_k3)


def _calibrate(
    object_points: list, image_points: list, used: list[int], resolution, fix_k3: bool
) -> IntrinsicCalibration:
    """``cv2.calibrateCamera`` on the views' correspondences, with the per-view RMS reprojection errors."""
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, resolution, None, None, flags=flags)
    errors = []
    for obj, img, rvec, tvec in zip(object_points, image_points, rvecs, tvecs):
        projected, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
        errors.append(float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=-1)))))
    return IntrinsicCalibration(
        np.asarray(k, float), np.asarray(dist, float).ravel()[:5], float(rms), np.array(errors), used, resolution
    )


@dataclass
class PoseCalibration:
    """Result of :func:`pose_from_markers`: R, t and the reprojection errors (px) of the markers."""

    R: Array
    t: Array
    errors: Array

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.errors**2)))


def pose_from_markers(camera: CameraModel, pixels: ArrayLike, world: ArrayLike) -> PoseCalibration:
    """Pose (R, t) of the camera from >= 4 markers at known ``world`` points (N, 3) seen at ``pixels`` (N, 2)."""
    pixels = np.ascontiguousarray(np.asarray(pixels, dtype=float).reshape(-1, 2))
    world = np.ascontiguousarray(np.asarray(world, dtype=float).reshape(-1, 3))
    if len(pixels) != len(world) or len(pixels) < 4:
        raise MagmanError(f"markers: need >= 4 pixel/world pairs, got {len(pixels)} pixels and {len(world)} points")
    ok, rvec, tvec = cv2.solvePnP(world, pixels, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise MagmanError("markers: solvePnP found no pose")
    rvec, tvec = cv2.solvePnPRefineLM(world, pixels, camera.K, camera.dist, rvec, tvec)
    rotation, _ = cv2.Rodrigues(rvec)
    posed = camera.with_pose(rotation, tvec.ravel())
    errors = np.linalg.norm(posed.project(world) - pixels, axis=-1)
    return PoseCalibration(rotation, tvec.ravel(), errors)


def fit_plane_homography(pixels: ArrayLike, plane_points: ArrayLike) -> tuple[Array, Array]:
    """Least-squares homography H with pixels ~ H (x, y, 1) (``cv2.findHomography``) and its pixel errors."""
    pixels = np.ascontiguousarray(np.asarray(pixels, dtype=float).reshape(-1, 2))
    plane = np.ascontiguousarray(np.asarray(plane_points, dtype=float).reshape(-1, 2))
    if len(pixels) < 4:
        raise MagmanError(f"homography: need >= 4 correspondences, got {len(pixels)}")
    h, _ = cv2.findHomography(plane, pixels, 0)
    if h is None:
        raise MagmanError("homography: degenerate correspondences")
    q = plane @ h[:, :2].T + h[:, 2]
    errors = np.linalg.norm(q[:, :2] / q[:, 2:3] - pixels, axis=-1)
    return h, errors


def read_markers(path: str | Path) -> tuple[Array, Array]:
    """Read a marker CSV (header u,v,x,y,z): pixels (N, 2) and world points (N, 3)."""
    path = Path(path)
    try:
        lines = [line.split("#")[0].strip() for line in path.read_text().splitlines()]
    except FileNotFoundError:
        raise MagmanError(f"{path}: no such marker file") from None
    lines = [line for line in lines if line]
    if not lines:
        raise MagmanError(f"{path}: empty marker file")
    header = [h.strip() for h in lines[0].split(",")]
    if header != ["u", "v", "x", "y", "z"]:
        raise MagmanError(f"{path}: header = {lines[0]!r}: must be 'u,v,x,y,z'")
    try:
        rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    except ValueError as error:
        raise MagmanError(f"{path}: {error}") from None
    if rows.ndim != 2 or rows.shape[1] != 5:
        raise MagmanError(f"{path}: every row needs 5 numbers u,v,x,y,z")
    return np.ascontiguousarray(rows[:, :2]), np.ascontiguousarray(rows[:, 2:])


def write_markers(path: str | Path, pixels: ArrayLike, world: ArrayLike) -> Path:
    path = Path(path)
    rows = np.column_stack([np.asarray(pixels, float).reshape(-1, 2), np.asarray(world, float).reshape(-1, 3)])
    path.write_text("u,v,x,y,z\n" + "".join(",".join(f"{x:.9g}" for x in row) + "\n" for row in rows))
    return path
