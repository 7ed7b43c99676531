"""Detection and tracking on rendered frames: sub-pixel accuracy, several balls, holes, edges, empty frames."""

import cv2
import numpy as np
import pytest

from magman import config
from magman.geometry import centre_profile
from magman.vision import BallTracker, CameraModel, Renderer, detect_balls
from magman.vision.annotate import error_statistics, hough_annotate, pick_thresholds
from magman.vision.colors import DEFAULT_COLORS
from magman.vision.detection import secant_mask, thesis_detect

PLATFORM = config.load("filip2015")
PROFILE = centre_profile(PLATFORM.surface, PLATFORM.ball.radius)
CAMERA = CameraModel.from_config(PLATFORM.camera)


@pytest.fixture(scope="module")
def renderer():
    return Renderer(CAMERA, PLATFORM.surface, PLATFORM.ball.radius, seed=1)


def centres(xy):
    return PROFILE.point_xy(np.asarray(xy, dtype=float).reshape(-1, 2))


def nearest_error(detections, truth_pixels):
    found = np.array([[d.u, d.v] for d in detections]).reshape(-1, 2)
    return np.array([np.min(np.linalg.norm(found - p, axis=-1)) for p in truth_pixels])


def test_sub_pixel_accuracy_and_world_error_on_flat_and_rim(renderer):
    rng = np.random.default_rng(2)
    rho = np.concatenate([rng.uniform(0, 0.05, 6), rng.uniform(0.06, 0.09, 6)])
    phi = rng.uniform(0, 2 * np.pi, 12)
    tracker = BallTracker(["blue"], camera=CAMERA, profile=PROFILE)
    pixel_errors, world_errors = [], []
    for r, p in zip(rho, phi):
        truth = centres([r * np.cos(p), r * np.sin(p)])
        frame = renderer.render(truth, ["blue"])
        (detection,) = tracker.detect(frame.image)
        pixel_errors.append(np.hypot(detection.u - frame.pixels[0, 0], detection.v - frame.pixels[0, 1]))
        world_errors.append(np.linalg.norm(detection.world - truth[0]))
        # On the rim the image is an ellipse (up to ~0.3 px off a circle here): geometry, which
        # the quality must not count as a poor edge fit.
        assert 0.9 < detection.quality <= 1.0
    assert np.mean(pixel_errors) < 0.05 and np.max(pixel_errors) < 0.15
    assert np.max(world_errors[6:]) < 1e-4  # rim, with the perspective (blob-centroid) correction


def test_several_balls_by_colour(renderer):
    truth = centres([[0.0, 0.0], [0.06, 0.03], [-0.04, -0.05], [0.02, -0.085]])
    colors = ["blue", "red", "yellow", "green"]
    frame = renderer.render(truth, colors)
    detections = BallTracker(colors, camera=CAMERA).detect(frame.image)
    assert sorted(d.color for d in detections) == sorted(colors)
    for d in detections:
        i = colors.index(d.color)
        assert np.hypot(d.u - frame.pixels[i, 0], d.v - frame.pixels[i, 1]) < 0.1
    # The command-line default (any colour, up to 4 balls) finds the same.
    assert len(detect_balls(frame.image, camera=CAMERA)) == 4


@pytest.mark.parametrize("count", [2, 3])
def test_touching_balls_of_one_colour_are_separated(renderer, count):
    d = 2 * PLATFORM.ball.radius + 1e-4
    layout = np.array([[0.0, 0.0], [d, 0.0], [d / 2, d * np.sqrt(3) / 2]])[:count] + [-0.01, 0.005]
    frame = renderer.render(centres(layout), ["green"] * count)
    detections = BallTracker(["green"] * count, camera=CAMERA).detect(frame.image)
    assert len(detections) == count
    assert np.max(nearest_error(detections, frame.pixels)) < 0.2


def test_empty_frames_give_nothing(renderer):
    frame = renderer.render(np.zeros((0, 3)), [])
    assert BallTracker(["blue", "red"], camera=CAMERA).detect(frame.image) == []
    assert BallTracker(["blue"], camera=CAMERA).update(frame.image) == []
    assert detect_balls(frame.image, camera=CAMERA) == []
    assert thesis_detect(frame.image, ["blue", "red"], 31.0) == []


def test_non_round_and_small_blobs_are_rejected(renderer):
    image = renderer.render(np.zeros((0, 3)), []).image.copy()
    cv2.rectangle(image, (100, 200), (260, 215), (200, 70, 25), -1)  # a blue bar
    cv2.circle(image, (400, 300), 5, (200, 70, 25), -1)  # a blue speck
    assert BallTracker(["blue"], camera=CAMERA).detect(image) == []


def test_specular_highlight_hole(renderer):
    shiny = Renderer(CAMERA, PLATFORM.surface, PLATFORM.ball.radius, specular=2.5, shininess=6.0, seed=3)
    truth = centres([0.02, 0.03])
    frame = shiny.render(truth, ["blue"])
    hsv = cv2.cvtColor(frame.image, cv2.COLOR_BGR2HSV)
    mask = DEFAULT_COLORS["blue"].mask(hsv) > 0
    u, v = frame.pixels[0]
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    inner = (xx - u) ** 2 + (yy - v) ** 2 < (0.7 * frame.radii[0]) ** 2
    assert np.mean(~mask[inner]) > 0.05  # the highlight really punches a hole in the colour mask
    (detection,) = BallTracker(["blue"], camera=CAMERA).detect(frame.image)
    tracker_error = np.hypot(detection.u - u, detection.v - v)
    (thesis,) = thesis_detect(frame.image, ["blue"], frame.radii[0])
    assert tracker_error < 0.1
    assert tracker_error < np.hypot(thesis.u - u, thesis.v - v)


def test_ball_cut_by_the_frame_edge():
    camera = CameraModel.look_at((0.0, 0.0, 0.385), (0, 0, 0), focal=1600.0)
    renderer = Renderer(camera, PLATFORM.surface, PLATFORM.ball.radius, seed=4)
    truth = centres([0.072, 0.01])
    frame = renderer.render(truth, ["red"])
    assert 0.5 < frame.in_frame[0] < 0.9
    (detection,) = BallTracker(["red"], camera=camera).detect(frame.image)
    assert np.hypot(detection.u - frame.pixels[0, 0], detection.v - frame.pixels[0, 1]) < 0.3
    assert detection.quality < 0.95  # fewer rays saw the edge


def test_tracking_follows_a_moving_ball_and_reacquires_it(renderer):
    tracker = BallTracker(["blue", "red"], camera=CAMERA, profile=PROFILE)
    velocity = np.array([0.4, 0.1, 0.0])
    errors = []
    for k in range(8):
        t = k / CAMERA.rate
        positions = centres([[-0.04 + velocity[0] * t, -0.02 + velocity[1] * t], [0.05, 0.05 - 0.2 * t]])
        frame = renderer.render(positions, ["blue", "red"], velocities=[velocity, [0, -0.2, 0]])
        detections = tracker.update(frame.image, t)
        assert [d.track for d in detections] == [0, 1]
        errors.extend(np.hypot(d.u - frame.pixels[d.track, 0], d.v - frame.pixels[d.track, 1]) for d in detections)
        assert all(tr.found for tr in tracker.tracks)
    assert np.max(errors) < 0.25  # motion blur over the 7.5 ms exposure included
    assert tracker.update(renderer.render(np.zeros((0, 3)), []).image) == []
    assert not any(tr.found for tr in tracker.tracks)
    frame = renderer.render(centres([[0.0, 0.0]]), ["red"])
    (again,) = tracker.update(frame.image)
    assert again.track == 1 and np.hypot(again.u - frame.pixels[0, 0], again.v - frame.pixels[0, 1]) < 0.1


def test_thesis_detector_sub_pixel_and_secant_mask(renderer):
    mask = secant_mask(3.0)
    np.testing.assert_allclose(mask, [0, 2 * np.sqrt(5), 2 * np.sqrt(8), 6, 2 * np.sqrt(8), 2 * np.sqrt(5), 0])
    errors = []
    for xy in ([0.0, 0.0], [0.013, -0.021], [0.031, 0.007]):
        frame = renderer.render(centres(xy), ["yellow"])
        (d,) = thesis_detect(frame.image, ["yellow"], float(frame.radii[0]))
        errors.append(np.hypot(d.u - frame.pixels[0, 0], d.v - frame.pixels[0, 1]))
    assert np.max(errors) < 0.5


def test_hough_annotator_evaluation_and_threshold_picking(renderer):
    frames, truths = [], []
    for xy in ([0.0, 0.0], [0.03, 0.02], [-0.02, 0.04], [0.01, -0.045]):
        frame = renderer.render(centres(xy), ["blue"])
        frames.append(frame.image)
        truths.append(frame.pixels)
    annotations = [hough_annotate(image, (25, 38), max_circles=1)[:, :2] for image in frames]
    stats, vectors = error_statistics(annotations, truths, max_distance=10)
    assert stats.matched == 4 and stats.false_positives == 0 and stats.max < 2.0
    best, table = pick_thresholds(
        frames, truths, DEFAULT_COLORS["blue"], 31.0, saturation_grid=(60, 120, 250), value_grid=(40,)
    )
    assert len(table) == 3
    assert best.saturation_min in (60, 120)  # 250 finds nothing
    assert next(row for row in table if row["saturation_min"] == 250)["detection_rate"] == 0.0


def test_ball_locator_returns_world_centres_in_platform_ball_order(renderer):
    from magman.vision import BallLocator

    platform = PLATFORM.with_ball_count(3)
    locator = BallLocator(platform)
    xy = np.array([[0.085, 0.01], [-0.02, 0.03], [0.01, -0.07]])  # the first on the rim
    colors = [ball.color for ball in platform.balls]
    frames = [renderer.render(centres(xy + [0.0004 * k, 0.0]), colors) for k in range(3)]
    for k, frame in enumerate(frames):  # the first frame is a full search, then window tracking
        located = locator.locate(frame.image, t=k / 45)
        assert located.found.all() and np.all(located.quality > 0.5)
        assert np.max(np.linalg.norm(located.centres - frame.centres, axis=-1)) < 2e-4
        np.testing.assert_allclose(located.pixels, frame.pixels, atol=0.15)
    np.testing.assert_allclose(locator(frames[-1].image), frames[-1].centres[:, :2], atol=2e-4)  # the (B, 2) call
    empty = renderer.render(np.empty((0, 3)), [])
    located = locator.locate(empty.image)
    assert not located.found.any() and np.all(located.quality == 0) and np.isnan(locator(empty.image)).all()
