"""A controller of your own driving a ball to a target on the simulated platform.

A task controller is any object with ``update(t, position, velocity) -> force`` (N, shape (2,))
and ``reset()``. magman estimates the ball from the camera, allocates your force to the coils
every step and simulates the exact rolling ball on the bowl.

    python examples/own_controller.py [--duration 5]
"""

import argparse

import numpy as np

from magman import config
from magman.loop import simulated_loop


class SpringToTarget:
    """A critically damped spring toward the target, capped at 0.15 N."""

    def __init__(self, target, stiffness=4.0, damping=0.8, limit=0.15):
        self.target, self.k, self.c, self.limit = np.asarray(target), stiffness, damping, limit

    def update(self, t, position, velocity):
        force = self.k * (self.target - position) - self.c * velocity
        norm = np.linalg.norm(force)
        return force if norm <= self.limit else force * (self.limit / norm)

    def reset(self):
        pass


def main(duration: float = 5.0) -> float:
    platform = config.load("filip2015")
    target = np.array([0.02, 0.01])
    start = [-0.03, 0.0, 0.0, 0.0, 0.0]  # x, y, vx, vy, spin
    loop = simulated_loop(platform, SpringToTarget(target), start, seed=0)
    record = loop.run(duration)
    plant = record.channels["plant"]
    error = np.hypot(plant["x"][-1] - target[0], plant["y"][-1] - target[1])
    print(f"after {duration:g} s the ball is {error * 1e3:.2f} mm from the target "
          f"(coils on {100 * np.mean(record.excitation()):.1f} % on average)")
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    main(parser.parse_args().duration)
