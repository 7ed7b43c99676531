"""The box-QP active-set solver's public entry point against independent solvers (scipy's BVLS, DAQP)."""

import daqp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from magman import config
from magman.actuation import Allocator
from magman.actuation.box_qp import AT_LOWER, AT_UPPER, FREE, solve_box_qp


def random_problem(rng, rows, n):
    """A, b, upper, g, mu with entries of A <= ~1 (the allocation's scaling), several bounds active."""
    A = rng.normal(size=(rows, n)) / np.sqrt(rows)
    upper = rng.uniform(0.2, 1.5, n) * (rng.uniform(size=n) > 0.15)
    b = A @ rng.uniform(-0.5, 2.0, n) + rng.normal(0.0, 0.3, rows)
    g = 10.0 ** rng.uniform(-6, -2)
    mu = float(rng.choice([0.0, rng.uniform(0, 1e-2)]))
    return A, b, upper, g, mu


def objective(A, b, g, mu, x):
    r = A @ x - b
    return float(r @ r + g * (x @ x) + mu * x.sum())


def kkt_violation(A, b, upper, g, mu, x):
    """Largest violation of the KKT conditions at x (gradient units)."""
    gradient = 2.0 * A.T @ (A @ x - b) + 2.0 * g * x + mu
    held = upper > 0
    at_lower = held & (x <= 0.0)
    at_upper = held & (x >= upper)
    inside = held & ~at_lower & ~at_upper
    return float(np.concatenate([np.maximum(-gradient[at_lower], 0), np.maximum(gradient[at_upper], 0),
                                 np.abs(gradient[inside])]).max(initial=0.0))


def bvls(A, b, upper, g, mu):
    """The same minimizer by bounded least squares: the linear term folded into the ridge."""
    free = upper > 0
    k = int(free.sum())
    matrix = np.vstack([A[:, free], np.sqrt(g) * np.eye(k)])
    target = np.concatenate([b, np.full(k, -mu / (2.0 * np.sqrt(g)))])
    x = np.zeros(A.shape[1])
    if k:
        x[free] = lsq_linear(matrix, target, bounds=(0.0, upper[free]), method="bvls", tol=1e-14).x
    return x


def daqp_box(A, b, upper, g, mu):
    n = A.shape[1]
    H = 2.0 * (A.T @ A + g * np.eye(n))
    f = -2.0 * A.T @ b + mu
    x, _, flag, _ = daqp.solve(H, f, np.zeros((0, n)), upper.copy(), np.zeros(n), np.zeros(n, dtype=np.int32))
    assert flag >= 1
    return np.clip(np.asarray(x), 0.0, upper)


@pytest.mark.parametrize("rows, n", [(2, 6), (2, 16), (4, 16), (6, 40), (3, 64)])
def test_optimum_equals_bvls_and_daqp_on_random_problems(rows, n):
    # BVLS (active set on the folded least squares) agrees to round-off; DAQP meets the bounds only to
    # its primal tolerance, so its answer clipped into the box may be worse by ~1e-10, never better.
    rng = np.random.default_rng(100 * rows + n)
    worst_bvls, worst_daqp, worst_kkt, held = 0.0, -np.inf, 0.0, 0
    for _ in range(60):
        A, b, upper, g, mu = random_problem(rng, rows, n)
        solution = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu)
        assert solution.converged and solution.iterations >= 1
        x = solution.x
        assert np.all(x >= 0.0) and np.all(x <= upper)
        ours = objective(A, b, g, mu, x)
        theirs = objective(A, b, g, mu, bvls(A, b, upper, g, mu))
        worst_bvls = max(worst_bvls, abs(ours - theirs) / abs(theirs))
        daqps = objective(A, b, g, mu, daqp_box(A, b, upper, g, mu))
        worst_daqp = max(worst_daqp, (ours - daqps) / abs(daqps))
        assert abs(ours - daqps) <= 1e-9 * abs(daqps)
        worst_kkt = max(worst_kkt, kkt_violation(A, b, upper, g, mu, x))
        held += np.count_nonzero((solution.state != FREE) & (upper > 0))
    assert worst_bvls <= 1e-10
    assert worst_daqp <= 1e-12
    assert worst_kkt <= 1e-9
    assert held > 0  # bounds were active: the problems exercised the active set


def test_warm_start_changes_the_iterations_not_the_answer():
    rng = np.random.default_rng(5)
    A, b, upper, g, mu = random_problem(rng, 4, 24)
    cold = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu)
    again = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu, warm_start=cold.state)
    assert again.iterations == 1  # the optimum's own sets: one free solve, no multiplier to fix
    np.testing.assert_allclose(again.x, cold.x, rtol=0, atol=1e-14)
    # A moved problem from the old sets: the same optimum as from a cold start.
    moved = b + rng.normal(0.0, 0.05, b.shape)
    warm = solve_box_qp(A, moved, upper, regularization=g, linear_penalty=mu, warm_start=cold.state)
    fresh = solve_box_qp(A, moved, upper, regularization=g, linear_penalty=mu)
    assert warm.converged and fresh.converged
    np.testing.assert_allclose(warm.x, fresh.x, rtol=0, atol=1e-12)
    assert set(np.unique(warm.state)) <= {AT_LOWER, AT_UPPER, FREE}


def test_an_iteration_cap_reports_no_convergence_with_a_point_in_the_box():
    rng = np.random.default_rng(6)
    A, b, upper, g, mu = random_problem(rng, 4, 30)
    full = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu)
    assert full.iterations > 1
    capped = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu, max_iterations=1)
    assert not capped.converged and capped.iterations == -1
    assert np.all(capped.x >= 0.0) and np.all(capped.x <= upper)


def test_zero_upper_bounds_hold_variables_at_zero_and_trivial_shapes_work():
    rng = np.random.default_rng(7)
    A, b, upper, g, mu = random_problem(rng, 2, 10)
    upper[::2] = 0.0
    x = solve_box_qp(A, b, upper, regularization=g, linear_penalty=mu).x
    assert np.all(x[::2] == 0.0)
    assert solve_box_qp(np.zeros((2, 0)), [1.0, 2.0], [], regularization=1.0).x.shape == (0,)


def test_bad_arguments_are_refused():
    A, b, upper = np.eye(2, 3), np.ones(2), np.ones(3)
    with pytest.raises(ValueError, match="regularization"):
        solve_box_qp(A, b, upper, regularization=0.0)
    with pytest.raises(ValueError, match="shapes"):
        solve_box_qp(A, np.ones(3), upper, regularization=1e-3)
    with pytest.raises(ValueError, match=">= 0"):
        solve_box_qp(A, b, -upper, regularization=1e-3)
    with pytest.raises(ValueError, match="finite"):
        solve_box_qp(A * np.nan, b, upper, regularization=1e-3)
    with pytest.raises(ValueError, match="warm_start"):
        solve_box_qp(A, b, upper, regularization=1e-3, warm_start=[0, 7, 1])


def test_the_allocators_solver_is_this_one():
    # The Allocator's hot path runs the same kernel on its scaled QP: from a cold start both give
    # the same weights, bit for bit (after the allocator's clip and snap to the bounds).
    allocator = Allocator(config.load("filip2015"), 2)
    rng = np.random.default_rng(8)
    for _ in range(50):
        p = rng.uniform(-0.05, 0.05, (2, 2))
        F = rng.uniform(-0.2, 0.2, (2, 2))
        allocator.reset()
        result = allocator.solve(p, F)
        problem = allocator.reference_problem(p, F)
        x = solve_box_qp(problem.A, problem.b, problem.upper, regularization=problem.g, linear_penalty=problem.mu,
                         max_iterations=allocator.active_set_iterations).x
        x = np.minimum(np.maximum(x, 0.0), problem.upper)
        x = np.where(x < 1e-12, 0.0, np.where(x > problem.upper - 1e-12, problem.upper, x))
        np.testing.assert_array_equal(x * allocator.w_max, result.w)
