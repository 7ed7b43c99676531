"""CascadeController: one arena for the compiled step, the orbit map's fields first."""

from __future__ import annotations

import numpy as np
import pytest

from magman import config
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
