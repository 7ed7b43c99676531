"""Unit tests of the multi-ball pieces: barrier, association, phase estimation."""

import numpy as np
import pytest

import magman.config as config
from magman.control.barrier import PairBarrier
from magman.control.cascade import CascadeController, OrbitPhase, phase_plane_angle, wrap_angle
from magman.estimation.association import DetectionAssociator
from magman.geometry.profiles import centre_profile


@pytest.fixture(scope="module")
def small():
    return config.load("filip2015-small-ball")


# ---------------------------------------------------------------- barrier
def _project(force, matrix, lower):
    """Smallest change of the stacked force that satisfies one half-space matrix @ F >= lower."""
    a = matrix[0]
    violation = lower[0] - a @ force
    return force + max(violation, 0.0) / (a @ a) * a


@pytest.mark.parametrize("use_barrier, expect_safe", [(True, True), (False, False)])
def test_barrier_keeps_distance_against_adversarial_force(small, use_barrier, expect_safe):
    """Two balls as double integrators (flat, a = F / M) pushed straight at each other."""
    platform = config.replace(small, plant={"tilt_deg": 0.0})
    barrier = PairBarrier(platform, 2, margin=0.004, rate=6.0, include_gravity=False, drag=0.0)
    inertance = 1.4 * platform.ball.mass
    p = np.array([[-0.04, 0.001], [0.04, -0.001]])
    v = np.zeros((2, 2))
    dt = 1e-3
    distances = []
    for _ in range(4000):
        # adversary: 0.1 N each toward the other ball, whatever the state
        dp = p[1] - p[0]
        push = 0.1 * dp / np.linalg.norm(dp)
        nominal = np.concatenate([push, -push])
        if use_barrier:
            # the barrier's known forces include the attraction; the synthetic plant gets it too
            matrix, lower, _ = barrier.rows(p, v)
            force = _project(nominal, matrix, lower)
        else:
            force = nominal
        force = force.reshape(2, 2) + barrier.known_forces(p, v)
        v = v + dt * force / inertance
        p = p + dt * v
        distances.append(np.linalg.norm(p[1] - p[0]))
    if expect_safe:
        assert min(distances) >= barrier.d_min[0] - 2e-4
        assert min(distances) < barrier.d_min[0] + 0.003  # it did get pushed up to the boundary
    else:
        assert min(distances) < barrier.contact_distance[0]


def test_barrier_rows_match_finite_difference(small):
    """The row is d2h/dt2 + 2 lam hdot + lam^2 h linearized: check against a numerical h(t)."""
    barrier = PairBarrier(small, 3, rate=4.0, include_gravity=False, drag=0.0)
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.04, 0.04, (3, 2))
    v = rng.uniform(-0.2, 0.2, (3, 2))
    forces = rng.uniform(-0.05, 0.05, (3, 2))
    matrix, lower, h = barrier.rows(p, v)
    acc = (forces + barrier.known_forces(p, v)) * barrier.alpha[:, None]
    dt = 1e-4

    def h_at(tau):
        q = p + v * tau + 0.5 * acc * tau**2
        return np.sum((q[barrier.first] - q[barrier.second]) ** 2, axis=1) - barrier.d_min**2

    hdot = (h_at(dt) - h_at(-dt)) / (2 * dt)
    hddot = (h_at(dt) - 2 * h_at(0) + h_at(-dt)) / dt**2
    lam = barrier.rate
    cbf = hddot + 2 * lam * hdot + lam**2 * h
    np.testing.assert_allclose(matrix @ forces.ravel() - lower, cbf, rtol=1e-5, atol=1e-8)
    # the hot-path check agrees with the rows, and keeps them for the constrained allocation
    assert barrier.violated(p, v, forces) == bool(np.any(matrix @ forces.ravel() < lower))
    kept = barrier.last_constraints()
    np.testing.assert_array_equal(kept.matrix, matrix)
    np.testing.assert_array_equal(kept.lower, lower)
    assert kept.soft
    # forces that push every pair apart hard enough meet every row
    apart = np.zeros((3, 2))
    for i, j in zip(barrier.first, barrier.second):
        u = (p[i] - p[j]) / np.linalg.norm(p[i] - p[j])
        apart[i] += 50 * u
        apart[j] -= 50 * u
    assert not barrier.violated(p, v, apart)


# ---------------------------------------------------------------- association
def test_association_keeps_identities_through_crossing_and_missed_frame():
    rng = np.random.default_rng(7)
    rate = 35.0
    times = np.arange(0, 1.2, 1 / rate)
    # two balls crossing paths: they pass 12 mm apart (closer than the gate) at t = 0.6 s
    start = np.array([[-0.09, 0.006], [0.09, -0.006]])
    vel = np.array([[0.15, 0.0], [-0.15, 0.0]])
    assoc = DetectionAssociator(2, gate=0.02)
    estimate = start.copy()
    est_vel = vel.copy()
    missed_frame = 21  # ball 1 unseen in this frame (just after the crossing)
    for k, t in enumerate(times):
        truth = start + vel * t
        detections = truth + rng.normal(0, 3e-4, truth.shape)
        if k == missed_frame:
            detections = detections[:1]
        order = rng.permutation(len(detections))  # the camera does not keep an order
        result = assoc.assign(detections[order], estimate + est_vel / rate * 0, t)
        if k == missed_frame:
            assert result.matched.tolist() == [True, False]
            assert np.all(np.isnan(result.measured[1]))
        else:
            assert result.matched.all()
            np.testing.assert_allclose(result.measured, truth, atol=2e-3)
        # constant-velocity estimator: correct with what was matched, predict one frame
        estimate = np.where(result.matched[:, None], result.measured, estimate)
        estimate = estimate + est_vel / rate


def test_association_gates_out_far_detection_and_regains_ball():
    assoc = DetectionAssociator(2, gate=0.01, gate_growth=0.2)
    assoc.reset(0.0)  # both seen just now: the gates are at their smallest
    predicted = np.array([[0.0, 0.0], [0.05, 0.0]])
    result = assoc.assign([[0.0, 0.001], [0.08, 0.0], [np.nan, np.nan]], predicted, 0.0)
    assert result.matched.tolist() == [True, False]
    # a quarter second later ball 1's gate has grown to 0.06 m and the detection is accepted
    result = assoc.assign([[0.0, 0.001], [0.08, 0.0]], predicted, 0.25)
    assert result.matched.tolist() == [True, True]
    assert result.detection.tolist() == [0, 1]


def test_exhaustive_association_matches_hungarian_optimum():
    """The small-problem search gives scipy's gated optimum (most matches, then least cost)."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(3)
    for trial in range(300):
        balls = int(rng.integers(1, 5))
        count = int(rng.integers(0, 6))
        predicted = rng.uniform(-0.05, 0.05, (balls, 2))
        detections = rng.uniform(-0.05, 0.05, (count, 2))
        if count and trial % 3 == 0:
            detections[rng.integers(count)] = np.nan
        assoc = DetectionAssociator(balls, gate=0.03)
        assoc.reset(0.0)
        result = assoc.assign(detections, predicted, 0.0)
        expected = np.full(balls, -1)
        valid = np.flatnonzero(np.all(np.isfinite(detections), axis=1)) if count else np.zeros(0, int)
        if valid.size:
            cost = np.sum((predicted[:, None] - detections[None, valid]) ** 2, axis=-1) / 0.03**2
            allowed = cost <= 1.0
            rows, cols = linear_sum_assignment(np.where(allowed, cost, 1e6))
            keep = allowed[rows, cols]
            expected[rows[keep]] = valid[cols[keep]]
        assert result.detection.tolist() == expected.tolist(), (trial, balls, count)
        np.testing.assert_array_equal(result.matched, expected >= 0)
        assert np.all(np.isnan(result.measured[expected < 0]))


# ---------------------------------------------------------------- phase
def test_phase_plane_angle_on_clean_sinusoid():
    t = np.linspace(0, 3, 500)
    omega, amplitude, phase0 = 3.9, 0.08, 0.7
    s = amplitude * np.sin(omega * t + phase0)
    v = amplitude * omega * np.cos(omega * t + phase0)
    phase = phase_plane_angle(s, v, amplitude, amplitude * omega)
    np.testing.assert_allclose(wrap_angle(phase - (omega * t + phase0)), 0.0, atol=1e-9)


def test_orbit_phase_is_uniform_in_time_on_frictionless_orbit(small):
    """Integrate radial rolling on the real bowl profile (RK4), phase must advance linearly."""
    profile = centre_profile(small.surface, small.ball.radius)
    orbit = OrbitPhase(small)

    def acc(x, v):
        r = abs(x)
        zp = profile.slope(r) * np.sign(x)
        return -(zp * profile.second(r) * v * v + (5 / 7) * 9.81 * zp) / (1 + zp * zp)

    x, v, dt = 0.0, 0.21, 5e-4
    ts, phases = [], []
    for k in range(3600):  # a little more than one period (1.7 s)
        a1 = acc(x, v)
        a2 = acc(x + dt / 2 * v, v + dt / 2 * a1)
        a3 = acc(x + dt / 2 * (v + dt / 2 * a1), v + dt / 2 * a2)
        a4 = acc(x + dt * (v + dt / 2 * a2), v + dt * a3)
        x, v = (x + dt / 6 * (v + 2 * (v + dt / 2 * a1) + 2 * (v + dt / 2 * a2) + (v + dt * a3)),
                v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4))
        if k % 20 == 19:
            ts.append((k + 1) * dt)
            phases.append(float(orbit.estimate(x, v)[0]))
    ts, phases = np.array(ts), np.unwrap(phases)
    expected = 2 * np.pi / orbit.period(0.21)
    slope, offset = np.polyfit(ts, phases, 1)
    assert slope == pytest.approx(expected, rel=2e-3)
    assert np.max(np.abs(phases - (slope * ts + offset))) < np.radians(0.5)
    # the apex of the integrated orbit is where the energy runs out: z(apex) = (1 + k) V^2 / (2 g)
    assert float(profile.height(orbit.amplitude(0.21))) == pytest.approx(0.7 * 0.21**2 / 9.81, rel=1e-3)


def test_cascade_phase_loop_slows_the_ball_ahead(small):
    ctrl = CascadeController(small, [0.0, np.pi / 2], [0.0, np.pi / 2], auto_sign=False, staged=False)
    orbit = ctrl.orbit
    # ball 0 at its centre crossing, ball 1 at its centre crossing too: ball 1 is 90 deg ahead
    # of its command (it should lag by 90 deg), so it must slow down and ball 0 speed up.
    positions = np.array([[0.0, 0.0], [0.0, 0.0]])
    velocities = np.array([[0.24, 0.0], [0.0, 0.24]])
    ctrl.update(0.0, positions + [[0, 0], [0.03, 0]], velocities)  # off-axis ball 1 is harmless here
    assert ctrl.last_error[1] > 0 > ctrl.last_error[0]
    assert ctrl.last_speed_ref[1] < 0.24 < ctrl.last_speed_ref[0]
    assert orbit.period(ctrl.last_speed_ref[1]) > orbit.period(ctrl.last_speed_ref[0])


def test_cascade_hands_slots_to_the_nearest_balls(small):
    """Staged start: the slot (axis, lag, parking point) permutation of least total travel."""
    angles, lags = [0.0, 2 * np.pi / 3, 4 * np.pi / 3], [0.0, 2 * np.pi / 3, 4 * np.pi / 3]
    ctrl = CascadeController(small, angles, lags)
    park = ctrl.park.copy()
    order = [2, 0, 1]  # ball b lies next to the parking point of slot order[b]
    positions = park[order] * 0.8
    ctrl.update(0.0, positions, np.zeros((3, 2)))
    assert ctrl.slot_of_ball.tolist() == order
    np.testing.assert_allclose(ctrl.park, park[order])
    np.testing.assert_allclose(ctrl.commanded_lags, np.array(lags)[order])
    np.testing.assert_allclose(ctrl.axes, np.column_stack([np.cos(angles), np.sin(angles)])[order])
    ctrl.reset()  # back to the slots as given
    assert ctrl.slot_of_ball.tolist() == [0, 1, 2]
    np.testing.assert_allclose(ctrl.park, park)
