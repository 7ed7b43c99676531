"""The diagram: blocks given to it, wiring and rates checked with the block and signal named, a description."""

import numpy as np
import pytest

from magman import config
from magman.loop import ClosedLoop, Diagram, FunctionBlock, SCENARIOS, control_blocks, simulated_camera
from magman.loop.blocks import period_from_rate


def _source(name="a", period=0.01, **kw):
    return FunctionBlock(name, period, lambda t, b: {"x": t}, outputs=("x",), initial={"x": 0.0}, **kw)


def test_description_lists_blocks_rates_and_who_feeds_each_input():
    diagram = Diagram([_source(), FunctionBlock("b", 0.02, lambda t, b: {}, inputs=("x",))])
    text = diagram.describe()
    assert "tick 10 ms (100 Hz)" in text
    assert "a" in text and "100 Hz" in text and "50 Hz" in text
    assert "x <- a" in text


def test_wiring_errors_name_the_block_and_the_signal():
    with pytest.raises(ValueError, match="b: input 'y' is not wired"):
        Diagram([_source(), FunctionBlock("b", 0.01, lambda t, b: {}, inputs=("y",))])
    with pytest.raises(ValueError, match="b: output 'x' is already produced by a"):
        Diagram([_source(), FunctionBlock("b", 0.01, lambda t, b: {}, outputs=("x",))])
    with pytest.raises(ValueError, match=r"b: period 0.015 s \(66.6667 Hz\) is not an integer multiple of the tick"):
        Diagram([_source(), FunctionBlock("b", 0.015, lambda t, b: {})], base_period=0.01)


def test_a_wall_clock_tick_that_a_block_period_does_not_divide_is_refused():
    from magman.runtime.driver import SimulatedCoilDriver
    from magman.runtime.session import WallClockExecutor

    platform = config.load("filip2015")
    slow = FunctionBlock("slow", 1 / 100, lambda t, b: {})
    with pytest.raises(ValueError, match="slow: period"):
        WallClockExecutor(platform, SimulatedCoilDriver(platform), [slow], install_signals=False)


class _Pushed:
    """A one-ball plant of one's own: a point mass under the allocated coil force (for this test)."""

    name, inputs, outputs = "plant", ("weights",), ("plant_state", "plant_time", "escaped")

    def __init__(self, platform):
        from magman.actuation import CoilModel

        self.period = period_from_rate(platform.rates.control)
        self.model = CoilModel.from_platform(platform)
        self.mass = 1.4 * platform.ball.mass
        self.reset()

    def reset(self):
        self.state = np.array([[0.02, 0.0, 0.0, 0.0, 0.0]])

    def initial_outputs(self):
        return {"plant_state": self.state.copy(), "plant_time": 0.0, "escaped": np.zeros(1, bool)}

    def step(self, t, inputs):
        h = float(self.period)
        force = self.model.force(self.state[:, :2], inputs["weights"])[0]
        self.state[0, 2:4] += h * (force / self.mass - 2.0 * self.state[0, 2:4])
        self.state[0, :2] += h * self.state[0, 2:4]
        return {"plant_state": self.state.copy(), "plant_time": t + h, "escaped": np.zeros(1, bool)}


def test_a_plant_of_ones_own_is_recorded_from_its_declared_outputs():
    from magman.control.regulation import PositionRegulator

    platform = config.load("filip2015")
    loop = ClosedLoop([simulated_camera(platform), *control_blocks(platform, PositionRegulator(platform, (0, 0))),
                       _Pushed(platform)])
    record = loop.run(3.0)
    plant = record.channels["plant"]
    assert len(plant["t"]) == len(record.channels["control"]["t"]) + 1  # the initial state, then each period
    assert np.isnan(plant["z"]).all()  # the plant offers no centre heights: z is unknown, not made up
    assert np.hypot(plant["x"][-1], plant["y"][-1]) < 3e-3


def test_every_scenario_of_the_registry_is_a_simulate_command(capsys):
    from magman.cli.main import main

    assert main(["simulate", "--help"]) == 0
    listed = capsys.readouterr().out
    for name in SCENARIOS:
        assert name in listed
    assert {"sync2", "sync3", "swap", "regulate", "apex"} <= set(SCENARIOS)


def test_the_estimator_block_orders_predict_and_correct_as_told():
    from magman.estimation import DelayCompensatedEstimator
    from magman.loop import EstimatorBlock, Measurement

    platform = config.load("filip2015")
    period = period_from_rate(platform.rates.control)
    push = {"force_applied": np.array([[0.05, 0.0]])}
    frame = Measurement(0, -0.02, 0.0, np.array([[0.01, 0.0]]))
    blocks = {order: EstimatorBlock(DelayCompensatedEstimator(platform), period, order=order)
              for order in EstimatorBlock.ORDERS}
    published = {}
    for order, block in blocks.items():
        block.step(0.0, {"measurement": frame, **push})  # starts at the frame, at rest
        published[order] = block.step(float(period), {"measurement": frame, **push})["estimate"].velocity.copy()
    # predict-correct has pushed the ball over the period it reports; correct-predict reports the estimate
    # before that push (the estimators move on after publishing)
    assert published["predict-correct"][0] > 0.0
    assert published["correct-predict"][0] == 0.0
    assert blocks["correct-predict"].estimator.velocity[0] > 0.0
    with pytest.raises(ValueError, match="order"):
        EstimatorBlock(DelayCompensatedEstimator(platform), period, order="sideways")
