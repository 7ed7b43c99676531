"""The thesis's Euler-angle model (sympy), the orientation quaternions and the plant simulator of the closed loop."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magman.dynamics import STATE_SIZE, PlantEvent, PlantSimulator, simulate
from magman.errors import MagmanError


def test_euler_model_agrees_with_the_exact_model_away_from_the_singularity(bowl):
    start = [[0.0375, 0.0, 0.2, 0.05, 0.0]]  # thesis eq. 3.46, orientation (pi/4, pi/4, pi/4)
    euler = simulate(bowl, start, 2.0, model="euler", dt=1e-3)
    exact = simulate(bowl, start, 2.0, model="exact", dt=1e-3)
    assert euler.euler_info["success"] and euler.euler_info["min_abs_sin_theta"] > 0.3
    assert np.max(np.abs(euler.states[..., :2] - exact.states[..., :2])) < 1e-9
    assert np.max(np.abs(euler.states[..., 4] - exact.states[..., 4])) < 1e-7
    assert np.max(np.hypot(exact.states[:, 0, 0], exact.states[:, 0, 1])) > 0.06  # it went onto the rim


def test_euler_model_breaks_down_as_theta_approaches_zero(bowl):
    """Rolling along y turns theta through ~0; the closer, the larger the Euler rates (~1/sin theta)."""
    results = {}
    for vx in (1e-2, 1e-3):
        start = [[0.0, 0.03, vx, 0.25, 0.0]]
        exact = simulate(bowl, start, 0.6, dt=1e-3)
        fast = simulate(bowl, start, 0.6, model="euler", engine="fast", dt=1e-3, euler_orientation=(0.0, 0.3, 0.0))
        accurate = simulate(bowl, start, 0.6, model="euler", dt=1e-3, euler_orientation=(0.0, 0.3, 0.0))
        results[vx] = (exact, fast, accurate)
    near, nearer = results[1e-2], results[1e-3]
    # adaptive integration still follows the exact model, but needs ever more evaluations
    for exact, _, accurate in (near, nearer):
        assert np.max(np.abs(accurate.states[..., :2] - exact.states[..., :2])) < 1e-8
    assert nearer[2].euler_info["min_abs_sin_theta"] < 0.2 * near[2].euler_info["min_abs_sin_theta"]
    assert nearer[2].euler_info["evaluations"] > 1.2 * near[2].euler_info["evaluations"]
    # a 1 ms fixed step (fine for the exact model) gets the spin wrong near the singularity, then fails
    assert np.max(np.abs(near[1].states[:, 0, 4] - near[0].states[:, 0, 4])) > 0.1
    assert not nearer[1].euler_info["success"]


def test_euler_model_refuses_what_it_does_not_model(bowl):
    with pytest.raises(MagmanError, match="ideal"):
        simulate(bowl, [[0, 0, 0.1, 0, 0]], 0.1, model="euler", plant="realistic")
    with pytest.raises(MagmanError, match="one ball"):
        simulate(bowl.with_ball_count(2), [[0, 0, 0.1, 0, 0], [0.05, 0, 0, 0, 0]], 0.1, model="euler")


def test_quaternion_of_straight_rolling_turns_by_distance_over_radius(flat):
    result = simulate(flat, [[-0.02, 0.0, 0.1, 0.0, 0.0]], 0.3, engine="fast", dt=1e-3)
    q = result.quaternions()
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    angle = 0.1 * 0.3 / 0.015  # rolled distance / radius, about +y (omega = n x v / r)
    np.testing.assert_allclose(q[-1, 0], [np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0], atol=1e-12)


def test_quaternions_follow_the_euler_angle_model(bowl):
    """Integrated from omega, the orientation is the Euler-angle model's own (ZXZ body-fixed, body -> world).

    The Euler-angle model carries the orientation in its state; started from its initial angles, the
    quaternions integrated from omega must follow its angles (second order in dt), in the documented
    convention: (w, x, y, z), rotating body coordinates into world coordinates.
    """
    start = [[0.0375, 0.0, 0.2, 0.05, 0.0]]
    euler = simulate(bowl, start, 0.5, model="euler", dt=1e-3)
    initial = Rotation.from_euler("ZXZ", euler.euler_angles[0]).as_quat(scalar_first=True)
    q = euler.quaternions(initial[None, :])[:, 0]
    model = Rotation.from_euler("ZXZ", euler.euler_angles)
    gap = (Rotation.from_quat(q, scalar_first=True) * model.inv()).magnitude()
    # the midpoint rule is second order: 1.0e-5 rad after 0.5 s at 1 ms (2.6e-6 at 0.5 ms); the other
    # conventions (extrinsic angles, world -> body, scalar last) are off by 2.5-3.1 rad
    assert gap.max() < 3e-5
    assert (Rotation.from_quat(q[-1], scalar_first=True) * model[0].inv()).magnitude() > 0.5  # it did turn


def test_plant_simulator_contract(bowl):
    platform = bowl.with_ball_count(2)
    start = np.array([[0.02, 0.0, 0.0, 0.0, 0.0], [-0.03, 0.01, 0.05, 0.0, 0.0]])
    plant = PlantSimulator(platform, start, plant="ideal")
    assert STATE_SIZE == 5 and plant.dt == pytest.approx(1 / 1080)
    w = np.zeros(16)
    w[6] = 0.5
    events = []
    for _ in range(27):
        events += plant.advance(1 / 270, w)
    assert plant.t == pytest.approx(0.1)
    assert plant.states.shape == (2, 5) and plant.positions3.shape == (2, 3)
    assert plant.escaped.shape == (2,) and not plant.escaped.any()
    assert all(isinstance(e, PlantEvent) for e in events)
    # the plant equals simulate(engine="fast") under the same held weights
    reference = simulate(platform, start, 0.1, plant="ideal", engine="fast", dt=1 / 1080, weights=w)
    np.testing.assert_allclose(plant.states, reference.states[-1], atol=1e-15)
    states = plant.states
    states[:] = 0  # a copy: the plant is unchanged
    assert np.any(plant.states != 0)


def test_plant_simulator_reports_escape_collision_and_keeps_finite_states(bowl):
    platform = bowl.with_ball_count(2)
    plant = PlantSimulator(platform, [[-0.02, 0.0, 0.2, 0.0, 0.0], [0.02, 0.0, -0.2, 0.0, 0.0]], plant="realistic")
    events = []
    for _ in range(270):
        events += plant.advance(1 / 270, np.zeros(16))
    kinds = {e.kind for e in events}
    assert "collision" in kinds and plant.contacts >= 1
    assert plant.min_distance < 0.0301
    runaway = PlantSimulator(bowl, [[0.0, 0.0, 0.7, 0.0, 0.0]])
    escaped = []
    for _ in range(100):
        escaped += [e for e in runaway.advance(1 / 270, np.zeros(16)) if e.kind == "escaped"]
    assert runaway.escaped[0] and len(escaped) == 1 and escaped[0].ball == 0
    frozen = runaway.states
    runaway.advance(0.1, np.full(16, np.nan))  # non-finite weights: coils off, nothing breaks
    np.testing.assert_array_equal(runaway.states, frozen)
    assert np.all(np.isfinite(runaway.positions3))


def test_plant_mismatch_through_a_modified_platform(bowl):
    from magman import config

    heavy = config.replace(bowl, plant={"viscous_drag": 0.5, "tilt_deg": 0.0, "unevenness": 0.0})
    nominal = config.replace(bowl, plant={"tilt_deg": 0.0, "unevenness": 0.0})
    a, b = PlantSimulator(nominal, [[0, 0, 0.2, 0, 0]]), PlantSimulator(heavy, [[0, 0, 0.2, 0, 0]])
    a.advance(0.1, np.zeros(16))
    b.advance(0.1, np.zeros(16))
    assert b.states[0, 2] < a.states[0, 2] < 0.2
    # drag b: v(t) = v0 exp(-b t / ((1+k) m)) on the flat, with a little rolling resistance on top
    assert b.states[0, 2] == pytest.approx(0.2 * np.exp(-0.5 * 0.1 / (1.4 * 0.110)), rel=2e-2)
