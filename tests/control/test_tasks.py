"""Task controllers in closed loop with a minimal simplified-model plant (point of inertance 7/5 m).

The plant here is deliberately tiny and local to the tests: the horizontal acceleration of the
spin-free ball on the centre surface (gravity, curvature), viscous drag b, the controller's force
applied exactly (no allocation), the true state fed back (no camera). It checks the control laws;
the full loop with the exact plant, camera and allocator is ``magman.loop``'s business.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from magman import config
from magman.actuation.coils import CoilModel
from magman.control import (
    ApexController,
    NaturalOscillation,
    PositionRegulator,
    ReferenceOscillation,
    TrajectoryTracker,
    check_reachable,
    circle,
    climb_height,
    exit_speed_for_apex,
    figure_eight,
    force_usage,
    radial_period,
    rim_path,
    speed_for_height,
)
from magman.errors import MagmanError
from magman.estimation import SurfaceModel

PLATFORM = config.load("filip2015")
SURFACE = SurfaceModel.from_platform(PLATFORM)
T = 1 / 270


def simulate(controller, p0, v0, duration, *, drag=0.1, force_scale=1.0, substeps=2, disturbance=None):
    """RK4 of the simplified surface model under the controller's force (held per control step).

    ``disturbance(p) -> (2,)``: an extra force of the place (N), e.g. the slope of surface bumps.
    """
    p, v = np.array(p0, dtype=float), np.array(v0, dtype=float)
    h = T / substeps
    times, ps, vs, fs = [], [], [], []
    controller.reset()

    def acc(q, w, force):
        extra = 0.0 if disturbance is None else disturbance(q)
        return SURFACE.acceleration(q, w, force + extra - drag * w)

    for k in range(round(duration / T)):
        t = k * T
        force = force_scale * np.asarray(controller.update(t, p, v), dtype=float)
        times.append(t), ps.append(p.copy()), vs.append(v.copy()), fs.append(force)
        for _ in range(substeps):
            k1p, k1v = v, acc(p, v, force)
            k2p, k2v = v + 0.5 * h * k1v, acc(p + 0.5 * h * k1p, v + 0.5 * h * k1v, force)
            k3p, k3v = v + 0.5 * h * k2v, acc(p + 0.5 * h * k2p, v + 0.5 * h * k2v, force)
            k4p, k4v = v + h * k3v, acc(p + h * k3p, v + h * k3v, force)
            p = p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if np.hypot(*p) > SURFACE.profile.rho_max:
            raise AssertionError(f"ball escaped at t = {t:.2f} s")
    return np.array(times), np.array(ps), np.array(vs), np.array(fs)


def flat_speed(times, ps, vs, start):
    """Mean and std of the speed while on the flat after ``start`` (s)."""
    rho = np.hypot(ps[:, 0], ps[:, 1])
    mask = (times >= start) & (rho < 0.8 * SURFACE.flat_radius)
    speed = np.hypot(vs[mask, 0], vs[mask, 1])
    return speed.mean(), speed.std()


# -- energy relations ---------------------------------------------------------------------------------


def test_energy_law_and_radial_period_match_a_simulation():
    assert climb_height(0.75) == pytest.approx(7 * 0.75**2 / (10 * 9.81))  # 40 mm (physics.md §5)
    assert speed_for_height(climb_height(0.3)) == pytest.approx(0.3)
    # Free radial oscillation (no drag, no force): period from the simulation's zero crossings.
    zero = PositionRegulator(PLATFORM, gains=None)
    zero.update = lambda t, p, v: np.zeros(2)
    times, ps, vs, _ = simulate(zero, (0.0, 0.0), (0.24, 0.0), 3.5, drag=0.0)
    crossings = times[1:][(ps[:-1, 0] < 0) & (ps[1:, 0] >= 0)]
    assert np.diff(crossings).mean() == pytest.approx(radial_period(SURFACE, 0.24), rel=2e-3)
    # Energy conservation of the test plant (second check of the model it integrates).
    vertical = np.sum(SURFACE.profile.gradient_xy(ps) * vs, axis=1)  # zdot = grad f . qdot
    energy = 0.5 * SURFACE.inertance * (np.sum(vs**2, axis=1) + vertical**2) + SURFACE.mass * 9.81 * SURFACE.height(ps)
    assert np.ptp(energy) < 2e-5 * energy[0]  # RK4 across the C1 joins (curvature jumps)


def test_exit_speed_reaches_the_commanded_apex_in_a_climb_with_drag():
    drag = 0.1
    for apex in (0.004, 0.008):
        exit_ = exit_speed_for_apex(SURFACE, apex, drag=drag)
        assert exit_.lossless == pytest.approx(np.sqrt(10 * 9.81 * apex / 7))
        assert exit_.with_losses > exit_.lossless
        coast = PositionRegulator(PLATFORM)
        coast.update = lambda t, p, v: np.zeros(2)
        start = np.array([SURFACE.flat_radius, 0.0])
        _, ps, _, _ = simulate(coast, start, (exit_.with_losses, 0.0), 0.6, drag=drag, substeps=8)
        assert SURFACE.height(ps).max() == pytest.approx(apex, abs=5e-5)
    with pytest.raises(MagmanError):
        exit_speed_for_apex(SURFACE, 0.05)


# -- regulation -----------------------------------------------------------------------------------------


def test_regulation_settles_on_the_flat_and_holds_on_the_rim_with_gravity_feedforward():
    regulator = PositionRegulator(PLATFORM, target=(0.01, -0.02))
    _, ps, _, _ = simulate(regulator, (-0.02, 0.02), (0.0, 0.0), 6.0)
    assert np.linalg.norm(ps[-1] - [0.01, -0.02]) < 1e-3
    rim_target = (0.042, 0.042)  # rho = 59 mm, on the rim (slope 4 deg)
    with_ff = PositionRegulator(PLATFORM, target=rim_target)
    without = PositionRegulator(PLATFORM, target=rim_target, gravity_feedforward=False)
    _, ps_ff, _, _ = simulate(with_ff, (0.03, 0.03), (0, 0), 2.0)
    _, ps_no, _, _ = simulate(without, (0.03, 0.03), (0, 0), 2.0)
    error_ff = np.linalg.norm(ps_ff[-1] - rim_target)
    error_no = np.linalg.norm(ps_no[-1] - rim_target)
    assert error_ff < 0.3 * error_no


# -- oscillations -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("drag", [0.1, 0.15])
def test_natural_oscillation_reaches_the_target_speed_despite_drag(drag):
    angle = np.radians(30.0)
    controller = NaturalOscillation(PLATFORM, 0.24, angle)  # assumes the nominal b = 0.1
    along = np.array([np.cos(angle), np.sin(angle)])
    across = np.array([-along[1], along[0]])
    times, ps, vs, _ = simulate(controller, 0.01 * along + 0.005 * across, (0.0, 0.0), 10.0, drag=drag)
    mean, _ = flat_speed(times, ps, vs, 6.0)
    assert mean == pytest.approx(0.24, rel=0.05)
    cross = ps[times >= 6.0] @ across
    assert np.sqrt(np.mean(cross**2)) < 1e-3
    assert np.max(np.hypot(ps[:, 0], ps[:, 1])) < SURFACE.profile.rho_max


def test_natural_oscillation_survives_a_weaker_force_constant():
    controller = NaturalOscillation(PLATFORM, 0.24, 0.0)
    times, ps, vs, _ = simulate(controller, (0.0, 0.004), (0.0, 0.0), 10.0, force_scale=0.8)
    mean, _ = flat_speed(times, ps, vs, 6.0)
    assert mean == pytest.approx(0.24, rel=0.05)


def test_thesis_natural_oscillation_settles_near_f_over_b():
    controller = NaturalOscillation(PLATFORM, 0.24, 0.0, mode="thesis")
    times, ps, vs, _ = simulate(controller, (0.01, 0.0), (0.05, 0.0), 14.0, drag=0.1)
    mean, _ = flat_speed(times, ps, vs, 9.0)
    assert mean == pytest.approx(0.025 / 0.1, rel=0.2)


@pytest.mark.parametrize("shape", ["natural", "triangle"])
def test_reference_oscillation_tracks_its_reference(shape):
    controller = ReferenceOscillation(PLATFORM, 0.24, np.pi / 2, shape=shape)
    times, ps, vs, _ = simulate(controller, (0.0, 0.0), (0.0, 0.0), 8.0)
    s_ref, _, _ = controller.reference(times)
    late = times > 4.0
    on_flat = late & (np.abs(ps[:, 1]) < SURFACE.flat_radius)
    error = ps[on_flat, 1] - s_ref[on_flat]
    assert np.sqrt(np.mean(error**2)) < (3e-3 if shape == "natural" else 1.5e-2)
    assert np.sqrt(np.mean(ps[late, 0] ** 2)) < 1e-3  # cross axis (x) held at zero
    mean, _ = flat_speed(times, ps, vs, 4.0)
    assert mean == pytest.approx(0.24, rel=0.1 if shape == "natural" else 0.3)


def _bump_force(p):
    """The cross force of bumps along the x axis: the slope of h = a sin(k x) cos(k' y) (here a place force)."""
    return np.array([0.0, 0.012 * np.sin(2 * np.pi * p[0] / 0.15 + 0.8)])


def test_learned_cross_feedforward_removes_a_force_that_repeats_with_the_place():
    # A cross force that depends on the place along the axis (as bumps' slopes do) reaches the
    # oscillating ball at 1-3 Hz, above what the cross PID rejects; the learner's table removes it.
    rms = {}
    for learning in (False, True):
        controller = NaturalOscillation(PLATFORM, 0.24, 0.0, learning=learning)
        times, ps, vs, _ = simulate(controller, (0.01, 0.0), (0.0, 0.0), 12.0, disturbance=_bump_force)
        late = times >= 8.0
        rms[learning] = np.sqrt(np.mean(ps[late, 1] ** 2))
        assert flat_speed(times, ps, vs, 8.0)[0] == pytest.approx(0.24, rel=0.05)
    assert rms[True] < 0.4 * rms[False]
    table = np.array(controller.learner.tables)  # what it learned cancels the force on the flat
    nodes = controller.learner.positions
    flat = np.abs(nodes) < 0.8 * SURFACE.flat_radius
    wanted = -np.array([_bump_force((s, 0.0))[1] for s in nodes[flat]])
    assert np.sqrt(np.mean((table[:, flat] - wanted) ** 2)) < 0.4 * np.sqrt(np.mean(wanted**2))


def test_learner_is_clamped_to_the_coils_reach_and_resets():
    controller = NaturalOscillation(PLATFORM, 0.24, 0.0, learning={"smoothing": 0.0, "leak": 0.0})
    learner = controller.learner
    reach = controller.cross_reach(learner.positions)
    coils = CoilModel.from_platform(PLATFORM)
    # Reach = the support function of the achievable zonotope across the axis (all pulling coils on).
    for s in (0.0, 0.06):
        g = coils.force_matrix(np.array([[s, 0.0]]), np.array([coils.height + SURFACE.height(np.array([s, 0.0]))]))[0]
        assert controller.cross_reach([s])[0] == pytest.approx(coils.w_max * np.maximum(g[1], 0).sum(), rel=1e-9)
    assert reach[np.abs(learner.positions) < 0.03].min() > 0.2  # inside the array: hundreds of mN
    assert reach[np.abs(learner.positions) > 0.075].max() < 0.01  # high on the rim: a few mN
    for _ in range(2000):  # a large error that never goes away: the table saturates at the reach
        learner.step(0.07, 0.1, 0.05, 0.0)
    assert np.all(np.abs(learner.tables[0]) <= np.array(learner.limits) + 1e-15)
    assert max(learner.tables[0]) == pytest.approx(learner.limits[learner._locate(0.07)[0]], rel=1e-6)
    controller.reset()
    assert not any(learner.tables[0]) and not any(learner.tables[1])


def test_requests_beyond_the_outer_coils_are_ones_the_coils_can_give():
    # Coils only pull towards themselves: beyond the outer column (37.5 mm) nothing pushes outward,
    # and a cross force needs an inward pull of (|s| - 37.5 mm) / 37.5 mm per newton (corner coil).
    controller = NaturalOscillation(PLATFORM, 0.24, 0.0, learning=False)
    assert controller.inward_ratio(0.02) == 0.0
    assert controller.inward_ratio(0.06) == pytest.approx((0.06 - 0.0375) / 0.0375, rel=1e-6)
    assert controller.inward_ratio(-0.06) == pytest.approx(controller.inward_ratio(0.06))
    coils = CoilModel.from_platform(PLATFORM)
    for s, along, across in [(0.06, 0.0, 0.005), (0.05, 0.03, -0.01), (-0.065, -0.002, 0.004), (0.06, 0.0, 0.03)]:
        shaped = controller._reachable(s, along, across)
        assert shaped * np.sign(s) <= -controller.inward_ratio(s) * abs(across) + 1e-15
        _, deficit_raw = force_usage(coils, [[s, 0.0]], [[along, across]])
        _, deficit = force_usage(coils, [[s, 0.0]], [[shaped, across]])
        if abs(across) < 0.02:  # small forces: the shaped request is inside the achievable set
            assert deficit[0] < 1e-9 < deficit_raw[0]
        else:  # beyond the coils' magnitude there: still closer
            assert deficit[0] < 0.7 * deficit_raw[0]
    assert controller._reachable(0.02, 0.03, 0.02) == 0.03  # inside the array: untouched


def test_oscillation_speed_that_would_escape_is_refused():
    with pytest.raises(MagmanError):
        NaturalOscillation(PLATFORM, 0.5)


# -- reachability and tracking -------------------------------------------------------------------------------


def test_zonotope_usage_and_deficit_agree_with_linear_programs():
    coils = CoilModel.from_platform(PLATFORM)
    rng = np.random.default_rng(7)
    positions = rng.uniform(-0.07, 0.07, (16, 2))
    forces = rng.normal(0, 0.25, (16, 2))
    usage, deficit = force_usage(coils, positions, forces)
    g_all = coils.force_matrix(positions[:, None, :])[:, 0] * coils.w_max
    for g, f, u, d in zip(g_all, forces, usage, deficit):
        k = g.shape[1]
        # min s: G x = F, 0 <= x <= s (x = w / w_max)
        lp = scipy.optimize.linprog(
            np.r_[np.zeros(k), 1.0],
            A_ub=np.c_[np.eye(k), -np.ones(k)],
            b_ub=np.zeros(k),
            A_eq=np.c_[g, np.zeros(2)],
            b_eq=f,
            bounds=[(0, None)] * (k + 1),
        )
        if lp.status == 2:  # infeasible: no scale of the coils' set holds F
            assert u == np.inf and d > 0
        else:
            assert lp.status == 0 and u == pytest.approx(lp.x[-1], rel=1e-6, abs=1e-9)
        nearest = scipy.optimize.lsq_linear(g, f, bounds=(0.0, 1.0), tol=1e-12)
        assert d == pytest.approx(np.linalg.norm(g @ nearest.x - f), abs=1e-6)


def test_reachability_accepts_the_30mm_circle_and_rejects_impossible_paths():
    ok = check_reachable(PLATFORM, circle(0.03, 3.0))
    assert ok.ok and ok.usage < 0.8
    assert check_reachable(PLATFORM, figure_eight()).ok
    assert check_reachable(PLATFORM, rim_path(PLATFORM)).ok
    with pytest.raises(MagmanError, match=r"not reachable: at t = .* s, p = \("):
        check_reachable(PLATFORM, circle(0.03, 0.4))
    with pytest.raises(MagmanError, match="leaves the surface"):
        check_reachable(PLATFORM, circle(0.12, 5.0))
    with pytest.raises(MagmanError, match="not reachable"):
        TrajectoryTracker(PLATFORM, rim_path(PLATFORM, 0.062, speed_factor=1.0))


@pytest.mark.parametrize("make_path, limit", [(lambda: circle(0.03, 3.0), 1e-3), (lambda: figure_eight(), 1.5e-3),
                                              (lambda: rim_path(PLATFORM), 2e-3)])
def test_tracker_follows_paths_on_the_simplified_plant(make_path, limit):
    path = make_path()
    tracker = TrajectoryTracker(PLATFORM, path)
    p0, v0, _ = path.sample(0.0)
    times, ps, _, _ = simulate(tracker, p0, v0, path.horizon + 1.0, drag=0.13)  # drag 30 % above nominal
    p_ref, _, _ = path.sample(times)
    error = np.linalg.norm(ps - p_ref, axis=1)
    assert np.sqrt(np.mean(error**2)) < limit


def test_apex_controller_reaches_the_commanded_height():
    controller = ApexController(PLATFORM, 0.007, np.radians(-60.0))
    _, ps, _, _ = simulate(controller, (0.0, 0.0), (0.0, 0.0), 5.0)
    assert controller.phase == "catch"
    assert SURFACE.height(ps).max() == pytest.approx(0.007, abs=5e-4)
    assert controller.observed_apex == pytest.approx(SURFACE.height(ps).max(), abs=1e-5)
    with pytest.raises(MagmanError):
        ApexController(PLATFORM, 0.02)


def test_apex_controller_learns_over_shots_with_unmodelled_drag():
    controller = ApexController(PLATFORM, 0.006, 0.0, shots=3)
    simulate(controller, (0.0, 0.0), (0.0, 0.0), 12.0, drag=0.25)
    assert len(controller.apexes) == 3
    assert abs(controller.apexes[-1] - 0.006) < abs(controller.apexes[0] - 0.006)
    assert controller.apexes[-1] == pytest.approx(0.006, abs=5e-4)


@pytest.mark.parametrize("path", [circle(0.03, 3.0), figure_eight(), rim_path(PLATFORM)],
                         ids=["circle", "eight", "rim"])
def test_path_scalar_samples_equal_the_vectorized_ones_and_derivatives_are_consistent(path):
    times = np.linspace(0.0, path.horizon, 301)
    p, v, a = path.sample(times)
    for i in range(0, 301, 17):
        ps, vs, as_ = path.sample(float(times[i]))
        assert (ps == pytest.approx(p[i], abs=1e-14) and vs == pytest.approx(v[i], abs=1e-12)
                and as_ == pytest.approx(a[i], abs=1e-10))
    # v and a are the time derivatives of p (central differences).
    dt = times[1] - times[0]
    assert ((p[2:] - p[:-2]) / (2 * dt)) == pytest.approx(v[1:-1], abs=2e-4)
    assert ((v[2:] - v[:-2]) / (2 * dt)) == pytest.approx(a[1:-1], abs=5e-3)
    assert np.linalg.norm(v[0]) == 0.0  # starts at rest


class _BiasedVelocity:
    """Feeds the controller a velocity estimate 6 % too fast (as a mis-modelled estimator might)."""

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()

    def update(self, t, p, v):
        return self.inner.update(t, p, 1.06 * np.asarray(v))


def test_timed_flat_crossings_remove_a_velocity_estimate_bias():
    results = {}
    for gain in (0.0, 0.5):
        controller = NaturalOscillation(PLATFORM, 0.24, 0.0, pass_gain=gain)
        times, ps, vs, _ = simulate(_BiasedVelocity(controller), (0.01, 0.0), (0.0, 0.0), 12.0)
        results[gain] = flat_speed(times, ps, vs, 8.0)[0]
    assert results[0.0] == pytest.approx(0.24 / 1.06, rel=0.02)  # the energy loop alone trusts the estimate
    assert results[0.5] == pytest.approx(0.24, rel=0.02)


def test_task_arena_begins_with_its_learner_and_extends_the_axis_layout():
    # The kernels find every field by its row in the layout's table: a longer layout keeps the rows
    # of the one it extends, so the learner's and the axis task's kernels read a task's arena as is.
    controller = NaturalOscillation(PLATFORM, 0.24, 0.0)
    learner, layout = controller.learner, controller.layout
    rows = len(learner.layout.names)
    assert np.array_equal(layout.table[:rows], learner.layout.table)
    assert np.shares_memory(learner.tables, controller.arena[layout.slice("tables")])
    reference = ReferenceOscillation(PLATFORM, 0.24, 0.0, learning=False)
    assert layout.names[: len(reference.layout.names)] == reference.layout.names
    # The cross PID's state is the arena's: a step moves it, a reset clears it.
    controller.update(0.0, np.array([0.01, 0.002]), np.array([0.1, 0.0]))
    assert controller.arena[layout.slice("pid_state")].any()
    assert controller.cross_pid.integral != 0.0 or controller.cross_pid.derivative != 0.0
    controller.reset()
    assert not controller.arena[layout.slice("pid_state")].any() and not learner.tables.any()
