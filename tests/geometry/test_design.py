import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from magman import config
from magman.errors import MagmanError
from magman.geometry.design import (
    STANDARD_GRAVITY,
    Design,
    angle_from_rim_radius,
    climb_height,
    design_table,
    max_flat_speed,
    rim_height,
    rim_radius_from_angle,
    rim_radius_from_speed,
    slip_limit_angle,
    speed_for_height,
)
from magman.geometry.profiles import centre_profile

R, R_BUILD = 0.053, 0.103


def test_thesis_table_2_1():
    # Table 2.1: alpha_max = 28 deg 30', R = 53 mm, r_s = 104.5 mm, v_max = 42.2 cm/s.
    r_s = float(rim_radius_from_angle(math.radians(28.5), R_BUILD, R))
    assert r_s == pytest.approx(0.1045, abs=0.5e-3)  # 104.8 mm, the thesis rounds to 104.5
    alpha = math.degrees(float(angle_from_rim_radius(0.1045, R_BUILD, R)))
    assert abs(alpha - 28.5) < 6 / 60  # 28 deg 35'
    assert float(max_flat_speed(0.1045, R_BUILD, R)) == pytest.approx(0.422, abs=0.5e-3)
    design = Design.from_platform(config.load("filip2015"))
    assert design.flat_radius == pytest.approx(0.053)
    assert design.rim_radius == pytest.approx(0.1045)
    assert round(design.v_max * 100, 1) == 42.2
    assert abs(design.alpha_max_deg - 28.5) < 6 / 60
    rows = design_table([28.5], R, R_BUILD)
    assert rows[0]["r_s"] == pytest.approx(r_s) and round(rows[0]["v_max"] * 100, 1) == 42.2


def test_climb_height_eq_2_5_and_energy_balance():
    # 0.75 m/s climbs 40 mm (thesis eq. 2.5).
    assert float(climb_height(0.75)) == pytest.approx(0.040, abs=0.3e-3)
    # Energy balance written out: translational + rotational kinetic energy = m g h.
    mass, radius = 0.11, 0.015
    for k in (0.4, 2 / 3, 0.5):
        v = np.array([0.1, 0.42, 0.75])
        omega = v / radius
        kinetic = 0.5 * mass * v**2 + 0.5 * (k * mass * radius**2) * omega**2
        np.testing.assert_allclose(climb_height(v, inertia_factor=k), kinetic / (mass * STANDARD_GRAVITY))
        np.testing.assert_allclose(speed_for_height(climb_height(v, k), k), v)


def test_climb_height_matches_rolling_up_the_arc():
    # Second formulation: the centre of a rolling ball moves on the arc of radius r_e = r_s - r_b;
    # (1 + k) r_e theta'' = -g sin(theta). Integrate from the bottom until it stops.
    r_e, k, v0 = 0.0895, 0.4, 0.39
    stop = lambda t, y: y[1]  # noqa: E731
    stop.terminal, stop.direction = True, -1
    sol = solve_ivp(lambda t, y: [y[1], -STANDARD_GRAVITY * np.sin(y[0]) / ((1 + k) * r_e)],
                    (0, 2), [0.0, v0 / r_e], events=stop, rtol=1e-10, atol=1e-12)
    theta = sol.y_events[0][0][0]
    assert r_e * (1 - math.cos(theta)) == pytest.approx(float(climb_height(v0, k)), rel=1e-6)


def test_round_trips_vectorized():
    rng = np.random.default_rng(1)
    r_s = rng.uniform(0.051, 0.4, 200)
    alpha = angle_from_rim_radius(r_s, R_BUILD, R)
    np.testing.assert_allclose(rim_radius_from_angle(alpha, R_BUILD, R), r_s, rtol=1e-12)
    v = max_flat_speed(r_s, R_BUILD, R)
    np.testing.assert_allclose(rim_radius_from_speed(v, R_BUILD, R), r_s, rtol=1e-9)
    speeds = rng.uniform(0.05, 0.8, 200)
    np.testing.assert_allclose(max_flat_speed(rim_radius_from_speed(speeds, R_BUILD, R), R_BUILD, R), speeds, rtol=1e-9)
    # eq. 2.8: the designed arc passes through (r_build, h) with h the climb height.
    r_from_v = rim_radius_from_speed(speeds, R_BUILD, R)
    h = climb_height(speeds)
    np.testing.assert_allclose((R_BUILD - R) ** 2 + (h - r_from_v) ** 2 - r_from_v**2, 0.0, atol=1e-15)


def test_h_max_is_the_escape_rise_over_the_rim_edge():
    # A ball passing the rim edge pivots about it; its centre is highest right above the edge.
    design = Design.from_platform(config.load("filip2015"))
    edge = np.array([design.build_radius, design.h_max])  # support frame, z = 0 on the printed flat
    theta = np.linspace(design.alpha_max, -0.2, 2001)  # tilt of edge->centre from the vertical
    centre_z = edge[1] + design.ball_radius * np.cos(theta)
    # rise of the centre relative to its height on the flat (r_b above the printed flat)
    assert centre_z.max() - design.ball_radius == pytest.approx(design.h_max, abs=1e-9)
    # When the contact point reaches the edge the centre is lower: on the offset arc (profiles.py).
    centre = centre_profile(config.load("filip2015").surface, design.ball_radius)
    assert design.contained_rise == pytest.approx(float(centre.height(centre.rho_max)), rel=1e-12)
    assert centre_z[0] - design.ball_radius == pytest.approx(design.contained_rise, abs=1e-12)
    assert design.v_contained < design.v_max


def _escapes(design, speed):
    """Roll a ball from the flat at ``speed``: up the centre arc, then pivoting about the rim edge.

    Phase 1: the centre moves on the arc of radius r_e = r_s - r_b, (1 + k) r_e phi'' = -g sin(phi),
    until the contact point reaches r_build (phi = alpha_max). Phase 2: it pivots about the edge,
    theta = tilt of edge->centre from the vertical, (1 + k) r_b theta'' = g sin(theta); it escapes
    when theta passes 0. Returns (escaped, least normal force per mass on the edge).
    """
    g, k, r_b = STANDARD_GRAVITY, design.inertia_factor, design.ball_radius
    r_e = design.rim_radius - r_b
    at_edge = lambda t, y: y[0] - design.alpha_max  # noqa: E731
    at_edge.terminal = True
    stopped = lambda t, y: y[1]  # noqa: E731
    stopped.terminal, stopped.direction = True, -1
    arc = solve_ivp(lambda t, y: [y[1], -g * np.sin(y[0]) / ((1 + k) * r_e)], (0, 5), [0.0, speed / r_e],
                    events=[at_edge, stopped], rtol=1e-11, atol=1e-13)
    if arc.t_events[0].size == 0:
        return False, math.inf
    omega = arc.y_events[0][0][1] * r_e / r_b  # same centre speed on the pivot circle
    over = lambda t, y: y[0]  # noqa: E731
    over.terminal = True
    back = lambda t, y: y[1]  # noqa: E731
    back.terminal, back.direction = True, 1
    pivot = solve_ivp(lambda t, y: [y[1], g * np.sin(y[0]) / ((1 + k) * r_b)], (0, 5), [design.alpha_max, -omega],
                      events=[over, back], rtol=1e-11, atol=1e-13, dense_output=True)
    theta, rate = pivot.y
    normal = g * np.cos(theta) - r_b * rate**2  # centripetal need on the edge
    return pivot.t_events[0].size > 0, float(normal.min())


def test_v_max_separates_rolling_back_from_escaping():
    design = Design.from_platform(config.load("filip2015"))
    escaped, normal = _escapes(design, 0.995 * design.v_max)
    assert not escaped and normal > 0  # stays on the edge and rolls back in
    escaped, _ = _escapes(design, 1.005 * design.v_max)
    assert escaped
    # Below v_contained the contact point never reaches the edge.
    assert _escapes(design, 0.99 * design.v_contained) == (False, math.inf)


def test_slip_limit_from_the_friction_needed_to_roll():
    # Rolling down a slope alpha needs friction F = k/(1+k) m g sin(alpha) <= mu m g cos(alpha).
    for mu, k in ((0.3, 0.4), (0.1, 2 / 3)):
        alpha = float(slip_limit_angle(mu, k))
        needed = k / (1 + k) * math.sin(alpha) / math.cos(alpha)
        assert needed == pytest.approx(mu)
    assert math.degrees(float(slip_limit_angle(0.3))) == pytest.approx(math.degrees(math.atan(3.5 * 0.3)))


def test_first_design_figures():
    first = Design.from_platform(config.load("filip2015")).first_design()
    assert first.alpha_max_deg == pytest.approx(90.0)
    assert first.contained_rise == pytest.approx(0.035)  # thesis: r_s - r_b = 35 mm
    assert first.radius_at_angle(math.radians(28.5)) == pytest.approx(0.077, abs=0.5e-3)  # thesis: about 77 mm


def test_parabolic_and_flat_designs():
    parabolic = config.replace(config.load("filip2015"), surface={"kind": "parabolic", "parabola_coefficient": 5.0})
    d = Design.from_platform(parabolic)
    u = R_BUILD - R
    assert d.alpha_max == pytest.approx(math.atan(2 * 5.0 * u))
    assert d.h_max == pytest.approx(5.0 * u**2)
    assert d.rim_radius == pytest.approx(1 / (2 * 5.0), rel=1e-6)
    flat = Design.from_platform(config.load("flat"))
    assert flat.alpha_max == 0 and math.isinf(flat.v_max)


@pytest.mark.parametrize(
    "call",
    [
        lambda: rim_radius_from_angle(math.radians(91), R_BUILD, R),
        lambda: rim_radius_from_angle(0.0, R_BUILD, R),
        lambda: angle_from_rim_radius(0.04, R_BUILD, R),
        lambda: angle_from_rim_radius(-0.1, R_BUILD, R),
        lambda: rim_height(0.1, R, R_BUILD),
        lambda: rim_radius_from_speed(0.9, R_BUILD, R),
        lambda: speed_for_height(-0.01),
    ],
)
def test_bad_input_raises(call):
    with pytest.raises(MagmanError):
        call()
