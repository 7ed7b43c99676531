"""Camera model (OpenCV conventions, files) and the ray cast onto the centre surface."""

import cv2
import numpy as np
import pytest

from magman import config
from magman.errors import ConfigError
from magman.geometry import centre_profile
from magman.vision import (
    CameraModel,
    apply_homography,
    cast_to_plane,
    cast_to_surface,
    intersect_profile,
    plane_homography,
    polygon_centroid,
    thesis_rim_correction,
)

PLATFORM = config.load("filip2015")
PROFILE = centre_profile(PLATFORM.surface, PLATFORM.ball.radius)
FLAT = config.load("flat")
FLAT_PROFILE = centre_profile(FLAT.surface, FLAT.ball.radius)
DISTORTION = (-0.28, 0.11, 0.0012, -0.0008, -0.02)

CAMERAS = {
    "axis": CameraModel.from_config(PLATFORM.camera),
    "tilted": CameraModel.look_at((0.06, -0.12, 0.36), (0.01, 0.0, 0.0), dist=DISTORTION),
    "oblique": CameraModel.look_at((-0.25, 0.05, 0.25), (0.0, 0.0, 0.0), up=(0, 0, 1), focal=700.0),
}


def surface_points(profile, count=400, seed=0, rho_min=0.0):
    rng = np.random.default_rng(seed)
    rho = np.sqrt(rng.uniform((rho_min / profile.rho_max) ** 2, 0.98, count)) * profile.rho_max
    phi = rng.uniform(0, 2 * np.pi, count)
    return profile.point_xy(np.column_stack([rho * np.cos(phi), rho * np.sin(phi)]))


@pytest.mark.parametrize("name", list(CAMERAS))
def test_projection_matches_opencv_and_rays_pass_through_the_points(name):
    camera = CAMERAS[name]
    points = np.random.default_rng(1).uniform([-0.1, -0.1, -0.02], [0.1, 0.1, 0.03], (500, 3))
    rvec, _ = cv2.Rodrigues(camera.R)
    reference, _ = cv2.projectPoints(points, rvec, camera.t, camera.K, camera.dist)
    pixels = camera.project(points)
    np.testing.assert_allclose(pixels, reference[:, 0], atol=1e-9)
    origins, directions = camera.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, atol=1e-12)
    offset = points - origins
    miss = np.linalg.norm(np.cross(offset, directions), axis=-1)
    assert np.max(miss) < 1e-9  # metres: back-projection inverts the distortion exactly
    np.testing.assert_allclose(camera.project(origins + 0.3 * directions), pixels, atol=1e-7)


def test_strong_distortion_round_trip_and_batch_shapes():
    camera = CameraModel.look_at((0, 0, 0.4), dist=(-0.4, 0.2, 0.003, 0.002, -0.05))
    u, v = np.meshgrid(np.linspace(0, 639, 17), np.linspace(0, 479, 13))
    pixels = np.stack([u, v], axis=-1)  # (13, 17, 2)
    normalized = camera.normalized(pixels)
    assert normalized.shape == pixels.shape
    np.testing.assert_allclose(camera.project_normalized(normalized), pixels, atol=1e-8)
    assert np.all(np.isnan(camera.project(np.array([[0.0, 0.0, 1.0]]))))  # behind the camera


def test_pixel_centres_are_integers_and_scaling_keeps_them():
    camera = CAMERAS["axis"]
    on_axis = camera.project(np.zeros(3))
    np.testing.assert_allclose(on_axis, [319.5, 239.5])  # image centre of a 640 x 480 frame
    half = camera.scaled(0.5)
    assert half.resolution == (320, 240)
    point = np.array([0.03, -0.02, 0.0])
    # A pixel u maps to (u + 0.5) s - 0.5 when the image is resized by s.
    np.testing.assert_allclose(half.project(point), (camera.project(point) + 0.5) * 0.5 - 0.5, atol=1e-12)


def test_camera_file_round_trip_and_errors(tmp_path):
    camera = CAMERAS["tilted"]
    path = camera.save(tmp_path / "camera.toml")
    loaded = CameraModel.load(path)
    for key in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(getattr(loaded, key), getattr(camera, key), atol=1e-15)
    assert loaded.resolution == camera.resolution and loaded.latency == camera.latency
    preset = CameraModel.from_config(PLATFORM.camera)
    assert preset.rate == 45.0 and preset.exposure == 0.0075 and preset.latency == 0.0261
    np.testing.assert_allclose(preset.centre, [0.0, 0.0, 0.385])
    bad = tmp_path / "bad.toml"
    bad.write_text("R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\n")
    with pytest.raises(ConfigError, match="R"):
        CameraModel.load(bad)
    with pytest.raises(ConfigError, match="no such"):
        CameraModel.load(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", list(CAMERAS))
@pytest.mark.parametrize("region", ["flat", "rim"])
def test_cast_lands_on_the_surface_and_projects_back(name, region):
    camera = CAMERAS[name]
    rho_min = 0.0 if region == "flat" else PROFILE.flat_radius + 0.002
    points = surface_points(PROFILE, rho_min=rho_min, seed=3)
    if region == "flat":
        points = points[np.hypot(points[:, 0], points[:, 1]) < PROFILE.flat_radius]
    # Keep the points the camera sees without the surface hiding them in front.
    pixels = camera.project(points)
    hits = cast_to_surface(camera, pixels, PROFILE)
    visible = np.linalg.norm(hits - points, axis=-1) < 1e-6
    assert visible.mean() > (0.6 if name == "oblique" else 0.999)
    found = hits[np.all(np.isfinite(hits), axis=-1)]
    rho = np.hypot(found[:, 0], found[:, 1])
    np.testing.assert_allclose(found[:, 2], PROFILE.height(rho), atol=1e-11)
    np.testing.assert_allclose(camera.project(found), pixels[np.all(np.isfinite(hits), axis=-1)], atol=1e-6)
    # What is not the point itself is a nearer hit on the same ray (the surface hides the point).
    hidden = ~visible & np.all(np.isfinite(hits), axis=-1)
    if np.any(hidden):
        hit_distance = np.linalg.norm(hits[hidden] - camera.centre, axis=-1)
        nearer = hit_distance < np.linalg.norm(points[hidden] - camera.centre, axis=-1)
        assert np.all(nearer)


def test_flat_surface_and_misses():
    camera = CAMERAS["tilted"]
    points = surface_points(FLAT_PROFILE, seed=4)
    hits = cast_to_surface(camera, camera.project(points), FLAT_PROFILE)
    np.testing.assert_allclose(hits, points, atol=1e-10)
    # A ray past the build radius or pointing up finds nothing.
    origins = np.array([[0.0, 0.0, 0.4], [0.0, 0.0, 0.4], [0.0, 0.0, 0.4]])
    directions = np.array([[1.0, 0.0, -0.1], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    hits = intersect_profile(origins, directions, PROFILE)
    assert np.all(np.isnan(hits[:2])) and np.allclose(hits[2], 0.0, atol=1e-13)


def test_nearest_hit_first_from_inside_the_bowl():
    # A ray from a low point above the flat towards the far rim crosses the flat (not hit: the
    # ray stays above it) and meets the rim: the first crossing is the answer.
    origin = np.array([-0.05, 0.0, 0.005])
    target = PROFILE.point_xy(np.array([[0.08, 0.0]]))[0]
    hit = intersect_profile(origin, target - origin, PROFILE)
    np.testing.assert_allclose(hit, target, atol=1e-10)


def test_blob_centroid_correction_removes_the_perspective_offset():
    camera = CAMERAS["axis"]
    points = surface_points(PROFILE, seed=5, rho_min=0.06)
    blobs = camera.sphere_image_centre(points, 0.015)
    uncorrected = cast_to_surface(camera, blobs, PROFILE)
    corrected = cast_to_surface(camera, blobs, PROFILE, ball_radius=0.015)
    assert np.max(np.linalg.norm(uncorrected - points, axis=-1)) > 5e-5  # the bias is real (~0.1 mm)
    assert np.max(np.linalg.norm(corrected - points, axis=-1)) < 1e-7


def test_thesis_homography_and_eq_4_8_correction_for_a_camera_on_the_axis():
    camera = CAMERAS["axis"]
    points = surface_points(PROFILE, seed=6, rho_min=PROFILE.flat_radius + 0.001)
    pixels = camera.project(points)
    homography = plane_homography(camera)
    plane = apply_homography(np.linalg.inv(homography), pixels)
    np.testing.assert_allclose(plane, cast_to_plane(camera, pixels)[:, :2], atol=1e-12)
    error = np.linalg.norm(plane - points[:, :2], axis=-1)
    assert 0.5e-3 < np.max(error) < 8e-3  # the homography misplaces balls on the rim by mm
    corrected = thesis_rim_correction(plane, PROFILE, camera_height=camera.centre[2])
    np.testing.assert_allclose(corrected, points, atol=1e-10)  # exact for the on-axis camera
    flat = surface_points(PROFILE, seed=7)[:50] * [0.5, 0.5, 0.0]
    np.testing.assert_allclose(thesis_rim_correction(flat[:, :2], PROFILE, 0.385), flat, atol=1e-15)


def test_thesis_correction_is_wrong_for_a_tilted_camera_but_the_ray_cast_is_not():
    camera = CAMERAS["tilted"]
    points = surface_points(PROFILE, seed=8, rho_min=PROFILE.flat_radius + 0.005)
    pixels = camera.project(points)
    plane = cast_to_plane(camera, pixels)[:, :2]
    thesis = thesis_rim_correction(plane, PROFILE, camera_height=camera.centre[2])
    exact = cast_to_surface(camera, pixels, PROFILE)
    assert np.nanmax(np.linalg.norm(thesis - points, axis=-1)) > 1e-3
    assert np.nanmax(np.linalg.norm(exact - points, axis=-1)) < 1e-9


@pytest.mark.parametrize("preset", ["filip2015", "flat"])
def test_compiled_and_numpy_ray_casts_agree(preset):
    platform = config.load(preset)
    profile = centre_profile(platform.surface, platform.ball.radius)
    camera = CAMERAS["tilted"]
    u, v = np.meshgrid(np.linspace(0, 639, 41), np.linspace(0, 479, 31))
    origins, directions = camera.rays(np.stack([u, v], axis=-1))
    fast = intersect_profile(origins, directions, profile)
    reference = intersect_profile(origins, directions, profile, compiled=False)
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(reference))
    np.testing.assert_allclose(fast, reference, atol=1e-12, equal_nan=True)


def test_sphere_image_centre_closed_form_matches_the_sampled_outline():
    camera = CAMERAS["axis"]
    points = surface_points(PROFILE, count=50, seed=9)
    closed = camera.sphere_image_centre(points, 0.015)
    sampled = polygon_centroid(camera.sphere_outline(points, 0.015, samples=2048))
    np.testing.assert_allclose(closed, sampled, atol=1e-6)
    assert np.max(np.linalg.norm(closed - camera.project(points), axis=-1)) > 0.2  # outward offset on the rim


@pytest.mark.parametrize("name", list(CAMERAS))
@pytest.mark.parametrize("preset", ["filip2015", "flat"])
def test_compiled_pixel_to_world_mapping_matches_the_numpy_path(name, preset):
    # The one-kernel cast (undistortion, ray, root, blob-centroid correction) against the vectorized
    # camera methods: same hits and misses, same centres to round-off, for any pose and distortion.
    platform = config.load(preset)
    profile = centre_profile(platform.surface, platform.ball.radius)
    camera = CAMERAS[name]
    points = surface_points(profile, count=150, seed=11)
    blobs = camera.sphere_image_centre(points, platform.ball.radius)
    stray = np.random.default_rng(12).uniform([0, 0], [639, 479], (50, 2))  # many of these miss the surface
    pixels = np.concatenate([blobs[np.all(np.isfinite(blobs), axis=-1)], stray])
    for ball_radius in (None, platform.ball.radius):
        fast = cast_to_surface(camera, pixels, profile, ball_radius=ball_radius)
        reference = cast_to_surface(camera, pixels, profile, ball_radius=ball_radius, compiled=False)
        np.testing.assert_array_equal(np.isnan(fast), np.isnan(reference))
        np.testing.assert_allclose(fast, reference, atol=1e-11, equal_nan=True)
    assert fast.reshape(-1).size and (
        cast_to_surface(camera, pixels.reshape(10, -1, 2), profile).shape == (10, len(pixels) // 10, 3)
    )
