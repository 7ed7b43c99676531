"""Force allocation: the coil weights that produce the desired forces on the balls (physics.md §4).

The thesis's "feedback linearization" (its §5.1): with the coil model F = G(p) w, linear in the
coil weights w_k = f(i_k)^2 (:mod:`magman.actuation.coils`), choose w for desired forces F_des on
B balls by the box-constrained quadratic program

    minimize    |G(p) w - F_des|^2_Q + lambda sum_k w_k / w_max + gamma sum_k (w_k / w_max)^2
                (+ slack_weight sum_m s_m + sum_m s_m^2  (N^2)  with soft constraints)
    subject to  0 <= w_k <= w_max,   w_k = 0 for coils closer than the exclusion radius to any ball,
                C G(p) w + s >= l,   s >= 0            (optional linear force constraints)

G(p) is (2B, K): every coil acts on every ball, so several balls couple through the shared
coils. Q is diagonal, ``force_weights[b]`` on both axes of ball b (default 1).

The terms' units and defaults and the scaling the solvers work in: :mod:`magman.actuation.problem`.

Saturated and invalid requests
------------------------------
A request beyond what the coils can give needs no special case: the QP returns the reachable
force closest to F_des in the Q-norm (with the clamps above), deterministically. The status is
``"saturated"`` when for some ball |F - F_des| > ``saturation_tolerance`` + ``saturation_fraction``
|F_des| (defaults 1 mN and 2 %). Desired forces longer than ``force_limit`` (default 100 F_ref) are
shortened to it first, keeping their direction, so huge or overflowing requests stay well scaled.
Positions, forces or heights that are NaN or infinite give all coils off and status
``"invalid-input"``; a ball beyond the rim of its centre surface (rho > rho_max) or farther than
``reach`` (default 3 coil pitches, where a full coil gives < 0.1 % of its peak force) from every
coil gives all coils off and status ``"off-surface"``. Nothing in here raises for bad numbers; only
arrays of the wrong shape raise ``ValueError`` (a programming error, not data).

Statuses: ``"optimal"``, ``"saturated"``, ``"relaxed"`` (a soft constraint had to be violated,
``constraint_slack`` > 0), ``"slip-capped"`` (the no-slip cap scaled a request down, ``no_slip``),
``"infeasible"`` (hard constraints that no excitation satisfies: coils
off), ``"solver-failed"`` (DAQP did not converge: coils off), ``"invalid-input"``, ``"off-surface"``.

Solver paths
------------
Every path solves the same QP to its unique optimum; which one runs is a matter of speed:

* no constraints: the active-set solver (:mod:`magman.actuation.box_qp`), warm-started from the
  previous solve's sets; if it does not finish, DAQP on a screened set of coils
  (:func:`magman.actuation.daqp_paths.solve_screened`);
* one soft row (the multi-ball barrier): its one-dimensional dual on the same solver
  (:mod:`magman.actuation.soft_row`), DAQP on the primal when the dual declines;
* M rows, hard rows, more than :data:`MAX_SCREENED_COILS` coils, or a DAQP whose C functions are not
  usable: DAQP on the full QP (:mod:`magman.actuation.daqp_paths`).

The problem, its public types and the kernels that build and finish it are in
:mod:`magman.actuation.problem`. An Allocator keeps everything a solve touches in two arenas (one
float, one int64), so that the compiled hot path takes six arguments (numba pays a dispatch cost per
argument of every call): :mod:`magman.actuation.hot_path`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from magman.geometry.profiles import centre_profile

from . import problem as P
from .box_qp import COLD, ITERATIONS_PER_VARIABLE
from .coils import CoilModel
from .daqp_direct import DirectQP, DirectQPFamily, c_interface_available
from .daqp_paths import solve_full_qp
from .hot_path import PROBLEM_ROWS, arena_layout, index_layout, solve_constrained_rows, solve_unconstrained
from .no_slip import CAP_ITERATIONS, NoSlipCap
from .problem import (
    CODE_OK,
    CODE_STATUS,
    DEFAULT_ACTIVATION_PENALTY,
    DEFAULT_FORCE_LIMIT_FACTOR,
    DEFAULT_REACH_PITCHES,
    DEFAULT_REGULARIZATION,
    DEFAULT_SATURATION_FRACTION,
    DEFAULT_SATURATION_TOLERANCE,
    DEFAULT_SLACK_WEIGHT,
    RELAXED_SLACK,
    STATUSES,
    USABLE_STATUSES,
    AllocationResult,
    Array,
    LinearForceConstraints,
    ReferenceProblem,
    build,
    peak_coil_force,
)

__all__ = [  # the public names of this module (the problem's types and defaults live in .problem)
    "DEFAULT_ACTIVATION_PENALTY", "DEFAULT_FORCE_LIMIT_FACTOR", "DEFAULT_REACH_PITCHES", "DEFAULT_REGULARIZATION",
    "DEFAULT_SATURATION_FRACTION", "DEFAULT_SATURATION_TOLERANCE", "DEFAULT_SLACK_WEIGHT", "MAX_SCREENED_COILS",
    "RELAXED_SLACK", "STATUSES", "USABLE_STATUSES", "AllocationResult", "Allocator", "LinearForceConstraints",
    "ReferenceProblem", "allocate", "peak_coil_force",
]

MAX_SCREENED_COILS = 64
"""Arrays with more coils solve the full QP (one DAQP workspace) instead of the screened one: the
screened QP keeps a DAQP workspace per size 1..K (sum of n^2 floats)."""

# --------------------------------------------------------------------------- the allocator


class Allocator:
    """Force allocation for a fixed platform and ball count, built once, solved every step.

    An Allocator owns preallocated buffers and live DAQP workspaces: use one per thread. Results
    are fresh arrays, never views of those buffers, unless ``reuse_results`` is set.

    Parameters
    ----------
    platform : magman.config.Platform
    ball_count : int
        B; the balls are ``platform.with_ball_count(B).balls``.
    exclusion_radius : float, optional
        Coils closer than this (m) to any ball stay off. Default: the coil radius r_c for one ball,
        r_c / 5 for several (thesis §5.6-5.7).
    activation_penalty : float, optional
        lambda (N^2 per fully excited coil); default :data:`DEFAULT_ACTIVATION_PENALTY`.
    regularization : float, optional
        gamma (N^2 per fully excited coil squared); must be > 0. Default 1e-6.
    force_weights : (B,) array, optional
        Q = diag(q_b, q_b): relative weight of each ball's force error (default 1).
    reach : float, optional
        A ball farther than this (m) from every coil is "off-surface". Default 3 pitches.
    saturation_tolerance, saturation_fraction : float
        The "saturated" test |F - F_des| > tolerance + fraction |F_des| (N, -).
    force_limit : float, optional
        Desired forces are shortened to at most this (N). Default 100 x the peak coil force.
    use_c_interface : bool
        Call DAQP's C functions directly when their layout is known (default); False: ``daqp.solve``.
    reuse_results : bool
        Every :meth:`solve` returns the same :class:`AllocationResult` object, its arrays
        overwritten in place: no allocation per call (a real-time tick), for callers that are done
        with a result before the next solve (copy what you keep). Default False: fresh arrays.
    no_slip : bool
        Cap the requests so that every ball keeps rolling (:mod:`magman.actuation.no_slip`, with
        ``platform.allocation.no_slip_margin``); status "slip-capped" where the cap binds. The
        control stack sets it from ``platform.allocation.no_slip_cap``. Default False.
    """

    def __init__(
        self,
        platform,
        ball_count: int = 1,
        exclusion_radius: float | None = None,
        activation_penalty: float | None = None,
        *,
        regularization: float | None = None,
        force_weights: ArrayLike | None = None,
        reach: float | None = None,
        saturation_tolerance: float = DEFAULT_SATURATION_TOLERANCE,
        saturation_fraction: float = DEFAULT_SATURATION_FRACTION,
        force_limit: float | None = None,
        use_c_interface: bool = True,
        reuse_results: bool = False,
        no_slip: bool = False,
    ):
        if int(ball_count) < 1:
            raise ValueError(f"ball_count = {ball_count}: must be >= 1")
        self.platform = platform.with_ball_count(int(ball_count))
        self.ball_count = B = int(ball_count)
        self.model = CoilModel.from_platform(self.platform)
        coil_radius = platform.coils.radius
        if exclusion_radius is None:
            exclusion_radius = coil_radius if B == 1 else coil_radius / 5.0
        self.exclusion_radius = float(exclusion_radius)
        self.activation_penalty = (
            DEFAULT_ACTIVATION_PENALTY if activation_penalty is None else float(activation_penalty)
        )
        self.regularization = DEFAULT_REGULARIZATION if regularization is None else float(regularization)
        if not self.regularization > 0:
            raise ValueError(f"regularization = {regularization}: must be > 0 (it makes the optimum unique)")
        if not self.activation_penalty >= 0:
            raise ValueError(f"activation_penalty = {activation_penalty}: must be >= 0")
        weights = np.ones(B) if force_weights is None else np.asarray(force_weights, dtype=float)
        if weights.shape != (B,) or not np.all(weights > 0):
            raise ValueError(f"force_weights = {force_weights}: must be {B} positive numbers")
        self.force_weights = weights

        self.coil_positions = np.ascontiguousarray(self.model.positions, dtype=float)
        self.coil_count = K = self.coil_positions.shape[0]
        self.w_max = self.model.w_max
        self.i_max = self.model.i_max
        self.coefficients = self.model.coefficients
        self.force_scale = peak_coil_force(self.model)  # F_ref (N)
        self.scale = np.ascontiguousarray(self.model.scale, dtype=float)  # c * force_scale per ball
        self.reach = DEFAULT_REACH_PITCHES * platform.coils.pitch if reach is None else float(reach)
        self.rho_max = np.array([centre_profile(platform.surface, ball.radius).rho_max for ball in self.platform.balls])
        self.force_limit = DEFAULT_FORCE_LIMIT_FACTOR * self.force_scale if force_limit is None else float(force_limit)
        self.saturation_tolerance = float(saturation_tolerance)
        self.saturation_fraction = float(saturation_fraction)
        self._default_heights = np.full(B, self.model.height)
        self._pair_shape = (B, 2)
        self._mu = self.activation_penalty / self.force_scale**2
        self._g = self.regularization / self.force_scale**2

        # The arenas (magman.actuation.hot_path) and views of the fields Python reads or writes.
        family_floats = DirectQPFamily.float_size(K) if K <= MAX_SCREENED_COILS else 0
        layout = arena_layout(K, B, family_floats)
        self._arena, views = layout.new()
        root_q = np.sqrt(weights)
        for name, value in (
            ("w_max", self.w_max), ("i_max", self.i_max), ("coefficient_a", self.coefficients[0]),
            ("coefficient_b", self.coefficients[1]), ("force_scale", self.force_scale), ("activation", self._mu),
            ("regularization", self._g), ("exclusion_squared", self.exclusion_radius**2),
            ("reach_squared", self.reach**2), ("force_limit", self.force_limit),
            ("saturation_tolerance", self.saturation_tolerance), ("saturation_fraction", self.saturation_fraction),
            ("coil_xy", self.coil_positions), ("scale", self.scale),
            ("row_gain", root_q * self.w_max / self.force_scale),  # A = sqrt(Q) G w_max / F_ref
            ("rhs_gain", root_q / self.force_scale),  # b = sqrt(Q) F / F_ref
            ("rho_max", self.rho_max), ("heights", self._default_heights),
        ):
            getattr(views, f"problem_{name}")[...] = value
        views.box_regularization[()] = views.screened_regularization[()] = self._g
        views.box_linear_penalty[()] = views.screened_linear_penalty[()] = self._mu
        views.box_max_iterations[()] = ITERATIONS_PER_VARIABLE * K
        views.box_last_root[()] = math.nan
        self._views = views
        self._heights = views.problem_heights
        self._custom_heights = False
        self._G, self._A, self._b = views.problem_G, views.problem_A, views.problem_b
        self._upper = views.problem_upper
        self._excitation = views.problem_excitation  # rows u, w, current
        self._pairs = views.problem_pairs  # force, residual
        self._at_objective, self._at_saturated, self._at_iterations = (
            layout.offset(f"problem_{name}") for name in ("objective", "saturated", "iterations")
        )
        self._at_soft, self._at_slack_weight, self._at_dual = (
            layout.offset(f"request_{name}") for name in ("soft", "slack_weight", "dual")
        )

        self._qp = DirectQP(K, use_c=use_c_interface)
        self._qp.blower[:] = 0.0
        self._fused = self._qp.direct and c_interface_available()
        self._family = (
            DirectQPFamily(K, floats=views.screened_family) if self._fused and K <= MAX_SCREENED_COILS else None
        )
        self._screened = self._family is not None and self._family.direct
        self._family_ints = self._family.ints if self._family is not None else np.zeros(0, dtype=np.int32)
        index = index_layout(K, K + 1 if self._family is not None else 0)
        self._index, index_views = index.new()
        index_views.index_table[:] = index.table
        index_views.arena_table[:] = layout.table
        if self._family is not None:
            index_views.family[:] = self._family.directory
        self._states = index_views.states
        self._states[:, 0] = COLD  # no sets kept yet: the first solves start cold
        self._problem_table = index_views.arena_table[PROBLEM_ROWS]
        self._constrained: dict[tuple[int, bool], DirectQP] = {}
        self.reuse_results = bool(reuse_results)
        # Output buffers: the kernels write the arena's excitation and pairs and ``excluded`` (K,);
        # fresh copies per solve unless reuse_results.
        self._excluded = np.zeros(K, dtype=np.bool_)
        self._result = AllocationResult(
            self._excitation[0], self._excitation[1], self._excitation[2], self._pairs[0], "optimal",
            self._pairs[1], math.nan, 0, self._excluded, _NO_SLACK,
        )
        self.no_slip = NoSlipCap(self.platform, B, platform.allocation.no_slip_margin) if no_slip else None
        self._requested = np.zeros((B, 2))

    def reset(self) -> None:
        """Forget the previous optimum's active sets: the next solve starts cold (as a new Allocator).

        Results do not depend on the start beyond round-off (the optimum is unique); a loop that is
        reset calls this so that it repeats bit for bit.
        """
        self._states[:, 0] = COLD
        self._views.box_last_root[()] = math.nan

    @property
    def direct(self) -> bool:
        """True when DAQP is called through its C functions (else through ``daqp.solve``)."""
        return self._qp.direct

    @property
    def active_set_iterations(self) -> int:
        """Iterations after which the active-set solver hands a problem to DAQP (default 4 per coil)."""
        return int(self._views.box_max_iterations)

    @active_set_iterations.setter
    def active_set_iterations(self, value: int) -> None:
        self._views.box_max_iterations[()] = int(value)

    # ------------------------------------------------------------------ the hot path

    def solve(
        self,
        positions: ArrayLike,
        forces: ArrayLike,
        constraints: LinearForceConstraints | None = None,
        heights: ArrayLike | None = None,
    ) -> AllocationResult:
        """Excitations for desired ``forces`` (B, 2) N on balls at ``positions`` (B, 2) m.

        ``heights`` (B,) are the ball-centre heights above the coil plane (default d, the flat).
        Never raises for bad numbers: see the module docstring for the statuses. With the no-slip
        cap, a request that would make a ball slide is scaled down (status "slip-capped").
        """
        p = self._as_pairs(positions, "positions")
        F = self._as_pairs(forces, "forces")
        result = self._solve_once(p, F, constraints, heights)
        cap = self.no_slip
        if cap is None or result.status not in USABLE_STATUSES:
            return result
        requested = self._requested
        capped = False
        for _ in range(CAP_ITERATIONS):
            if not cap.cap(p, heights, result.w, result.force, F, requested):
                break
            capped = True
            F = requested
            result = self._solve_once(p, F, constraints, heights)
            if result.status not in USABLE_STATUSES:
                return result
        if capped:
            result.status = "slip-capped"
        return result

    def _solve_once(self, p, F, constraints, heights) -> AllocationResult:
        """One solve of the allocation QP (:meth:`solve` without the no-slip cap) for checked (B, 2) arrays."""
        if heights is not None or self._custom_heights:
            self._set_heights(heights)
        arena, excluded = self._arena, self._excluded
        if self._screened and constraints is None:
            code = solve_unconstrained(p, F, arena, self._index, self._family_ints, excluded)
            slack = _NO_SLACK
        elif self._fused and constraints is not None:
            matrix, lower = self._constraint_arrays(constraints)
            count, soft = matrix.shape[0], bool(constraints.soft)
            qp = self._constrained_qp(count, soft)
            arena[self._at_soft] = 1.0 if soft else 0.0
            arena[self._at_slack_weight] = float(constraints.slack_weight)
            # One soft row (two balls' barrier): its dual on the box solver, DAQP if that declines.
            arena[self._at_dual] = 1.0 if (self._screened and count == 1 and soft) else 0.0
            slack = np.zeros(count)
            code = solve_constrained_rows(p, F, arena, self._index, excluded, matrix, lower, qp.floats, qp.ints,
                                          qp.index, slack)
        else:
            code, slack = self._solve_with_daqp(p, F, constraints)
        if code != CODE_OK:
            return self._all_off(CODE_STATUS[code])
        status = "saturated" if arena[self._at_saturated] > 0 else "optimal"
        if slack.size and slack.max() > RELAXED_SLACK:
            status = "relaxed"
        if self.reuse_results:
            result = self._result
            result.status = status
            result.objective = float(arena[self._at_objective])
            result.iterations = int(arena[self._at_iterations])
            result.constraint_slack = slack
            return result
        excitation, pairs, excluded = self._excitation.copy(), self._pairs.copy(), excluded.copy()
        return AllocationResult(
            excitation[0], excitation[1], excitation[2], pairs[0], status, pairs[1], float(arena[self._at_objective]),
            int(arena[self._at_iterations]), excluded, slack,
        )

    def _solve_with_daqp(self, p, F, constraints) -> tuple[int, Array]:
        """The full QP by DAQP driven from Python (more than MAX_SCREENED_COILS coils, or DAQP's C
        functions not usable): (CODE_*, slack)."""
        code = build(p, F, self._arena, self._problem_table)
        if code != CODE_OK:
            return code, _NO_SLACK
        constraint = None
        if constraints is not None:
            matrix, lower = self._constraint_arrays(constraints)
            constraint = (matrix, lower, bool(constraints.soft), float(constraints.slack_weight))
        code, slack = solve_full_qp(self._arena, self._problem_table, self._qp, self._excluded, self._G, constraint)
        return code, _NO_SLACK if slack is None else slack

    def _set_heights(self, heights) -> None:
        """Ball-centre heights for the kernels: ``heights`` (B,), or back to the default for None."""
        if heights is None:
            self._heights[:] = self._default_heights
            self._custom_heights = False
            return
        z = np.asarray(heights, dtype=np.float64).reshape(-1)
        if z.shape != (self.ball_count,):
            raise ValueError(f"heights: expected shape ({self.ball_count},), got {np.shape(heights)}")
        self._heights[:] = z
        self._custom_heights = True

    def _constraint_arrays(self, constraints: LinearForceConstraints) -> tuple[Array, Array]:
        matrix = np.ascontiguousarray(constraints.matrix, dtype=np.float64)
        lower = np.ascontiguousarray(constraints.lower, dtype=np.float64).reshape(-1)
        rows = 2 * self.ball_count
        if matrix.ndim != 2 or matrix.shape[1] != rows or lower.shape != (matrix.shape[0],):
            raise ValueError(
                f"constraints: matrix must be (M, {rows}) and lower (M,), got {matrix.shape} and {lower.shape}"
            )
        return matrix, lower

    def _constrained_qp(self, count: int, soft: bool) -> DirectQP:
        """A live DAQP workspace per (constraint count, soft), made on first use."""
        key = (count, soft)
        qp = self._constrained.get(key)
        if qp is None:
            qp = DirectQP(self.coil_count + (count if soft else 0), count)
            self._constrained[key] = qp
        return qp

    def _all_off(self, status: str) -> AllocationResult:
        K, B = self.coil_count, self.ball_count
        if self.reuse_results:
            result = self._result
            self._excitation[:] = 0.0
            self._pairs[0] = 0.0
            self._pairs[1] = math.nan
            self._excluded[:] = False
            result.status, result.objective, result.iterations, result.constraint_slack = status, math.nan, 0, _NO_SLACK
            return result
        return AllocationResult(
            np.zeros(K), np.zeros(K), np.zeros(K), np.zeros((B, 2)), status, np.full((B, 2), np.nan),
            math.nan, 0, np.zeros(K, dtype=bool), _NO_SLACK,
        )

    def _as_pairs(self, value: ArrayLike, name: str) -> Array:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == self._pair_shape:
            return value if value.flags.c_contiguous else np.ascontiguousarray(value)
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected numbers of shape ({self.ball_count}, 2)") from None
        if array.shape != (self.ball_count, 2):
            if array.shape == (2,) and self.ball_count == 1:
                return np.ascontiguousarray(array.reshape(1, 2))
            raise ValueError(f"{name}: expected shape ({self.ball_count}, 2), got {array.shape}")
        return array if array.flags.c_contiguous else np.ascontiguousarray(array)

    # ------------------------------------------------------------------ helpers for checks

    def force_matrix(self, positions: ArrayLike, heights: ArrayLike | None = None) -> Array:
        """G(p) (2B, K) in N per unit weight, from the hot-path kernel (equals CoilModel.force_matrix)."""
        p = self._as_pairs(positions, "positions")
        z = self._default_heights if heights is None else np.ascontiguousarray(heights, dtype=float).reshape(-1)
        out = np.empty((2 * self.ball_count, self.coil_count))
        P.force_matrix(p, z, self.coil_positions, self.scale, out)
        return out

    def reference_problem(
        self, positions: ArrayLike, forces: ArrayLike, heights: ArrayLike | None = None
    ) -> ReferenceProblem | None:
        """The scaled QP that :meth:`solve` solves (no constraints); None for invalid input."""
        p = self._as_pairs(positions, "positions")
        F = self._as_pairs(forces, "forces")
        if heights is not None or self._custom_heights:
            self._set_heights(heights)
        if build(p, F, self._arena, self._problem_table) != CODE_OK:
            return None
        return ReferenceProblem(
            A=self._A.copy(), b=self._b.copy(), mu=self._mu, g=self._g, upper=self._upper.copy(),
            force_scale=self.force_scale,
        )


_NO_SLACK = np.zeros(0)
_NO_SLACK.setflags(write=False)

_ALLOCATORS: dict = {}


def allocate(
    platform,
    positions: ArrayLike,
    forces: ArrayLike,
    *,
    exclusion_radius: float | None = None,
    activation_penalty: float | None = None,
    constraints: LinearForceConstraints | None = None,
    heights: ArrayLike | None = None,
) -> AllocationResult:
    """One allocation: excitations for desired ``forces`` (B, 2) at ``positions`` (B, 2).

    Builds (and caches, per platform and settings) an :class:`Allocator`; use one directly in loops.
    """
    shape = np.shape(positions)
    ball_count = 1 if len(shape) == 1 else int(shape[0])
    key = (platform, ball_count, exclusion_radius, activation_penalty)
    try:
        allocator = _ALLOCATORS.get(key)
    except TypeError:  # an unhashable platform: no caching
        key, allocator = None, None
    if allocator is None:
        allocator = Allocator(platform, ball_count, exclusion_radius, activation_penalty)
        if key is not None:
            if len(_ALLOCATORS) > 16:
                _ALLOCATORS.clear()
            _ALLOCATORS[key] = allocator
    allocator.reset()  # a one-off call: no warm start from an earlier caller's problem
    return allocator.solve(positions, forces, constraints=constraints, heights=heights)
