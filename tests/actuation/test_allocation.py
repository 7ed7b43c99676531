"""Force allocation: optimality against an independent solver, exclusion, several balls,
constraints, saturation, invalid input, and bounds for any input (hypothesis)."""

import math

import daqp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from magman import config
from magman.actuation import (
    STATUSES,
    Allocator,
    CoilModel,
    LinearForceConstraints,
    allocate,
    field_weight,
    peak_coil_force,
)
from magman.actuation.daqp_direct import DirectQP, c_interface_available

PLATFORM = config.load("filip2015")


@pytest.fixture(scope="module")
def one():
    return Allocator(PLATFORM, 1)


@pytest.fixture(scope="module")
def two():
    return Allocator(PLATFORM, 2)


def random_cases(rng, count, balls, radius=0.075, force=0.4):
    """Positions uniform in a disc inside the surface, forces up to ``force`` N in any direction."""
    rho = radius * np.sqrt(rng.uniform(0, 1, (count, balls)))
    phi = rng.uniform(0, 2 * np.pi, (count, balls))
    positions = np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)
    magnitude = force * rng.uniform(0, 1, (count, balls)) ** 2
    theta = rng.uniform(0, 2 * np.pi, (count, balls))
    forces = np.stack([magnitude * np.cos(theta), magnitude * np.sin(theta)], axis=-1)
    return positions, forces


def bvls_objective(problem):
    """The same scaled problem solved by scipy's bounded-variable least squares."""
    matrix, target, free = problem.least_squares()
    x = np.zeros(problem.A.shape[1])
    if free.any():
        x[free] = lsq_linear(matrix, target, bounds=(0.0, 1.0), method="bvls", tol=1e-13).x
    return problem.objective(x)


def kkt_violation(problem, x):
    """Largest violation of the KKT conditions of the box QP at x (scaled gradient units)."""
    gradient = 2 * problem.A.T @ (problem.A @ x - problem.b) + problem.mu + 2 * problem.g * x
    free = problem.upper > 0
    at_lower = free & (x <= 1e-9)
    at_upper = free & (x >= problem.upper - 1e-9)
    inside = free & ~at_lower & ~at_upper
    violation = np.concatenate([
        np.maximum(-gradient[at_lower], 0.0),  # could still decrease by raising x
        np.maximum(gradient[at_upper], 0.0),  # could still decrease by lowering x
        np.abs(gradient[inside]),
    ])
    return float(violation.max(initial=0.0))


# ------------------------------------------------------------------------ model and kernels


def test_hot_path_force_matrix_equals_the_coil_model():
    rng = np.random.default_rng(3)
    for balls in (1, 2, 3):
        allocator = Allocator(PLATFORM, balls)
        model = CoilModel.from_platform(PLATFORM, balls)
        for _ in range(20):
            p = rng.uniform(-0.09, 0.09, (balls, 2))
            z = rng.uniform(0.01, 0.03, balls)
            expected = model.force_matrix(p, z).reshape(2 * balls, -1)
            np.testing.assert_allclose(allocator.force_matrix(p, z), expected, rtol=1e-13, atol=0)
            flat = model.force_matrix(p).reshape(2 * balls, -1)
            np.testing.assert_allclose(allocator.force_matrix(p), flat, rtol=1e-13)


def test_reference_scale_is_the_peak_single_coil_force(one):
    assert peak_coil_force(one.model) == pytest.approx(0.71, abs=0.005)
    assert one.force_scale == peak_coil_force(one.model)


def test_produced_force_currents_and_excitations_are_consistent(one):
    rng = np.random.default_rng(4)
    positions, forces = random_cases(rng, 50, 1)
    model = one.model
    for p, F in zip(positions, forces):
        r = one.solve(p, F)
        assert r.ok
        np.testing.assert_allclose(r.force, model.force(p, r.w), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(field_weight(r.current, model.coefficients), r.w, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(r.u, r.current / model.i_max, rtol=1e-12)
        np.testing.assert_allclose(model.weights_from_excitation(r.u), r.w, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(r.residual, r.force - F, atol=1e-12)


# ------------------------------------------------------------------------ optimality


@pytest.mark.parametrize("balls, count", [(1, 800), (2, 400)])
def test_optimum_equals_bounded_least_squares_on_random_cases(balls, count):
    # 1200 cases in all: the DAQP optimum has the objective of scipy's BVLS on the same problem.
    allocator = Allocator(PLATFORM, balls)
    rng = np.random.default_rng(10 + balls)
    positions, forces = random_cases(rng, count, balls)
    worst_gap, worst_kkt, compared, beyond_screen = 0.0, 0.0, 0, 0
    for p, F in zip(positions, forces):
        result = allocator.solve(p, F)
        problem = allocator.reference_problem(p, F)
        assert result.ok and problem is not None
        x = result.w / allocator.w_max
        # Coils the first screen leaves out (a_k'b <= 0) that the optimum uses: the KKT re-solve's work.
        beyond_screen += np.any((x > 0) & (problem.A.T @ problem.b <= 0))
        ours = problem.objective(x)
        theirs = bvls_objective(problem)
        assert result.objective == pytest.approx(ours * allocator.force_scale**2, rel=1e-9, abs=1e-15)
        worst_gap = max(worst_gap, abs(ours - theirs) / max(abs(theirs), 1e-12))
        worst_kkt = max(worst_kkt, kkt_violation(problem, x))
        compared += 1
    assert compared == count
    assert beyond_screen > 0.02 * count
    assert worst_gap <= 1e-6
    assert worst_kkt <= 1e-6


def test_python_fallback_path_gives_the_same_optimum():
    direct = Allocator(PLATFORM, 2)
    fallback = Allocator(PLATFORM, 2, use_c_interface=False)
    assert not fallback.direct
    rng = np.random.default_rng(5)
    positions, forces = random_cases(rng, 100, 2)
    for p, F in zip(positions, forces):
        a, b = direct.solve(p, F), fallback.solve(p, F)
        assert a.status == b.status
        np.testing.assert_allclose(a.w, b.w, atol=1e-7 * direct.w_max)
        assert a.objective == pytest.approx(b.objective, rel=1e-7, abs=1e-14)


@pytest.mark.skipif(not c_interface_available(), reason="DAQP C layout not verified for this version")
def test_direct_qp_matches_daqp_solve_with_general_constraints():
    rng = np.random.default_rng(6)
    qp = DirectQP(6, 2)
    assert qp.direct
    for _ in range(200):
        root = rng.normal(size=(6, 6))
        H = root @ root.T + 0.1 * np.eye(6)
        f = rng.normal(size=6)
        A = rng.normal(size=(2, 6))
        upper = np.concatenate([rng.uniform(0.1, 1, 6), rng.uniform(0, 2, 2)])
        lower = np.concatenate([-rng.uniform(0.1, 1, 6), np.full(2, -1e30)])
        qp.H[:], qp.f[:], qp.A[:], qp.bupper[:], qp.blower[:], qp.sense[:] = H, f, A, upper, lower, 0
        flag, _ = qp.solve()
        x, _, flag_ref, _ = daqp.solve(H, f, A, upper, lower)
        assert flag == flag_ref
        np.testing.assert_allclose(qp.x, x, atol=1e-9)


@pytest.mark.parametrize("side", [8, 9])  # 64 coils: screened QP; 81: the full QP
def test_larger_arrays_reach_the_same_optimum(side):
    platform = config.replace(PLATFORM, coils={"rows": side, "columns": side, "pitch": 0.012})
    allocator = Allocator(platform, 1)
    assert allocator._screened == (side * side <= 64)
    rng = np.random.default_rng(side)
    positions, forces = random_cases(rng, 40, 1, radius=0.045, force=0.3)
    for p, F in zip(positions, forces):
        result = allocator.solve(p, F)
        problem = allocator.reference_problem(p, F)
        assert result.ok
        ours, theirs = problem.objective(result.w / allocator.w_max), bvls_objective(problem)
        assert abs(ours - theirs) <= 1e-6 * max(abs(theirs), 1e-12)


@pytest.mark.parametrize("balls", [1, 2, 3])
def test_active_set_optimum_is_exact_and_independent_of_the_warm_start(balls):
    # The hot path's active-set solver (warm-started from the previous optimum) against the full QP
    # solved by DAQP through daqp.solve, and against itself started cold before every problem.
    warm, cold = Allocator(PLATFORM, balls), Allocator(PLATFORM, balls)
    reference = Allocator(PLATFORM, balls, use_c_interface=False)
    rng = np.random.default_rng(30 + balls)
    positions, forces = random_cases(rng, 300, balls)
    worst_gap, worst_kkt = 0.0, 0.0
    for p, F in zip(positions, forces):
        cold.reset()
        a, c, r = warm.solve(p, F), cold.solve(p, F), reference.solve(p, F)
        assert a.status == r.status and a.iterations > 0
        np.testing.assert_array_equal(a.u, c.u)
        problem = warm.reference_problem(p, F)
        x = a.w / warm.w_max
        ours, theirs = problem.objective(x), problem.objective(r.w / warm.w_max)
        worst_gap = max(worst_gap, (ours - theirs) / max(abs(theirs), 1e-12))
        worst_kkt = max(worst_kkt, kkt_violation(problem, x))
    assert worst_gap <= 1e-12  # never worse than DAQP's optimum beyond round-off
    assert worst_kkt <= 1e-10


def test_active_set_hands_a_problem_it_cannot_finish_to_daqp():
    normal, capped = Allocator(PLATFORM, 2), Allocator(PLATFORM, 2)
    capped.active_set_iterations = 1  # most problems need more: the screened DAQP QP takes them
    rng = np.random.default_rng(8)
    positions, forces = random_cases(rng, 100, 2)
    for p, F in zip(positions, forces):
        a, b = normal.solve(p, F), capped.solve(p, F)
        assert a.status == b.status
        np.testing.assert_allclose(b.w, a.w, atol=1e-6 * normal.w_max)
        assert b.objective == pytest.approx(a.objective, rel=1e-9, abs=1e-14)


def _constrained_objective(result, constraints):
    """The soft-constrained QP's objective (N^2): the allocation objective plus the slack's penalty."""
    slack = result.constraint_slack
    return result.objective + constraints.slack_weight * slack.sum() + (slack**2).sum()


def test_one_soft_row_solved_by_its_dual_equals_daqp():
    # Two balls and one soft barrier-like row: the dual (a root of h(lambda) on the box solver)
    # against the same QP handed to DAQP (the M-row path), on random rows, bounds and weights.
    dual, reference = Allocator(PLATFORM, 2), Allocator(PLATFORM, 2)
    reference._screened = False  # the DAQP paths only
    rng = np.random.default_rng(12)
    positions, forces = random_cases(rng, 400, 2, force=0.2)
    active = 0
    for k, (p, F) in enumerate(zip(positions, forces)):
        row = rng.normal(size=(1, 4))
        lower = rng.normal(0.0, 0.1, 1)
        constraints = LinearForceConstraints(matrix=row, lower=lower, soft=True,
                                             slack_weight=1e3 if k % 2 else 0.05)
        a, b = dual.solve(p, F, constraints=constraints), reference.solve(p, F, constraints=constraints)
        assert a.status == b.status
        ours, theirs = _constrained_objective(a, constraints), _constrained_objective(b, constraints)
        # DAQP meets the row to ~1e-10 N, which with a weight of 1e3 is worth ~1e-8 of objective
        assert ours == pytest.approx(theirs, rel=1e-7, abs=1e-12)
        unit = row[0] / np.linalg.norm(row[0])
        shortfall = lower[0] / np.linalg.norm(row[0]) - unit @ a.force.ravel() - a.constraint_slack[0]
        assert shortfall <= 1e-12
        assert a.constraint_slack[0] == pytest.approx(b.constraint_slack[0], abs=1e-8)
        active += a.constraint_slack[0] > 0 or abs(shortfall) < 1e-9
    assert active > 100  # the row binds in a good share of the cases


def test_one_soft_row_does_not_depend_on_its_warm_start():
    warm, cold = Allocator(PLATFORM, 2), Allocator(PLATFORM, 2)
    rng = np.random.default_rng(13)
    p = np.array([[0.01, 0.0], [-0.012, 0.004]])
    for _ in range(200):  # a slowly moving problem, as in a loop, with the row binding
        p = p + rng.normal(0.0, 3e-4, p.shape)
        F = np.array([[-0.05, 0.01], [0.05, -0.01]]) + rng.normal(0.0, 0.005, (2, 2))
        constraints = LinearForceConstraints(matrix=np.array([[1.0, 0.0, -1.0, 0.0]]), lower=np.array([0.02]),
                                             soft=True, slack_weight=1e3)
        cold.reset()
        a, c = warm.solve(p, F, constraints=constraints), cold.solve(p, F, constraints=constraints)
        np.testing.assert_allclose(a.w, c.w, rtol=0, atol=1e-9 * warm.w_max)
        assert a.constraint_slack[0] == pytest.approx(c.constraint_slack[0], abs=1e-10)


def test_soft_row_with_a_huge_slack_weight_goes_to_daqp_and_meets_the_row():
    # The dual's root sits at lambda ~ slack_weight / F_ref, where its slack loses its digits.
    p = np.array([[0.03357385, 0.04407266], [0.01491553, 0.04643899]])
    F = np.array([[0.12344607, -0.01670418], [0.12873002, 0.38593434]])
    row, lower = np.array([[0.9225243, 2.33244995, 0.17744231, -0.32971772]]), np.array([0.40011132])
    for weight in (1e3, 1e12, 1e15):
        result = Allocator(PLATFORM, 2).solve(p, F, constraints=LinearForceConstraints(row, lower, True, weight))
        unit = row[0] / np.linalg.norm(row[0])
        shortfall = lower[0] / np.linalg.norm(row[0]) - unit @ result.force.ravel() - result.constraint_slack[0]
        assert result.status == "relaxed" and shortfall <= 1e-9


@pytest.mark.parametrize("weight", [math.inf, math.nan, -1.0])
def test_slack_weight_must_be_finite_and_non_negative(weight):
    with pytest.raises(ValueError, match="slack_weight"):
        LinearForceConstraints(np.array([[1.0, 0.0, -1.0, 0.0]]), np.array([0.02]), True, weight)


def test_a_regularization_below_round_off_falls_back_instead_of_failing():
    # g far below A_F A_F''s precision: the active set's Cholesky loses its pivot, DAQP takes over.
    tiny = Allocator(PLATFORM, 2, regularization=1e-18)
    rng = np.random.default_rng(14)
    positions, forces = random_cases(rng, 60, 2)
    for p, F in zip(positions, forces):
        result = tiny.solve(p, F)
        assert np.all(np.isfinite(result.u)) and result.status in ("optimal", "saturated")


def test_result_does_not_depend_on_the_previous_calls(one):
    # The active-set solver starts warm from the previous optimum's sets, but the optimum is unique
    # (gamma > 0) and x is computed from its final sets alone: the path does not show in the result.
    a = ([0.011, -0.004], [0.03, 0.05])
    first = one.solve(*a)
    one.solve([0.05, 0.02], [-0.2, 0.1])
    one.solve([-0.03, 0.0], [0.0, -0.3])
    again = one.solve(*a)
    np.testing.assert_array_equal(first.u, again.u)
    assert first.status == again.status


def test_small_requests_over_the_array_are_met_closely(one):
    # The activation penalty biases the force by ~lambda / (2 |g . e| w_max): about 0.1 mN.
    rng = np.random.default_rng(7)
    positions, forces = random_cases(rng, 300, 1, radius=0.03, force=0.03)
    errors = []
    for p, F in zip(positions, forces):
        result = one.solve(p, F)
        assert result.ok
        if result.status == "optimal":
            errors.append(np.linalg.norm(result.residual))
    assert len(errors) > 0.95 * len(positions)
    assert np.median(errors) < 2e-4
    assert np.percentile(errors, 90) < 5e-4


# ------------------------------------------------------------------------ exclusion and several balls


def test_coils_near_a_ball_are_excluded(one):
    # Ball right next to coil 5; the request pulls towards it, yet it stays off.
    coil = one.coil_positions[5]
    p = coil + [0.004, 0.003]
    result = one.solve(p, -np.array([0.004, 0.003]) * 10)
    distance = np.linalg.norm(one.coil_positions - p, axis=1)
    excluded = distance < PLATFORM.coils.radius
    assert excluded[5]
    np.testing.assert_array_equal(result.excluded, excluded)
    assert np.all(result.w[excluded] == 0.0)
    assert result.ok


def test_exclusion_radius_defaults_follow_the_thesis():
    r_c = PLATFORM.coils.radius
    assert Allocator(PLATFORM, 1).exclusion_radius == pytest.approx(r_c)
    assert Allocator(PLATFORM, 2).exclusion_radius == pytest.approx(r_c / 5)
    assert Allocator(PLATFORM, 1, exclusion_radius=0.0).exclusion_radius == 0.0


def test_several_balls_are_solved_jointly(two):
    # Coils act on every ball: the joint optimum accounts for the pull of ball 0's coils on ball 1,
    # which allocating each ball on its own (and adding the weights) does not.
    single = Allocator(PLATFORM, 1, exclusion_radius=two.exclusion_radius)
    rng = np.random.default_rng(8)
    model = two.model
    better = 0
    for _ in range(100):
        p = rng.uniform(-0.04, 0.04, (2, 2))
        F = rng.uniform(-0.08, 0.08, (2, 2))
        joint = two.solve(p, F)
        w_separate = np.clip(single.solve(p[0], F[0]).w + single.solve(p[1], F[1]).w, 0, two.w_max)
        separate = np.sum((model.force(p, w_separate) - F) ** 2)
        np.testing.assert_allclose(joint.force, model.force(p, joint.w), rtol=1e-9, atol=1e-12)
        assert np.sum(joint.residual**2) <= separate + 1e-9
        better += np.sum(joint.residual**2) < 0.5 * separate
    assert better > 30


def test_force_weights_trade_the_balls_errors(two):
    p = np.array([[0.0, 0.0], [0.02, 0.0]])
    F = np.array([[1.0, 0.0], [-1.0, 0.0]])  # both beyond reach: the weights decide who gets more
    heavy0 = Allocator(PLATFORM, 2, force_weights=[10.0, 1.0]).solve(p, F)
    heavy1 = Allocator(PLATFORM, 2, force_weights=[1.0, 10.0]).solve(p, F)
    assert np.linalg.norm(heavy0.residual[0]) < np.linalg.norm(heavy1.residual[0])
    assert np.linalg.norm(heavy1.residual[1]) < np.linalg.norm(heavy0.residual[1])


# ------------------------------------------------------------------------ saturation and bad input


def test_saturated_request_is_deterministic_and_flagged(one):
    p = [0.01, 0.005]
    reachable = one.solve(p, [0.02, 0.0])
    huge = one.solve(p, [5.0, 0.0])
    assert reachable.status == "optimal"
    assert huge.status == "saturated"
    # The closest reachable force: no excitation in the box gets nearer (checked by the optimum test),
    # and it points the right way with more force than the small request.
    assert huge.force[0, 0] > reachable.force[0, 0]
    again = one.solve(p, [5.0, 0.0])
    np.testing.assert_array_equal(huge.u, again.u)
    # Requests beyond force_limit keep only their direction.
    a = one.solve(p, [1e6, 0.0])
    b = one.solve(p, [1e300, 0.0])
    np.testing.assert_allclose(a.u, b.u, atol=1e-12)
    assert np.all(np.isfinite(b.u))


@pytest.mark.parametrize(
    "positions, forces, heights",
    [
        ([[np.nan, 0.0]], [[0.0, 0.0]], None),
        ([[0.0, 0.0]], [[np.inf, 0.0]], None),
        ([[0.0, -np.inf]], [[0.0, 0.1]], None),
        ([[0.0, 0.0]], [[0.0, 0.1]], [np.nan]),
        ([[0.0, 0.0]], [[0.0, 0.1]], [0.0]),
        ([[0.0, 0.0]], [[0.0, 0.1]], [-0.01]),
    ],
)
def test_non_finite_input_turns_all_coils_off(one, positions, forces, heights):
    result = one.solve(positions, forces, heights=heights)
    assert result.status == "invalid-input"
    assert not result.ok
    assert np.all(result.u == 0) and np.all(result.current == 0) and np.all(result.w == 0)
    np.testing.assert_array_equal(result.force, 0.0)


def test_off_surface_input_turns_all_coils_off(one):
    rho_max = one.rho_max[0]
    inside = one.solve([rho_max * 0.99, 0.0], [-0.01, 0.0])
    outside = one.solve([rho_max * 1.01, 0.0], [-0.01, 0.0])
    assert inside.ok
    assert outside.status == "off-surface"
    assert np.all(outside.u == 0)
    far = Allocator(PLATFORM, 1, reach=0.02).solve([0.06, 0.06], [0.0, 0.0])
    assert far.status == "off-surface"
    assert allocate(PLATFORM, [[1e200, 1e200]], [[0.0, 0.0]]).status == "off-surface"


def test_wrong_shapes_are_programming_errors(one):
    with pytest.raises(ValueError):
        one.solve(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        one.solve(np.zeros((1, 2)), np.zeros((1, 3)))


def test_allocate_function_returns_the_documented_shapes():
    result = allocate(PLATFORM, np.array([[0.01, 0.0]]), np.array([[0.03, 0.0]]))
    K = PLATFORM.coil_positions.shape[0]
    assert result.u.shape == result.w.shape == result.current.shape == (K,)
    assert result.force.shape == (1, 2)
    assert result.status in STATUSES
    two_balls = allocate(PLATFORM, np.array([[0.01, 0.0], [-0.02, 0.01]]), np.zeros((2, 2)))
    assert two_balls.force.shape == (2, 2)
    assert two_balls.status == "optimal"
    np.testing.assert_array_equal(two_balls.u, 0.0)  # nothing asked, nothing spent
    flat = config.load("flat")
    assert allocate(flat, [[0.0, 0.01]], [[0.0, 0.02]]).ok


# ------------------------------------------------------------------------ force constraints


def feasible_constraints(rng, allocator, p, count):
    """Constraints that some excitation meets: rows n, lower = n . F(w0) - margin for a random w0."""
    w0 = rng.uniform(0, allocator.w_max, allocator.coil_count) * (rng.uniform(size=allocator.coil_count) < 0.3)
    distance = np.linalg.norm(allocator.coil_positions[None] - p[:, None], axis=-1)
    w0[(distance < allocator.exclusion_radius).any(axis=0)] = 0.0
    F0 = (allocator.force_matrix(p) @ w0).reshape(-1)
    matrix = rng.normal(size=(count, 2 * allocator.ball_count))
    lower = matrix @ F0 - rng.uniform(0, 0.01, count)
    return matrix, lower


def test_hard_constraints_hold_when_feasible_and_soft_ones_need_no_slack(two):
    rng = np.random.default_rng(9)
    active = 0
    for _ in range(150):
        p = rng.uniform(-0.04, 0.04, (2, 2))
        F = rng.uniform(-0.1, 0.1, (2, 2))
        matrix, lower = feasible_constraints(rng, two, p, int(rng.integers(1, 4)))
        hard = two.solve(p, F, constraints=LinearForceConstraints(matrix, lower, soft=False))
        soft = two.solve(p, F, constraints=LinearForceConstraints(matrix, lower, soft=True))
        free = two.solve(p, F)
        assert hard.ok and soft.ok
        assert np.all(matrix @ hard.force.reshape(-1) >= lower - 1e-6 * np.linalg.norm(matrix, axis=1))
        assert np.all(soft.constraint_slack <= 1e-6)
        assert soft.status != "relaxed"
        np.testing.assert_allclose(soft.w, hard.w, atol=1e-6 * two.w_max)
        # Constraints cannot make the unconstrained objective better.
        assert hard.objective >= free.objective * (1 - 1e-7) - 1e-15
        active += not np.all(matrix @ free.force.reshape(-1) >= lower)
    assert active > 20  # many of the cases really constrained the answer


def test_constrained_fast_path_equals_the_fallback_path(two):
    fallback = Allocator(PLATFORM, 2, use_c_interface=False)
    rng = np.random.default_rng(12)
    for _ in range(120):
        p = rng.uniform(-0.04, 0.04, (2, 2))
        F = rng.uniform(-0.1, 0.1, (2, 2))
        count = int(rng.integers(1, 4))
        matrix = rng.normal(size=(count, 4))
        lower = rng.uniform(-0.05, 0.3, count)  # some of them impossible
        for soft in (True, False):
            c = LinearForceConstraints(matrix, lower, soft=soft)
            a, b = two.solve(p, F, constraints=c), fallback.solve(p, F, constraints=c)
            assert a.status == b.status
            np.testing.assert_allclose(a.w, b.w, atol=1e-6 * two.w_max)
            if a.ok:
                np.testing.assert_allclose(a.constraint_slack, b.constraint_slack, atol=1e-6)


def test_soft_constraints_relax_only_when_they_must(two):
    p = np.array([[0.02, 0.0], [-0.02, 0.01]])
    F = np.array([[0.05, 0.0], [0.0, 0.05]])
    reachable = LinearForceConstraints(np.array([[-1.0, 0, 0, 0]]), np.array([-0.03]))  # F0x <= 30 mN
    result = two.solve(p, F, constraints=reachable)
    assert result.constraint_slack[0] == pytest.approx(0.0, abs=1e-9)
    assert result.force[0, 0] <= 0.03 + 1e-7
    impossible = LinearForceConstraints(np.array([[1.0, 0, 0, 0]]), np.array([5.0]))  # F0x >= 5 N
    relaxed = two.solve(p, F, constraints=impossible)
    assert relaxed.status == "relaxed"
    assert relaxed.constraint_slack[0] == pytest.approx(5.0 - relaxed.force[0, 0], rel=1e-6)
    hard = two.solve(p, F, constraints=LinearForceConstraints(impossible.matrix, impossible.lower, soft=False))
    assert hard.status == "infeasible"
    assert np.all(hard.u == 0)


def test_separating_constraint_pushes_balls_apart(two):
    # The multi-ball barrier's use: along the line between the balls, require a separating force.
    p = np.array([[-0.01, 0.0], [0.01, 0.0]])
    F = np.array([[0.05, 0.0], [-0.05, 0.0]])  # the controller drives them together
    e = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    matrix = np.concatenate([-e, e])[None, :]  # (F1 - F0) . e >= 0
    result = two.solve(p, F, constraints=LinearForceConstraints(matrix, np.array([0.0])))
    assert result.ok
    assert (matrix @ result.force.reshape(-1))[0] >= -1e-6


# ------------------------------------------------------------------------ any input


_cached = {}


def _allocator(balls):
    if balls not in _cached:
        _cached[balls] = Allocator(PLATFORM, balls)
    return _cached[balls]


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)
moderate = st.floats(min_value=-0.12, max_value=0.12)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    balls=st.integers(1, 2),
    values=st.lists(st.one_of(finite_or_not, moderate), min_size=10, max_size=10),
    forces=st.lists(st.one_of(finite_or_not, st.floats(-2, 2)), min_size=4, max_size=4),
    with_heights=st.booleans(),
    with_constraint=st.sampled_from([None, "soft", "hard"]),
)
def test_any_input_keeps_excitations_in_bounds_and_never_raises(balls, values, forces, with_heights, with_constraint):
    allocator = _allocator(balls)
    positions = np.array(values[: 2 * balls]).reshape(balls, 2)
    wanted = np.array(forces[: 2 * balls]).reshape(balls, 2)
    heights = np.array(values[4 : 4 + balls]) if with_heights else None
    constraints = None
    if with_constraint is not None:
        matrix = np.array(values[6 : 6 + 2 * balls] + [1.0] * (2 * balls))[: 2 * balls][None, :]
        constraints = LinearForceConstraints(matrix, np.array([forces[-1]]), soft=with_constraint == "soft")
    result = allocator.solve(positions, wanted, constraints=constraints, heights=heights)
    assert result.status in STATUSES
    for array, top in ((result.u, 1.0), (result.current, PLATFORM.coils.i_max), (result.w, allocator.w_max)):
        assert array.shape == (allocator.coil_count,)
        assert np.all(np.isfinite(array))
        assert np.all(array >= 0.0) and np.all(array <= top)
    assert np.all(np.isfinite(result.force))
    if not result.ok:
        assert np.all(result.u == 0.0)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-0.2, 0.2), y=st.floats(-0.2, 0.2),
    fx=st.floats(-1e6, 1e6), fy=st.floats(-1e6, 1e6),
)
def test_any_position_and_force_on_one_ball(x, y, fx, fy):
    result = _allocator(1).solve([x, y], [fx, fy])
    assert np.all((result.u >= 0) & (result.u <= 1))
    if math.hypot(x, y) > _allocator(1).rho_max[0]:
        assert result.status == "off-surface"
    else:
        assert result.ok


def test_reused_results_equal_fresh_ones_and_keep_their_arrays():
    fresh, reused = Allocator(PLATFORM, 1), Allocator(PLATFORM, 1, reuse_results=True)
    rng = np.random.default_rng(11)
    first = reused.solve(np.array([[0.0, 0.0]]), np.array([[0.0, 0.0]]))
    fresh.solve(np.array([[0.0, 0.0]]), np.array([[0.0, 0.0]]))  # same history, so the same iteration counts
    arrays = (first.u, first.w, first.current, first.force, first.residual, first.excluded)
    for k in range(40):
        p = rng.uniform(-0.05, 0.05, (1, 2))
        F = rng.normal(0.0, 0.1, (1, 2))
        if k % 10 == 9:
            p[0, 0] = np.nan  # the all-off path writes into the same buffers too
        expected, got = fresh.solve(p, F), reused.solve(p, F)
        assert got is first
        assert all(a is b for a, b in zip(arrays, (got.u, got.w, got.current, got.force, got.residual, got.excluded)))
        assert got.status == expected.status
        for name in ("u", "w", "current", "force", "excluded"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name))
        np.testing.assert_array_equal(got.residual, expected.residual)  # NaN where the input was invalid
        assert got.iterations == expected.iterations
    # Fresh results stay independent of later calls.
    kept = fresh.solve(np.array([[0.01, 0.0]]), np.array([[0.05, 0.0]]))
    u = kept.u.copy()
    fresh.solve(np.array([[-0.02, 0.01]]), np.array([[0.0, 0.08]]))
    np.testing.assert_array_equal(kept.u, u)
