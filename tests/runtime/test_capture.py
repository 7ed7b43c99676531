"""Camera capture on the wall clock: rendered frames through the vision tracker, with timestamps."""

import time

import cv2
import numpy as np
import pytest

from magman import config, vision
from magman.errors import MagmanError
from magman.geometry.profiles import centre_profile
from magman.runtime.capture import CaptureBlock, FrameCapture, VisionLocator, open_frame_source
from magman.vision.render import render_frame


@pytest.fixture(scope="module")
def scene():
    platform = config.load("filip2015")
    camera = vision.CameraModel.from_config(platform.camera)
    profile = centre_profile(platform.surface, platform.ball.radius)
    positions = np.array([[0.02, -0.01], [0.0, 0.03], [-0.06, 0.01]])  # the last one on the rim
    frames = []
    for p in positions:
        centre = np.array([[p[0], p[1], float(profile.height(np.hypot(*p)))]])
        frames.append(render_frame(camera, platform.surface, centre, ["blue"]).image)
    # Compile the tracker's numba kernels here, not inside a capture thread racing the wait
    # timeout (on a fresh clone nothing is cached yet), as `magman run` primes it before the clock.
    VisionLocator(platform)(frames[0])
    return platform, positions, frames


class ListSource:
    def __init__(self, frames, stamps=None):
        self.frames, self.stamps, self.index, self.released = list(frames), stamps, 0, False

    def read(self):
        if self.index >= len(self.frames):
            time.sleep(0.01)
            return False, None
        frame = self.frames[self.index]
        stamp = None if self.stamps is None else self.stamps[self.index]
        self.index += 1
        time.sleep(0.005)
        return True, frame if stamp is None else (frame, stamp)

    def release(self):
        self.released = True


def wait_for(capture, count, timeout=20.0):
    found, end = [], time.monotonic() + timeout
    while len(found) < count and time.monotonic() < end:
        m = capture.poll()
        if m is not None:
            found.append(m)
        time.sleep(0.001)
    return found


def test_frames_become_timestamped_world_measurements(scene):
    platform, positions, frames = scene
    latency, exposure = platform.camera.latency, platform.camera.exposure
    capture = FrameCapture(ListSource(frames[:1] * 1), VisionLocator(platform), latency=latency, exposure=exposure,
                           pace=100.0)
    epoch = time.monotonic()
    capture.start(epoch)
    (m,) = wait_for(capture, 1)
    capture.stop()
    assert capture.source.released
    np.testing.assert_allclose(m.positions[0], positions[0], atol=2e-4)
    # Without a stamp from the source: exposure start = arrival - latency, time = its middle.
    assert m.time == pytest.approx(m.arrival - latency + exposure / 2, abs=1e-9)
    assert 0 <= m.arrival <= time.monotonic() - epoch
    assert capture.poll() is None  # each measurement is handed out once


def test_source_stamps_are_used_and_the_rim_is_cast_exactly(scene):
    platform, positions, frames = scene
    epoch = time.monotonic()
    stamps = [epoch + 0.5, epoch + 0.6, epoch + 0.7]
    capture = FrameCapture(ListSource(frames, stamps), VisionLocator(platform), latency=0.0261, exposure=0.0075)
    block = CaptureBlock(capture, 1 / 270)
    assert block.initial_outputs()["measurement"].sequence == -1
    capture.start(epoch)
    found = wait_for(capture, 3)
    capture.stop()
    assert [m.sequence for m in found][-1] == 2
    last = found[-1]
    assert last.time == pytest.approx(0.7 + 0.0075 / 2)
    np.testing.assert_allclose(last.positions[0], positions[2], atol=3e-4)  # on the rim


def test_a_failing_locator_surfaces_in_the_block(scene):
    platform, _, frames = scene

    def broken(image):
        raise RuntimeError("no colour calibration")

    capture = FrameCapture(ListSource(frames), broken, latency=0.02, exposure=0.0075)
    block = CaptureBlock(capture, 1 / 270)
    capture.start(time.monotonic())
    end = time.monotonic() + 5
    while capture.error is None and time.monotonic() < end:
        time.sleep(0.01)
    with pytest.raises(RuntimeError, match="no colour calibration"):
        block.step(0.0, {})
    capture.stop()


def test_video_file_source(scene, tmp_path):
    platform, positions, frames = scene
    path = tmp_path / "balls.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 45.0, (frames[0].shape[1], frames[0].shape[0]))
    for frame in frames:
        writer.write(frame)
    writer.release()
    source = open_frame_source(str(path), platform)
    capture = FrameCapture(source, VisionLocator(platform), latency=0.0261, exposure=0.0075, pace=200.0)
    capture.start(time.monotonic())
    found = wait_for(capture, 3)
    capture.stop()
    assert len(found) >= 1
    # MJPG is lossy: a little looser than on the raw render.
    np.testing.assert_allclose(found[-1].positions[0], positions[found[-1].sequence], atol=5e-4)
    with pytest.raises(MagmanError):
        open_frame_source(str(tmp_path / "missing.avi"), platform)


def test_image_folder_source_plays_at_the_given_pace(scene, tmp_path):
    platform, positions, frames = scene
    for index, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"frame{index:03d}.png"), frame)
    source = open_frame_source(str(tmp_path), platform)
    capture = FrameCapture(source, VisionLocator(platform), latency=0.0261, exposure=0.0075, pace=50.0)
    assert not capture.stamped  # folder times are not wall-clock exposure starts
    started = time.monotonic()
    capture.start(started)
    found = []
    while not capture.ended and time.monotonic() - started < 20:
        m = capture.poll()
        if m is not None:
            found.append(m)
        time.sleep(0.001)
    m = capture.poll()
    found += [m] if m is not None else []
    assert capture.frames == 3 and capture.ended and capture.error is None
    assert time.monotonic() - started >= 2 / 50  # paced, not as fast as the disk
    for m in found:
        np.testing.assert_allclose(m.positions[0], positions[m.sequence], atol=3e-4)
        assert m.time == pytest.approx(m.arrival - 0.0261 + 0.0075 / 2)
    capture.stop()


@pytest.mark.slow
def test_magman_run_on_recorded_frames_and_the_emulated_board(scene, tmp_path, capsys):
    """The hardware path end to end: frames -> tracker -> ray cast -> estimator -> controller ->
    allocator -> serial driver -> board. When the recording ends the camera times out: coils off."""
    import json

    from magman.cli.main import main
    from magman.io import open_run
    from magman.runtime.emulator import EmulatedDevice

    platform, positions, frames = scene
    folder = tmp_path / "frames"
    folder.mkdir()
    for index in range(12):
        cv2.imwrite(str(folder / f"frame{index:03d}.png"), frames[0])
    with EmulatedDevice(16, trace=tmp_path / "trace.jsonl") as device:
        code = main(["run", "--task", "regulate", "--coils", f"serial:{device.port}", "--camera", str(folder),
                     "--duration", "20", "--rate", "45", "--reply-timeout", "0.022", "--out", str(tmp_path / "runs"),
                     "--json"])
        trace = device.trace()
    metrics = json.loads(capsys.readouterr().out)
    assert code == 1 and metrics["fail_safe"] == "camera-timeout", metrics
    run = open_run(metrics["run_folder"])
    camera = run.channels["camera"]
    assert 1 <= len(camera["x"]) <= 12
    np.testing.assert_allclose(camera["x"], positions[0][0], atol=3e-4)
    np.testing.assert_allclose(camera["y"], positions[0][1], atol=3e-4)
    # The regulator pulled towards the centre while it saw the ball, then everything went off.
    coils = run.channels["coils"]
    assert max(np.max(coils[f"u{k}"]) for k in range(16)) > 0.01
    assert any(e["kind"] == "coils-on" for e in trace) and trace[-1]["kind"] == "coils-off"
    assert [e["cause"] for e in run.events if e["kind"] == "fail-safe"] == ["camera-timeout"]
