"""A closed loop on a plant of your own: a point mass pushed by the coils, written here in 30 lines.

The diagram is camera -> magman's control stack (estimator, controller, allocator) -> your plant.
Your plant is a block like any other: it reads the coil weights the allocator holds over the
period and publishes the balls' states. Nothing in magman is edited.

    python examples/point_mass_plant.py [--duration 4]
"""

import argparse

import numpy as np

from magman import config
from magman.actuation import CoilModel
from magman.control.regulation import PositionRegulator
from magman.loop import Block, ClosedLoop, control_blocks, simulated_camera
from magman.loop.blocks import period_from_rate


class PointMassPlant(Block):
    """A ball as a point mass on a flat plane: m a = F_coils(p, w) - b v, integrated by semi-implicit Euler."""

    name = "plant"
    inputs = ("weights",)
    outputs = ("plant_state", "plant_time", "escaped")

    def __init__(self, platform, start, substeps: int = 10):
        self.period = period_from_rate(platform.rates.control)
        self.coils = CoilModel.from_platform(platform)
        self.mass = (1 + platform.ball.inertia_factor) * platform.ball.mass  # rolling: effective mass
        self.drag = platform.plant.viscous_drag
        self.start = np.asarray(start, dtype=float)
        self.substeps = substeps
        self.reset()

    def reset(self):
        self.state = np.zeros((1, 5))
        self.state[0, :2] = self.start

    def initial_outputs(self):
        return {"plant_state": self.state.copy(), "plant_time": 0.0, "escaped": np.zeros(1, dtype=bool)}

    def step(self, t, inputs):
        h = float(self.period) / self.substeps
        for _ in range(self.substeps):
            p, v = self.state[0, :2], self.state[0, 2:4]
            force = self.coils.force(p[None, :], inputs["weights"])[0]
            v += h * (force - self.drag * v) / self.mass
            p += h * v
        return {"plant_state": self.state.copy(), "plant_time": t + float(self.period),
                "escaped": np.zeros(1, dtype=bool)}


def main(duration: float = 4.0) -> float:
    platform = config.load("filip2015")
    start, target = (0.03, -0.02), (0.0, 0.01)
    controller = PositionRegulator(platform, target)
    loop = ClosedLoop([
        simulated_camera(platform, seed=1),  # exposure, latency and noise of the overhead camera
        *control_blocks(platform, controller),
        PointMassPlant(platform, start),
    ])
    print(loop.describe())
    record = loop.run(duration)
    plant = record.channels["plant"]
    error = np.hypot(plant["x"][-1] - target[0], plant["y"][-1] - target[1])
    print(f"after {duration:g} s the point mass is {error * 1e3:.2f} mm from the target")
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0)
    main(parser.parse_args().duration)
