"""Truncated or corrupt images are refused, not analysed; sources without frames are refused up front."""

import cv2
import numpy as np
import pytest

from magman.cli.main import main
from magman.errors import ConfigError, MagmanError
from magman.vision import CameraModel
from magman.vision.image_files import image_problem, read_image
from magman.vision.sources import ImageFolderSource, VideoFileSource, open_source


@pytest.fixture
def picture():
    rng = np.random.default_rng(3)
    image = np.zeros((120, 160, 3), dtype=np.uint8)
    image[30:90, 40:120] = (200, 40, 40)
    return np.clip(image + rng.integers(0, 30, image.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".bmp"])
def test_whole_images_read_and_cut_ones_are_refused(tmp_path, picture, suffix):
    path = tmp_path / f"frame{suffix}"
    assert cv2.imwrite(str(path), picture)
    whole = read_image(path)
    assert whole.shape == picture.shape
    data = path.read_bytes()
    for keep in (len(data) // 2, len(data) - 3):
        cut = tmp_path / f"cut{keep}{suffix}"
        cut.write_bytes(data[:keep])
        # OpenCV alone would decode a cut JPEG with the missing rows filled in
        with pytest.raises(MagmanError, match="truncated"):
            read_image(cut)


def test_a_flipped_byte_in_a_png_fails_its_chunk_crc(tmp_path, picture):
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), picture)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(MagmanError, match="corrupt PNG .*CRC"):
        read_image(path)


def test_not_an_image_and_empty_files(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "text.png").write_text("hello")
    assert image_problem(b"") == "empty file"
    with pytest.raises(MagmanError, match="empty file"):
        read_image(tmp_path / "empty.png")
    with pytest.raises(MagmanError, match="not a readable image"):
        read_image(tmp_path / "text.png")


def test_vision_detect_refuses_a_cut_frame_with_exit_2(tmp_path, picture, capsys):
    path = tmp_path / "frame.jpg"
    cv2.imwrite(str(path), np.zeros((480, 640, 3), dtype=np.uint8))
    path.write_bytes(path.read_bytes()[:-200])
    assert main(["vision", "detect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "truncated JPEG" in err and err.count("\n") == 1


def test_an_image_folder_source_with_a_cut_frame_stops_at_it(tmp_path, picture):
    for index in range(3):
        cv2.imwrite(str(tmp_path / f"f{index}.png"), picture)
    (tmp_path / "f2.png").write_bytes((tmp_path / "f2.png").read_bytes()[:100])
    source = ImageFolderSource(tmp_path)
    assert source.read() is not None and source.read() is not None
    with pytest.raises(MagmanError, match="f2.png: truncated PNG"):
        source.read()


def test_sources_without_frames_are_refused_when_opened(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no images here")
    with pytest.raises(MagmanError, match="no image files"):
        open_source(str(empty))
    video = tmp_path / "empty.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 45.0, (64, 48))
    if not writer.isOpened():
        pytest.skip("no video encoder in this OpenCV build")
    writer.release()
    if video.exists():
        with pytest.raises(MagmanError, match="no frames|cannot be opened"):
            VideoFileSource(video)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00" * 1000)
    with pytest.raises(MagmanError):
        VideoFileSource(junk)
    # before the loop and before any port is opened: a one-line refusal
    code = main(["run", "--coils", "serial:/dev/nonexistent-board", "--camera", str(empty),
                 "--out", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert code == 2 and "no image files" in err and not (tmp_path / "runs").exists()


def test_camera_files_get_the_platform_file_guards(tmp_path):
    path = tmp_path / "camera.toml"
    path.write_bytes(b"\xff\xfe rate = 45")
    with pytest.raises(ConfigError, match="not UTF-8"):
        CameraModel.load(path)
    path.write_text("[" * 5000)
    with pytest.raises(ConfigError, match="nested too deeply|not valid TOML"):
        CameraModel.load(path)
    with pytest.raises(ConfigError, match="is a directory"):
        CameraModel.load(tmp_path)
