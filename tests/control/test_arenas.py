"""Controllers whose compiled step works on one arena: the cascade (orbit map first) and the pair barrier."""

from __future__ import annotations

import numpy as np
import pytest

from magman import config
from magman.control.barrier import PairBarrier
from magman.control.cascade import CascadeController


def test_cascade_arena_begins_with_the_orbit_map_and_holds_the_controller_arrays():
    controller = CascadeController(config.load("filip2015-small-ball"), [0.0, np.pi / 2], [0.0, np.pi / 2],
                                   staged=False)
    orbit, layout = controller.orbit, controller.layout
    rows = len(orbit.layout.names)
    assert np.array_equal(layout.table[:rows], orbit.layout.table)  # the orbit kernel reads either arena
    assert np.array_equal(controller.arena[: orbit.layout.size], orbit.arena)
    for name, array in [("axes", controller.axes), ("lags", controller.lags), ("speed_ref", controller.last_speed_ref),
                        ("phase_integral", controller.phase_integral)]:
        assert np.shares_memory(array, controller.arena[layout.slice(name)])
    positions = np.array([[0.03, 0.001], [0.002, -0.04]])
    velocities = np.array([[0.2, 0.0], [0.01, 0.15]])
    controller.update(0.0, positions, velocities)
    # The step's phases (the orbit map on the controller's arena) are the orbit's own estimate.
    assert controller.last_phase == pytest.approx(controller.phases(positions, velocities)[0], abs=1e-15)


def test_barrier_rows_kept_and_fresh_agree_and_its_scalars_reach_the_kernel():
    barrier = PairBarrier(config.load("filip2015-small-ball"), 3)
    p = np.array([[0.03, 0.0], [0.0, 0.05], [-0.04, -0.01]])
    v = np.array([[0.1, 0.0], [0.0, -0.1], [0.05, 0.05]])
    matrix, lower, h = barrier.rows(p, v)
    barrier.update(p, v)
    barrier.rows(p + 0.01, -v)  # fresh rows elsewhere leave the kept ones alone
    assert np.array_equal(barrier.last_constraints().matrix, matrix)
    assert np.array_equal(barrier.last_constraints().lower, lower)
    dp = p[barrier.first] - p[barrier.second]
    assert h == pytest.approx(np.sum(dp**2, axis=1) - barrier.d_min**2, abs=1e-15)
    # lower = ... - 2 lam hdot - lam^2 h: the rate set on the object is the one the kernel uses.
    hdot = 2 * np.sum(dp * (v[barrier.first] - v[barrier.second]), axis=1)
    rate = barrier.rate
    barrier.rate = 0.0
    free = barrier.rows(p, v)[1]
    assert lower == pytest.approx(free - 2 * rate * hdot - rate**2 * h, rel=1e-12, abs=1e-15)
