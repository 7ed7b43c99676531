"""The no-slip cap of the allocation against the plant's own friction demand (physics.md §6a)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from magman import config
from magman.actuation import Allocator
from magman.dynamics.onset import rest_slip_ratio
from magman.dynamics.system import PackedSystem


def smooth_platform(mu_s=0.05):
    return config.replace(config.load("filip2015"), plant={"static_friction": mu_s, "kinetic_friction": 0.8 * mu_s})


def demand(platform, position, w):
    """Friction demand / mu_s of a ball at rest at ``position`` under ``w``, 3-D coil law (the realistic plant's)."""
    system = PackedSystem.build(platform, 1, plant="ideal")
    state = np.zeros((1, 5))
    state[0, :2] = position
    return float(rest_slip_ratio(system, state, np.asarray(w, dtype=float), 2.0)[0])


@pytest.mark.parametrize("position, force", [((0.02, 0.0125), (0.4, 0.0)), ((-0.01, 0.03), (-0.2, -0.35)),
                                             ((0.0, 0.0), (0.0, 0.5))])
def test_the_cap_keeps_the_ball_rolling_and_says_so(position, force):
    platform = smooth_platform()
    free = Allocator(platform, 1).solve([position], [force])
    capped = Allocator(platform, 1, no_slip=True).solve([position], [force])
    assert free.ok and demand(platform, position, free.w) > 1.0  # uncapped, this request makes the ball slide
    assert capped.status == "slip-capped"
    ratio = demand(platform, position, capped.w)
    # the cap holds the demand to margin mu_k N (so that a ball that slid can grip again), in units of mu_s N
    limit = platform.allocation.no_slip_margin * platform.plant.kinetic_friction / platform.plant.static_friction
    assert ratio <= limit * 1.02  # within the limit, to the fixed point's accuracy
    assert ratio >= 0.8 * limit  # and not far below it: the cap gives what friction allows
    # the capped force points where the request did
    direction = np.asarray(force) / np.linalg.norm(force)
    applied = capped.force[0]
    assert applied @ direction / np.linalg.norm(applied) > 0.95


def rim_point(platform, angle_deg):
    """A point on the rim's centre surface where its slope is ``angle_deg``."""
    from magman.geometry.profiles import centre_profile

    profile = centre_profile(platform.surface, platform.balls[0].radius)
    rho = np.linspace(platform.surface.flat_radius, profile.rho_max, 20001)
    angle = np.degrees(np.arctan(profile.slope(rho)))
    return float(np.interp(angle_deg, angle, rho))


@pytest.mark.parametrize("kind", ["bowl", "parabolic"])  # an analytic and a tabulated centre surface
@pytest.mark.parametrize("angle_deg, inward", [(2.0, True), (2.0, False), (4.0, True)])
def test_on_the_rim_the_cap_holds_the_plants_own_demand_with_gravity(angle_deg, inward, kind):
    """Inward (with the weight's downhill part) or along the rim (across it); outward the coils cannot pull."""
    platform = config.replace(smooth_platform(), surface={"kind": kind})
    rho = rim_point(platform, angle_deg)
    position = (rho * np.cos(np.pi / 4 + 0.3), rho * np.sin(np.pi / 4 + 0.3))  # near the corner coil (12.5, 37.5) mm
    outward = np.asarray(position) / rho
    along = np.array([-outward[1], outward[0]])
    force = 0.6 * (-outward if inward else along)
    free = Allocator(platform, 1).solve([position], [force])
    capped = Allocator(platform, 1, no_slip=True).solve([position], [force])
    assert free.ok and demand(platform, position, free.w) > 1.0
    assert capped.status == "slip-capped"
    # the plant's demand (its slope, its weight's tangential part, the coils' 3-D law on the rim)
    limit = platform.allocation.no_slip_margin * platform.plant.kinetic_friction / platform.plant.static_friction
    assert limit * 0.97 <= demand(platform, position, capped.w) <= limit * 1.02


def test_the_cap_allocates_nothing_per_solve():
    platform = smooth_platform()
    allocator = Allocator(platform, 1, reuse_results=True, no_slip=True)
    position, binding, free = np.array([[0.02, 0.0125]]), np.array([[0.4, 0.0]]), np.array([[0.01, 0.0]])
    for _ in range(20):  # compiled, warm
        allocator.solve(position, binding)
        allocator.solve(position, free)
    peaks = {}
    tracemalloc.start()
    try:
        for name, force in (("binding", binding), ("free", free)):
            worst = 0
            for _ in range(50):
                tracemalloc.reset_peak()
                start = tracemalloc.get_traced_memory()[0]
                status = allocator.solve(position, force).status
                worst = max(worst, tracemalloc.get_traced_memory()[1] - start)
            peaks[name] = (worst, status)
    finally:
        tracemalloc.stop()
    assert peaks["binding"][1] == "slip-capped" and peaks["free"][1] == "optimal"
    # transient Python objects of the calls (the compiled check's dispatch), no arrays: the bound of the
    # real-time tick's block steps (tests/runtime/test_tick_allocation.py); a numpy check takes ~4 kB
    assert peaks["binding"][0] <= 1024 and peaks["free"][0] <= 1024, peaks


def test_a_request_friction_can_carry_is_left_alone():
    platform = smooth_platform(0.3)
    request = ([0.02, 0.0125], [0.15, 0.05])
    free = Allocator(platform, 1).solve(*[[v] for v in request])
    capped = Allocator(platform, 1, no_slip=True).solve(*[[v] for v in request])
    assert capped.status == free.status == "optimal"
    np.testing.assert_allclose(capped.w, free.w)


def test_the_control_stack_takes_the_switch_from_the_platform():
    from magman.control import PID  # noqa: F401 (the stack's import path)
    from magman.loop.stack import control_blocks

    class Hold:
        def __call__(self, *args, **kwargs):
            return np.zeros(2)

    for switch in (True, False):
        platform = config.replace(config.load("filip2015"), allocation={"no_slip_cap": switch})
        blocks = control_blocks(platform, Hold())
        allocator = [b for b in blocks if b.name == "allocator"][0].allocator
        assert (allocator.no_slip is not None) == switch
