"""`magman vision ...` and `magman figures thesis-ch4` through the real entry point; frame sources."""

import json

import cv2
import numpy as np
import pytest

from magman import config
from magman.cli.main import main
from magman.geometry import centre_profile
from magman.vision import CameraModel, Renderer
from magman.vision.calibration import write_markers
from magman.vision.sources import ImageFolderSource, SimulatorSource, VideoFileSource, open_source


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    args = ["vision", "render", "--out", str(folder), "--count", "3", "--balls", "2", "--seed", "5", "--json"]
    assert main(args) == 0
    return folder


def test_render_writes_frames_truth_and_camera(rendered):
    truth = json.loads((rendered / "truth.json").read_text())
    assert len(truth["frames"]) == 3 and len(truth["frames"][0]["balls"]) == 2
    assert (rendered / "frame_0002.png").is_file() and (rendered / "camera.toml").is_file()


def test_detect_json_format_and_world_centres(rendered, capsys):
    capsys.readouterr()
    images = [str(rendered / f"frame_{i:04d}.png") for i in range(3)]
    assert main(["vision", "detect", *images, "--camera", str(rendered / "camera.toml"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    truth = json.loads((rendered / "truth.json").read_text())["frames"]
    assert [r["image"] for r in result] == images
    for entry, frame in zip(result, truth):
        assert len(entry["balls"]) == 2
        for ball in entry["balls"]:
            assert set(ball) == {"color", "u", "v", "x", "y", "z", "quality"}
            (match,) = [b for b in frame["balls"] if b["color"] == ball["color"]]
            assert np.hypot(ball["u"] - match["u"], ball["v"] - match["v"]) < 0.1
            assert np.linalg.norm([ball[k] - match[k] for k in "xyz"]) < 1e-4  # metres
    # --balls limits the count; the thesis detector answers in the same format.
    assert main(["vision", "detect", images[0], "--balls", "1", "--detector", "thesis", "--json"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    assert len(entry["balls"]) == 1


def test_detect_user_errors(tmp_path, capsys):
    assert main(["vision", "detect", str(tmp_path / "missing.png")]) == 2
    assert "no such image" in capsys.readouterr().err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((100, 120, 3), 255, np.uint8))
    assert main(["vision", "detect", str(small)]) == 2
    assert "camera is 640x480" in capsys.readouterr().err


def test_evaluate_against_truth_and_hough(rendered, capsys):
    capsys.readouterr()
    assert main(["vision", "evaluate", str(rendered), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reference"] == "truth" and report["statistics_px"]["matched"] == 6
    assert report["statistics_px"]["mean_abs"] < 0.05
    assert report["hough_vs_truth_px"]["mean_abs"] > report["statistics_px"]["mean_abs"]
    assert main(["vision", "evaluate", str(rendered), "--reference", "hough", "--detector", "thesis", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reference"] == "hough"


def test_calibrate_pose_from_markers(tmp_path, capsys):
    platform = config.load("filip2015")
    truth = CameraModel.look_at((0.008, -0.004, 0.385), (0.002, 0.0, 0.0), focal=800.0)
    angles = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    world = np.column_stack([0.11 * np.cos(angles), 0.11 * np.sin(angles), np.full(10, -0.015)])
    markers = write_markers(tmp_path / "markers.csv", truth.project(world), world)
    out = tmp_path / "camera.toml"
    capsys.readouterr()
    assert main(["vision", "calibrate", "--markers", str(markers), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["pose"]["rms_px"] < 1e-3
    np.testing.assert_allclose(CameraModel.load(out).centre, truth.centre, atol=1e-5)
    assert CameraModel.load(out).latency == platform.camera.latency
    assert main(["vision", "calibrate", "--out", str(out)]) == 2
    assert "nothing to calibrate" in capsys.readouterr().err


def test_calibrate_intrinsics_from_charuco_images(tmp_path, capsys):
    from scipy.spatial.transform import Rotation

    from magman.vision.calibration import CharucoSpec
    from magman.vision.render import render_charuco

    truth = CameraModel(
        K=[[790.0, 0.0, 318.0], [0.0, 792.0, 241.0], [0.0, 0.0, 1.0]], dist=[-0.15, 0.05, 0, 0, 0], R=np.eye(3),
        t=np.zeros(3),
    )
    spec = CharucoSpec((6, 4), 0.035, 0.026, "DICT_4X4_50")
    rng = np.random.default_rng(2)
    folder = tmp_path / "boards"
    folder.mkdir()
    for index in range(4):
        rotation = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        centre = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.38, 0.48)])
        image = render_charuco(truth, rotation, centre - rotation @ np.array([0.105, 0.07, 0.0]), spec, seed=index)
        cv2.imwrite(str(folder / f"view_{index}.png"), image)
    out = tmp_path / "camera.toml"
    args = ["vision", "calibrate", "--images", str(folder), "--board", "charuco", "--squares", "6x4",
            "--square", "0.035", "--marker", "0.026", "--dictionary", "DICT_4X4_50", "--fix-k3", "--out", str(out)]
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["intrinsics"]
    assert report["board"] == "charuco" and report["used"] == 4 and report["rms_px"] < 0.1
    np.testing.assert_allclose(np.diag(CameraModel.load(out).K)[:2], [790.0, 792.0], rtol=5e-3)
    assert main([*args[:-2], "--squares", "6", "--out", str(out)]) == 2
    assert "COLUMNSxROWS" in capsys.readouterr().err
    board = tmp_path / "board.png"
    board_args = ["vision", "charuco-board", "--out", str(board), "--squares", "6x4", "--square", "0.035"]
    assert main(board_args) == 0
    printed = cv2.imread(str(board), cv2.IMREAD_GRAYSCALE)
    # 413 px per square at 300 dpi, half-square margins.
    assert printed is not None and printed.shape[1] == 6 * 413 + 2 * 206


def test_figures_thesis_ch4(tmp_path, capsys):
    assert main(["figures", "thesis-ch4", "--out", str(tmp_path), "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    assert len(files) == 8 and all((tmp_path / f).exists() or (tmp_path / f).is_absolute() for f in files)
    caption = (tmp_path / "fig4_2_correction.txt").read_text()
    assert "eq. 4.8" in caption and "exact ray cast" in caption


def test_sources_folder_video_and_simulator(tmp_path, rendered):
    with ImageFolderSource(rendered, rate=45.0) as source:
        frames = list(source)
    assert len(frames) == 3 and frames[1].t == pytest.approx(1 / 45)
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 45.0, (640, 480))
    if not writer.isOpened():
        pytest.skip("no video encoder in this OpenCV build")
    for frame in frames:
        writer.write(frame.image)
    writer.release()
    with open_source(str(video)) as source:
        assert isinstance(source, VideoFileSource)
        times = [frame.t for frame in source]
    assert len(times) == 3 and times == sorted(times)
    platform = config.load("filip2015")
    camera = CameraModel.from_config(platform.camera)
    profile = centre_profile(platform.surface, platform.ball.radius)
    renderer = Renderer(camera, platform.surface, platform.ball.radius)
    source = SimulatorSource(renderer, lambda t: profile.point_xy(np.array([[0.1 * t, 0.0]])), ["blue"], count=2)
    sim = list(source)
    assert [f.index for f in sim] == [0, 1] and sim[1].t == pytest.approx(1 / camera.rate)
    assert sim[1].truth.centres[0, 0] == pytest.approx(0.1 * (1 / camera.rate + camera.exposure / 2))
