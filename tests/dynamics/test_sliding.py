"""The sliding phase against closed forms (physics.md §6a), on both engines.

A ball on a plane tilted beyond the rolling limit slides down at g (sin - mu_k cos) and spins up
at mu_k g cos / (k r_b); launched sliding without spin on a level plane it grips after
2 v0 / (7 mu_k g) and rolls on at 5/7 v0; the energy lost while sliding is the friction's work;
below the limit it never slides.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from magman import config
from magman.dynamics import PlantSimulator, simulate
from magman.errors import MagmanError

G = 9.81
TILT = 8.0  # deg: tan = 0.1405


def tilted_plane(mu_s: float, mu_k: float):
    """The flat board as a plane tilted by TILT deg along +x (gravity turned), every other effect off."""
    return config.replace(config.load("flat"), plant=dict(
        viscous_drag=0.0, rolling_resistance=0.0, pull_friction=0.0, unevenness=0.0, tilt_deg=TILT,
        tilt_azimuth_deg=0.0, static_friction=mu_s, kinetic_friction=mu_k, attraction=0.0))


@pytest.mark.parametrize("engine", ["fast", "accurate"])
def test_beyond_the_rolling_limit_the_ball_slides_down_the_plane(engine):
    mu_s, mu_k = 0.03, 0.02  # (7/2) mu_s = 0.105 < tan(8 deg)
    platform = tilted_plane(mu_s, mu_k)
    ball = platform.balls[0]
    theta = math.radians(TILT)
    result = simulate(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]], 0.2, plant="realistic", engine=engine,
                      dt=1 / 1080 if engine == "fast" else 0.01)
    assert [e.kind for e in result.events if e.kind in ("slide", "grip")] == ["slide"]
    assert result.events[0].t == 0.0
    assert result.sliding[1:].all()
    t = result.t
    a = G * (math.sin(theta) - mu_k * math.cos(theta))
    np.testing.assert_allclose(result.states[:, 0, 0], 0.5 * a * t**2, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(result.states[:, 0, 2], a * t, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(result.states[:, 0, 1], 0.0, atol=1e-13)
    # spin-up about +y (the friction, pointing uphill at the contact, turns the ball forward)
    spin_rate = mu_k * G * math.cos(theta) / (ball.inertia_factor * ball.radius)
    np.testing.assert_allclose(result.omega[1:, 0, 1], spin_rate * t[1:], rtol=1e-10)
    np.testing.assert_allclose(result.omega[1:, 0, [0, 2]], 0.0, atol=1e-12)
    lost = result.energy[-1] - result.energy[0]
    assert lost == pytest.approx(result.friction_work[-1, 0], rel=1e-9)


@pytest.mark.parametrize("engine", ["fast", "accurate"])
def test_below_the_rolling_limit_the_ball_never_slides(engine):
    platform = tilted_plane(0.045, 0.03)  # (7/2) mu_s = 0.1575 > tan(8 deg)
    result = simulate(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]], 0.2, plant="realistic", engine=engine,
                      dt=1 / 1080 if engine == "fast" else 0.01)
    assert not result.sliding.any()
    assert not [e for e in result.events if e.kind in ("slide", "grip", "slip")]
    assert result.max_slip_ratio[0] == pytest.approx(math.tan(math.radians(TILT)) / (3.5 * 0.045), rel=1e-9)
    a = 5 / 7 * G * math.sin(math.radians(TILT))
    np.testing.assert_allclose(result.states[:, 0, 2], a * result.t, rtol=1e-10, atol=1e-13)
    assert result.friction_work[-1, 0] == 0.0


@pytest.mark.parametrize("engine", ["fast", "accurate"])
def test_a_ball_launched_sliding_without_spin_grips_at_five_sevenths(engine):
    platform = config.load("flat")
    mu_k = platform.plant.kinetic_friction
    v0 = 0.3
    result = simulate(platform, [[0.0, 0.0, v0, 0.0, 0.0]], 0.06, plant="ideal", sliding=True, engine=engine,
                      omega=[[0.0, 0.0, 0.0]], dt=1 / 1080 if engine == "fast" else 0.005)
    grips = [e for e in result.events if e.kind == "grip"]
    assert len(grips) == 1 and not [e for e in result.events if e.kind == "slide"]
    assert grips[0].t == pytest.approx(2 * v0 / (7 * mu_k * G), abs=1e-12)
    assert grips[0].detail["speed"] == pytest.approx(5 / 7 * v0, rel=1e-12)
    after = result.t > grips[0].t
    np.testing.assert_allclose(result.states[after, 0, 2], 5 / 7 * v0, rtol=1e-12)
    assert not result.sliding[after].any() and result.sliding[~after].all()
    mass = platform.balls[0].mass
    lost = result.energy[-1, 0] - result.energy[0, 0]
    assert lost == pytest.approx(-mass * v0**2 / 7, rel=1e-12)
    assert lost == pytest.approx(result.friction_work[-1, 0], rel=1e-9)


@pytest.mark.parametrize("engine", ["fast", "accurate"])
def test_energy_lost_while_sliding_on_the_bowl_is_the_friction_work(engine):
    # the ball leaves the flat up the rim spinning backwards: it slides on the curved surface
    platform = config.load("filip2015")
    result = simulate(platform, [[0.045, 0.01, 0.25, 0.05, 0.0]], 0.5, plant="ideal", sliding=True, engine=engine,
                      omega=[[5.0, -20.0, 3.0]], dt=1 / 1080 if engine == "fast" else 0.002)
    assert result.sliding[0, 0] and not result.sliding[-1, 0]
    kinds = [e.kind for e in result.events if e.kind in ("slide", "grip")]
    assert kinds[0] == "grip"
    work = result.friction_work[-1, 0]
    assert work < -1e-4
    lost = result.energy[-1, 0] - result.energy[0, 0]
    assert lost == pytest.approx(work, rel=1e-9 if engine == "accurate" else 1e-6)


def test_engines_agree_on_a_slide_on_the_rim():
    platform = config.load("filip2015")
    start = dict(plant="ideal", sliding=True, omega=[[5.0, -20.0, 3.0]])
    fast = simulate(platform, [[0.045, 0.01, 0.25, 0.05, 0.0]], 0.5, engine="fast", **start)
    accurate = simulate(platform, [[0.045, 0.01, 0.25, 0.05, 0.0]], 0.5, engine="accurate", **start)
    grip_fast = [e.t for e in fast.events if e.kind == "grip"]
    grip_accurate = [e.t for e in accurate.events if e.kind == "grip"]
    assert grip_fast[0] == pytest.approx(grip_accurate[0], abs=1e-7)
    # the slip direction turns fast as |u| -> 0 at the grip, where RK4 at 1 ms loses most (7e-6 measured)
    np.testing.assert_allclose(fast.states[-1, :, :4], accurate.states[-1, :, :4], atol=1e-5)
    assert fast.states[-1, 0, 4] == pytest.approx(accurate.states[-1, 0, 4], abs=1e-4)


def test_plant_simulator_slides_like_simulate_and_reports_it():
    platform = tilted_plane(0.03, 0.02)
    plant = PlantSimulator(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]], plant="realistic")
    weights = np.zeros(16)
    events = []
    for _ in range(27):
        events += plant.advance(1 / 270, weights)
    assert plant.sliding[0] and [e.kind for e in events if e.kind in ("slide", "grip")] == ["slide"]
    reference = simulate(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]], 0.1, plant="realistic", engine="fast")
    np.testing.assert_allclose(plant.states, reference.states[-1], atol=1e-15)
    np.testing.assert_allclose(plant.omega, reference.omega[-1], atol=1e-12)
    assert plant.energy()[0] == pytest.approx(reference.energy[-1, 0], rel=1e-12)
    assert plant.friction_work[0] == pytest.approx(reference.friction_work[-1, 0], rel=1e-12)


def test_two_sliding_balls_of_one_episode_grip_on_their_own():
    platform = config.load("flat").with_ball_count(2)
    mu_k = platform.plant.kinetic_friction
    result = simulate(platform, [[-0.03, 0.0, 0.2, 0.0, 0.0], [0.03, 0.03, 0.0, -0.1, 0.0]], 0.05, plant="ideal",
                      sliding=True, engine="fast", omega=np.zeros((2, 3)))
    grips = sorted((e.ball, e.t) for e in result.events if e.kind == "grip")
    assert [b for b, _ in grips] == [0, 1]
    assert grips[0][1] == pytest.approx(2 * 0.2 / (7 * mu_k * G), abs=1e-12)
    assert grips[1][1] == pytest.approx(2 * 0.1 / (7 * mu_k * G), abs=1e-12)
    np.testing.assert_allclose(result.states[-1, :, 2:4], [[5 / 7 * 0.2, 0.0], [0.0, -5 / 7 * 0.1]], atol=1e-12)


def test_sliding_defaults_and_refusals():
    platform = config.load("filip2015")
    assert PlantSimulator(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]]).system.effects.sliding
    assert not PlantSimulator(platform, [[0.0, 0.0, 0.0, 0.0, 0.0]], plant="ideal").system.effects.sliding
    with pytest.raises(MagmanError, match="needs sliding on"):
        simulate(platform, [[0.0, 0.0, 0.1, 0.0, 0.0]], 0.01, plant="ideal", omega=[[0.0, 0.0, 0.0]])
    with pytest.raises(MagmanError, match="omega has shape"):
        simulate(platform, [[0.0, 0.0, 0.1, 0.0, 0.0]], 0.01, sliding=True, omega=[[0.0, 0.0]])
    with pytest.raises(ValueError, match="kinetic_friction"):
        config.replace(platform, plant={"kinetic_friction": 0.4})
    # a rolling omega is no slide: the ideal plant takes it
    rolling = simulate(platform, [[0.0, 0.0, 0.1, 0.0, 0.0]], 0.01, plant="ideal",
                       omega=[[0.0, 0.1 / platform.balls[0].radius, 2.0]])
    assert rolling.states[0, 0, 4] == pytest.approx(2.0)


@pytest.mark.parametrize("engine", ["fast", "accurate"])
def test_at_rest_on_the_rim_the_ball_slides_beyond_the_slide_angle_only(engine):
    platform = config.replace(config.load("filip2015"), plant={"static_friction": 0.06, "kinetic_friction": 0.048})
    limit = math.atan(3.5 * 0.06)  # 11.9 deg
    arc = platform.surface.rim_radius - platform.balls[0].radius
    for angle, slides in ((limit + 0.02, True), (limit - 0.02, False)):
        rho = platform.surface.flat_radius + arc * math.sin(angle)
        result = simulate(platform, [[rho, 0.0, 0.0, 0.0, 0.0]], 0.02, plant="ideal", sliding=True, engine=engine)
        assert bool(result.sliding.any()) == slides
        assert [e.t for e in result.events if e.kind == "slide"] == ([0.0] if slides else [])
