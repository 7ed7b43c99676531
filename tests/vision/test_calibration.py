"""Calibration recovers a known camera from rendered chessboards and markers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magman.errors import MagmanError
from magman.vision import CameraModel
from magman.vision.calibration import (
    CharucoSpec,
    board_points,
    calibrate_intrinsics,
    calibrate_intrinsics_charuco,
    find_charuco,
    find_chessboard,
    fit_plane_homography,
    pose_from_markers,
    read_markers,
    write_markers,
)
from magman.vision.render import render_charuco, render_chessboard

TRUTH = CameraModel(
    K=[[820.0, 0.0, 322.3], [0.0, 815.0, 236.8], [0.0, 0.0, 1.0]],
    dist=[-0.21, 0.09, 0.0008, -0.0005, 0.0],
    R=np.eye(3),
    t=np.zeros(3),
)
PATTERN, SQUARE = (9, 6), 0.02


def board_poses(count, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        rotation = Rotation.from_euler("xyz", rng.uniform(-28, 28, 3), degrees=True).as_matrix()
        centre = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.33, 0.45)])
        yield rotation, centre - rotation @ np.array([0.08, 0.05, 0.0])


@pytest.fixture(scope="module")
def boards():
    return [(r, t, render_chessboard(TRUTH, r, t, PATTERN, SQUARE, seed=i)) for i, (r, t) in enumerate(board_poses(8))]


def test_corners_are_found_at_the_projected_board_corners(boards):
    rotation, translation, image = boards[0]
    corners = find_chessboard(image, PATTERN)
    expected = TRUTH.project(board_points(PATTERN, SQUARE) @ rotation.T + translation)
    assert corners is not None
    assert np.max(np.linalg.norm(corners - expected, axis=-1)) < 0.15


def assert_recovers_truth(result, views, rms, focal_rtol):
    assert result.rms < rms and len(result.used) == views
    np.testing.assert_allclose(result.K[[0, 1], [0, 1]], TRUTH.K[[0, 1], [0, 1]], rtol=focal_rtol)
    np.testing.assert_allclose(result.K[:2, 2], TRUTH.K[:2, 2], atol=1.5)
    # The two cameras map the viewed region of space to the same pixels.
    recovered = result.camera()
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-0.07, 0.07, (300, 2)), rng.uniform(0.35, 0.42, 300)])
    difference = np.linalg.norm(recovered.project(points) - TRUTH.project(points), axis=-1)
    assert np.max(difference) < 1.0  # about the principal-point uncertainty of 8 views


def test_intrinsics_recover_the_camera(boards):
    result = calibrate_intrinsics([image for _, _, image in boards], PATTERN, SQUARE, fix_k3=True)
    assert_recovers_truth(result, len(boards), rms=0.15, focal_rtol=4e-3)


def test_too_few_boards_is_a_user_error():
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(MagmanError, match="found in 0 of 2"):
        calibrate_intrinsics([blank, blank], PATTERN, SQUARE)


def test_pose_from_markers_and_marker_files(tmp_path):
    camera = CameraModel.look_at((0.04, -0.05, 0.38), (0.0, 0.01, 0.0), dist=(-0.1, 0.02, 0, 0, 0))
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    world = np.column_stack([0.12 * np.cos(angles), 0.12 * np.sin(angles), np.where(np.arange(8) % 2, -0.015, 0.01)])
    pixels = camera.project(world) + np.random.default_rng(0).normal(0, 0.05, (8, 2))
    path = write_markers(tmp_path / "markers.csv", pixels, world)
    read_pixels, read_world = read_markers(path)
    np.testing.assert_allclose(read_world, world, atol=1e-9)
    intrinsics_only = camera.with_pose(np.eye(3), np.zeros(3))
    pose = pose_from_markers(intrinsics_only, read_pixels, read_world)
    np.testing.assert_allclose(pose.R, camera.R, atol=2e-3)
    np.testing.assert_allclose(pose.t, camera.t, atol=5e-4)
    assert pose.rms < 0.15
    with pytest.raises(MagmanError, match=">= 4"):
        pose_from_markers(intrinsics_only, read_pixels[:3], read_world[:3])
    (tmp_path / "bad.csv").write_text("u,v,x\n1,2,3\n")
    with pytest.raises(MagmanError, match="header"):
        read_markers(tmp_path / "bad.csv")


def test_plane_homography_fits_a_plane_exactly():
    camera = CameraModel.look_at((0.02, -0.03, 0.4), (0, 0, 0))
    plane = np.random.default_rng(1).uniform(-0.1, 0.1, (20, 2))
    pixels = camera.project(np.column_stack([plane, np.zeros(20)]))
    _, errors = fit_plane_homography(pixels, plane)
    assert np.max(errors) < 1e-4


CHARUCO = CharucoSpec((7, 5), 0.03, 0.022)


def charuco_poses(count, seed=0):
    """Board poses over the field of view, the last two partly outside the image (a chessboard detector fails there)."""
    rng = np.random.default_rng(seed)
    for index in range(count):
        rotation = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        centre = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.38, 0.5)])
        if index >= count - 2:
            centre[0] = (-1) ** index * 0.13  # a third of the board off the image
        yield rotation, centre - rotation @ np.array([0.105, 0.075, 0.0])


@pytest.fixture(scope="module")
def charuco_views():
    return [(r, t, render_charuco(TRUTH, r, t, CHARUCO, seed=i)) for i, (r, t) in enumerate(charuco_poses(8))]


def test_charuco_corners_are_identified_at_the_projected_board_corners(charuco_views):
    partial = 0
    for rotation, translation, image in charuco_views:
        found = find_charuco(image, CHARUCO)
        assert found is not None
        corners, ids = found
        expected = TRUTH.project(CHARUCO.corners[ids] @ rotation.T + translation)
        assert np.max(np.linalg.norm(corners - expected, axis=-1)) < 0.15
        partial += len(ids) < len(CHARUCO.corners)
    assert partial >= 2  # views with part of the board out of the image still count


def test_charuco_intrinsics_recover_the_camera(charuco_views):
    result = calibrate_intrinsics_charuco([image for _, _, image in charuco_views], CHARUCO, fix_k3=True)
    assert_recovers_truth(result, len(charuco_views), rms=0.1, focal_rtol=3e-3)


def test_charuco_user_errors():
    with pytest.raises(MagmanError, match="smaller than the square"):
        CharucoSpec((7, 5), 0.03, 0.03)
    with pytest.raises(MagmanError, match="unknown"):
        CharucoSpec((7, 5), 0.03, 0.02, "DICT_NOPE")
    with pytest.raises(MagmanError, match="needs 55"):
        CharucoSpec((11, 10), 0.03, 0.02, "DICT_4X4_50")
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(MagmanError, match="found in 0 of 3"):
        calibrate_intrinsics_charuco([blank] * 3, CHARUCO)
