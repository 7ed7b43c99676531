"""Compiled estimator kernels against the Python model they replace (a second formulation)."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from magman import config
from magman.estimation import DelayCompensatedEstimator, LatencyAdaptiveEstimator, SurfaceModel
from magman.estimation.kernels import rim_acceleration, surface_parameters

PLATFORM = config.load("filip2015")
T = 1 / 270
FRAME = 6


def parabolic_platform():
    return config.replace(PLATFORM, surface={"kind": "parabolic"})


@pytest.mark.parametrize("make", [lambda: PLATFORM, parabolic_platform], ids=["arc-rim", "parabolic-rim"])
def test_rim_acceleration_kernel_equals_the_surface_model(make):
    surface = SurfaceModel.from_platform(make())
    values, table = surface_parameters(surface)
    rng = np.random.default_rng(3)
    rho = rng.uniform(0.0, 0.98 * surface.profile.rho_max, 60)
    angle = rng.uniform(0, 2 * np.pi, 60)
    points = np.column_stack([rho * np.cos(angle), rho * np.sin(angle)])
    velocities = rng.normal(0, 0.3, (60, 2))
    forces = rng.normal(0, 0.1, (60, 2))
    expected = surface.rim_acceleration(points, velocities, forces)
    on_flat = surface.on_flat(points)
    for i in range(len(points)):
        got = rim_acceleration(values, table, *points[i], *velocities[i], *forces[i])
        if on_flat[i]:
            assert got == (0.0, 0.0)
        else:
            # Closed form for the arc; the offset of a parabola is itself tabulated by the profile.
            assert got == pytest.approx(expected[i], rel=1e-6, abs=1e-9)
    assert (~on_flat).sum() > 10


class ReferenceDelayEstimator:
    """The delay compensation written plainly: a list history, the Python SurfaceModel, numpy matrices."""

    def __init__(self, template: DelayCompensatedEstimator):
        self.t, self.period, self.model, self.gain = template.t, template.period, template.model, template.gain
        self.surface, self.latency, self.size = template.surface, template.latency, template.history_length
        self.state = template.state
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []

    def step(self, x, force, dt):
        phi, gamma = self.model.matrices(dt)
        u = force / self.model.inertance
        if math.hypot(*x[0]) > self.surface.flat_radius:
            u = u + self.surface.rim_acceleration(x[0], x[1], force)
        return phi @ x + gamma[:, None] * u

    def predict(self, force):
        self.history = (self.history + [(self.t, self.state.copy(), np.array(force, float))])[-self.size:]
        self.state = self.step(self.state, np.array(force, float), self.period)
        self.t += self.period

    def correct(self, y, t_m):
        j = max([i for i, (t_i, _, _) in enumerate(self.history) if t_i <= t_m] or [0])
        t_j, x, force = self.history[j]
        offset = min(max(t_m - t_j, 0.0), self.period)
        x = self.step(x, force, offset)
        x = x + self.gain[:, None] * (np.asarray(y) - x[0])
        x = self.step(x, force, self.period - offset)
        for i in range(j + 1, len(self.history)):
            t_i, _, force_i = self.history[i]
            self.history[i] = (t_i, x, force_i)
            x = self.step(x, force_i, self.period)
        self.state = x


def test_compiled_delay_estimator_equals_the_plain_python_re_run_on_the_rim():
    estimator = DelayCompensatedEstimator(PLATFORM)
    estimator.reset((0.062, 0.0), (0.0, 0.1))  # on the rim: the rim model is re-run at every step
    reference = ReferenceDelayEstimator(estimator)
    rng = np.random.default_rng(7)
    for k in range(150):
        if k % FRAME == 2 and k > 0:
            angle = 0.02 * k  # frames of a ball circling on the rim, so the estimate stays there
            y = 0.062 * np.array([math.cos(angle), math.sin(angle)]) + rng.normal(0, 5e-4, 2)
            stamp = estimator.t - 6.3 * T
            estimator.correct(y, stamp)
            reference.correct(y, stamp)
        force = rng.normal(0.0, 0.02, 2)
        estimator.predict(force)
        reference.predict(force)
        assert estimator.state == pytest.approx(reference.state, rel=1e-9, abs=1e-12)
    assert 0.055 < math.hypot(*estimator.position) < 0.07  # on the rim (flat radius 53 mm)


def test_bank_steps_allocate_nothing_that_stays():
    bank = LatencyAdaptiveEstimator(PLATFORM)
    bank.reset((0.05, 0.0), (0.2, 0.0))
    force, y = np.array([0.01, -0.02]), np.array([0.05, 0.001])
    position, velocity = np.empty(2), np.empty(2)

    def steps(count):
        for k in range(count):
            if k % FRAME == 0:
                bank.correct(y, bank.t - 0.03)
            bank.predict(force)
            bank.write_estimate(position, velocity)

    steps(200)  # compiled, history full
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        steps(600)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    growth = sum(stat.size_diff for stat in after.compare_to(before, "filename"))
    assert growth < 2000  # bytes over 600 steps: no array per step is kept
    assert np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))


def test_bank_arrays_are_named_fields_of_its_one_arena():
    estimator = LatencyAdaptiveEstimator(PLATFORM)
    bank = estimator._bank
    layout = bank.layout
    members, size = len(estimator.extra_latencies), estimator.template.model.size
    assert layout.shape("states") == (members, size, 2)
    assert layout.shape("stored") == (estimator.template.history_length, members, size, 2)
    for name, array in [("states", bank.states), ("scores", bank.scores), ("extra", bank.extra)]:
        assert np.shares_memory(array, bank.arena[layout.slice(name)])
    estimator.reset((0.01, 0.02), (0.3, -0.1))
    assert bank.arena[layout.slice("output")].tolist() == [0.01, 0.02, 0.3, -0.1]  # the winner's p, v
