"""A camera block that feeds frames from image files into magman's estimator.

Your lab's recordings are a folder of PNG or JPEG frames; this block reads the next one every
camera period, finds the ball with magman's tracker and the exact ray cast onto the bowl, and
publishes the measurement. Here the frames are rendered first (a ball rolling along x), so the
example runs anywhere; point ``FramesFromFiles`` at your own folder instead.

    python examples/camera_from_files.py [--frames 30]
"""

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from magman import config
from magman.estimation import DelayCompensatedEstimator
from magman.loop import Block, EstimatorBlock, FunctionBlock, Measurement, Scheduler
from magman.loop.blocks import period_from_rate
from magman.vision import BallLocator, CameraModel, render_frame


class FramesFromFiles(Block):
    """Reads ``*.png`` of a folder in name order, one per camera period; output ``measurement``."""

    name = "camera"
    outputs = ("measurement",)

    def __init__(self, platform, folder):
        self.files = sorted(Path(folder).glob("*.png"))
        if not self.files:
            raise ValueError(f"{folder}: no .png frames")
        self.period = period_from_rate(platform.camera.rate)
        self.latency = platform.camera.latency
        self.locator = BallLocator(platform)
        self.reset()

    def reset(self):
        self.index = 0
        self.locator.reset()

    def initial_outputs(self):
        return {"measurement": Measurement(-1, np.nan, np.nan, np.full((1, 2), np.nan))}

    def step(self, t, inputs):
        if self.index >= len(self.files):
            return {}
        image = cv2.imread(str(self.files[self.index]))
        positions = self.locator.horizontal(image, t)
        self.index += 1
        # the frame was exposed one latency ago; the estimator takes it back to then
        return {"measurement": Measurement(self.index - 1, t - self.latency, t, positions)}


def render_frames(platform, folder, count):
    """A ball rolling along x at 0.1 m/s, one PNG per camera period (what your camera would record)."""
    camera = CameraModel.from_config(platform.camera)
    for k in range(count):
        x = -0.03 + 0.1 * k / platform.camera.rate
        frame = render_frame(camera, platform.surface, [[x, 0.0, 0.0]], [platform.ball.color],
                             ball_radius=platform.ball.radius, seed=k)
        cv2.imwrite(str(Path(folder) / f"frame{k:04d}.png"), frame.image)


def main(frames: int = 30) -> float:
    platform = config.load("filip2015")
    with tempfile.TemporaryDirectory() as folder:
        render_frames(platform, folder, frames)
        period = period_from_rate(platform.camera.rate)
        estimator = EstimatorBlock(DelayCompensatedEstimator(platform, float(period)), period)
        no_force = FunctionBlock("coils", period, lambda t, inputs: {}, outputs=("force_applied",),
                                 initial={"force_applied": np.zeros((1, 2))})
        scheduler = Scheduler([FramesFromFiles(platform, folder), estimator, no_force])
        scheduler.run(frames / platform.camera.rate)
        estimate = scheduler.signals["estimate"]
    speed = float(estimate.velocity[0])
    print(f"{frames} frames: the ball is at x = {estimate.position[0] * 1e3:.1f} mm, "
          f"moving at {speed:.3f} m/s along x (rendered at 0.100 m/s)")
    return speed


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    main(parser.parse_args().frames)
