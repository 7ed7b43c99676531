"""The no-slip cap: keep the requested force inside what friction lets a rolling ball take (physics.md §6, §6a).

A ball rolls while the friction its rolling needs, |N_t|, stays below mu_s times the normal load.
Through its centre act the coils C (the 3-D coil law at the ball's true height, physics.md §3,
which has a downward pull the allocation's own planar model does not contain) and its weight W.
With the rolling inertance, a ball at rest on the centre surface of normal n needs

    N_t = -(k / (1 + k)) F_t,     N = -F . n,     F = C + W,  F_t = F - (F . n) n

which is the plant's own friction demand (:func:`magman.dynamics.exact.rolling_rhs`) at zero
velocity and spin: the velocity terms are left out (on the flat they vanish; on the bowl the
centripetal load only adds to N, so leaving it out is on the safe side; the spin's gyroscopic term
is small at the speeds the coils reach). The surface and the coil law are the plant's kernels
(:func:`~magman.dynamics.exact.surface_point` on the packed profiles of
:func:`~magman.dynamics.system.pack_profiles`, :func:`~magman.dynamics.exact.coil_force`), so the
cap and the plant cannot disagree about the geometry.

The cap asks that (k / (1 + k)) |F_t| <= margin mu N for the allocated weights, with ``margin`` a
fraction below 1 for model error and mu = min(mu_s, mu_k), the kinetic coefficient (mu_k <= mu_s),
not the rolling limit mu_s. Two things make mu_s the wrong target:

* the cap's demand is a prediction: the weights hold over a control period while the ball moves
  (near a coil the force changes by ~10 % per millimetre), the estimate lags, the velocity terms are
  left out, so the plant's demand overshoots the predicted one by more than 10 % at times;
* friction has a hysteresis: a rolling ball starts to slide above mu_s N, a sliding one grips again
  only once the slip has died out, which needs the friction rolling asks for below mu_k N (the slip
  velocity decays at a rate proportional to mu_k N - |N_t|). A cap between mu_k N and mu_s N holds
  a ball that slid all the same in the band where it cannot grip again.

Measured on the loop with mu_s = 0.03, mu_k = 0.8 mu_s, margin 0.9 (a 35 mm figure eight in 2 s,
8 s; docs/physics.md §6a has the table): uncapped the ball slides 3.5 s; a cap at margin x mu_s
leaves one slide of 0.48 s (with mu_k = mu_s, no hysteresis: 0.11 s, so both effects count), and
with the realistic plant's drag, rolling resistance, bumps and tilt 4.8 s, longer than without a
cap; at margin x mu_k none, with or without those effects, and none starts on the flat in the apex
launches either.

The pull depends on the weights and the weights on the request, so it is a fixed point: the
allocator solves, :meth:`NoSlipCap.cap` checks the answer, and for each ball that would slip it
takes the largest factor s in [0, 1] with (k / (1 + k)) |s C_t + W_t| <= margin mu (s N_C + N_W)
(the coil force taken proportional to s, as it is for a fixed set of coils), sets that ball's
request to s times its allocated force and the allocator solves again, a few rounds at most
(:data:`CAP_ITERATIONS`); the result's status is then "slip-capped". Where no s makes the ball
roll (beyond the rim angle atan((1 + k) mu / k) gravity alone asks too much), s is the one of 0
and 1 that asks less of friction.

Everything runs in one compiled kernel on arrays made once (the constants in one arena): no
allocation per solve.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.dynamics import exact as ex

CAP_ITERATIONS = 3
SEARCH_STEPS = 48  # golden-section / bisection steps on s in [0, 1]: 1e-10 (golden) and 4e-15 (bisection)
BINDING = 1e-9  # relative excess of the demand over the limit that counts as binding

# entries of the per-ball rows the kernel reads (the plant's packed ball rows)
_MASS, _K, _SCALE, _PROFILE = ex.BALL_MASS, ex.BALL_K, ex.BALL_COIL_SCALE, ex.BALL_PROFILE
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@ex.inline_jit
def _excess(s, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit):
    """|s C_t + W_t| - limit (s N_C + N_W), ``limit`` = margin mu (1 + k) / k: > 0 where the ball would slip."""
    tx = s * ctx + wtx
    ty = s * cty + wty
    tz = s * ctz + wtz
    return math.sqrt(tx * tx + ty * ty + tz * tz) - limit * (s * coil_load + weight_load)


@ex.inline_jit
def _largest_rolling_factor(ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit):
    """The largest s in [0, 1] with :func:`_excess` <= 0 (convex in s, > 0 at 1); where none, the one of 0, 1
    asking less."""
    zero = _excess(0.0, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
    inside = 0.0
    if zero > 0.0:
        # gravity alone asks too much: look for a rolling s by golden section towards the convex minimum
        lo = 0.0
        hi = 1.0
        a = hi - _GOLDEN
        b = lo + _GOLDEN
        fa = _excess(a, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
        fb = _excess(b, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
        for _ in range(SEARCH_STEPS):
            if fa <= 0.0 or fb <= 0.0:
                break
            if fa < fb:
                hi = b
                b = a
                fb = fa
                a = hi - _GOLDEN * (hi - lo)
                fa = _excess(a, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
            else:
                lo = a
                a = b
                fa = fb
                b = lo + _GOLDEN * (hi - lo)
                fb = _excess(b, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
        if fb <= 0.0:
            inside = b
        elif fa <= 0.0:
            inside = a
        else:
            one = _excess(1.0, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit)
            return 0.0 if zero < one else 1.0
    # the excess crosses zero once between a rolling s and 1 (where the ball would slip): bisection
    lo = inside
    hi = 1.0
    for _ in range(SEARCH_STEPS):
        mid = 0.5 * (lo + hi)
        if _excess(mid, ctx, cty, ctz, wtx, wty, wtz, coil_load, weight_load, limit) <= 0.0:
            lo = mid
        else:
            hi = mid
    return lo


# the constant arena of a cap: a header of counts, then the limits and the plant's packed arrays
_HEADER = 4  # ball count B, profile count P, table nodes T, coil count K
_LIMITS = 3  # margin mu, g, d
_PROFILE_WIDTH = 6  # columns of the packed profile parameters (exact.PROF_*)


def pack_arena(balls, kind, par, table, coils, limits) -> np.ndarray:
    """One float array with everything constant :func:`cap_requests` reads (one argument to dispatch,
    not seven: numba's dispatch cost grows with the argument count)."""
    header = [balls.shape[0], par.shape[0], table.shape[1], coils.shape[0]]
    parts = [header, limits, balls.ravel(), kind.astype(np.float64), par.ravel(), coils.ravel(), table.ravel()]
    return np.concatenate([np.asarray(part, dtype=np.float64).ravel() for part in parts])


@nb.njit(cache=True, error_model="numpy")
def cap_requests(positions, heights, weights, applied, forces, requested, arena):
    """The next requests into ``requested`` (B, 2): ``forces`` (B, 2, the requests just solved; may be
    ``requested`` itself) where the allocation keeps a ball rolling, a fraction of ``applied`` where it
    would make it slip. True when any ball would slip.

    ``positions`` (B, 2) m, ``heights`` (B,) ball-centre heights above the coil plane or (0,) for
    d + the centre surface's height, ``weights`` (K,) the allocation's, ``applied`` (B, 2) its force
    (the allocation's planar model), ``arena`` from :func:`pack_arena`: the limits (margin mu, g, d),
    the plant's packed ball rows, profiles and coils (views into it, no copies).
    """
    count = int(arena[0])
    profiles = int(arena[1])
    nodes = int(arena[2])
    coil_count = int(arena[3])
    at = _HEADER
    margin_mu = arena[at]
    gravity = arena[at + 1]
    coil_height = arena[at + 2]
    at += _LIMITS
    balls = arena[at : at + count * ex.BALL_SIZE].reshape((count, ex.BALL_SIZE))
    at += count * ex.BALL_SIZE
    kind = arena[at : at + profiles]
    at += profiles
    par = arena[at : at + profiles * _PROFILE_WIDTH].reshape((profiles, _PROFILE_WIDTH))
    at += profiles * _PROFILE_WIDTH
    coils = arena[at : at + coil_count * 2].reshape((coil_count, 2))
    at += coil_count * 2
    table = arena[at : at + profiles * nodes * 3].reshape((profiles, nodes, 3))
    bumps = arena[:0].reshape((0, 4))
    weight_row = weights.reshape((1, weights.shape[0]))
    capped = False
    for b in range(positions.shape[0]):
        requested[b, 0] = forces[b, 0]
        requested[b, 1] = forces[b, 1]
        x = positions[b, 0]
        y = positions[b, 1]
        p = int(balls[b, _PROFILE])
        rho = math.sqrt(x * x + y * y)
        branch = ex.branch_at(rho, x, y, 0.0, 0.0, kind, par, p)
        z, fx, fy, _, _, _ = ex.surface_point(kind, par, table, p, bumps, x, y, branch, True)
        height = heights[b] if heights.shape[0] > 0 else coil_height + z
        cx, cy, cz = ex.coil_force(coils, weight_row, 0, x, y, height, 2.0, 0.0, balls[b, _SCALE])
        inv_w = 1.0 / math.sqrt(1.0 + fx * fx + fy * fy)
        nx = -fx * inv_w
        ny = -fy * inv_w
        nz = inv_w
        weight = -balls[b, _MASS] * gravity
        coil_n = cx * nx + cy * ny + cz * nz
        weight_n = weight * nz
        k = balls[b, _K]
        limit = margin_mu * (1.0 + k) / k
        ctx, cty, ctz = cx - coil_n * nx, cy - coil_n * ny, cz - coil_n * nz
        wtx, wty, wtz = -weight_n * nx, -weight_n * ny, weight - weight_n * nz
        allowed = limit * (-coil_n - weight_n)
        demand = math.sqrt((ctx + wtx) ** 2 + (cty + wty) ** 2 + (ctz + wtz) ** 2)
        if demand <= allowed * (1.0 + BINDING):
            continue
        s = _largest_rolling_factor(ctx, cty, ctz, wtx, wty, wtz, -coil_n, -weight_n, limit)
        if s < 1.0 - BINDING:
            requested[b, 0] = s * applied[b, 0]
            requested[b, 1] = s * applied[b, 1]
            capped = True
    return capped


class NoSlipCap:
    """The rolling friction limit of each ball of one Allocator's balls (margin x min(mu_s, mu_k) of the normal load).

    ``platform``: the platform with its ``ball_count`` balls (mass, inertia factor, coil force scale),
    ``plant.static_friction`` and ``kinetic_friction``, the centre surfaces and the coils; ``margin`` the
    fraction of mu N allowed.
    """

    def __init__(self, platform, ball_count: int, margin: float):
        # imported here: magman.dynamics.system imports the coil model of this package
        from magman.dynamics.system import PackedSystem

        system = PackedSystem.build(platform, ball_count, plant="ideal")
        # the regrip limit mu_k (<= mu_s), not the rolling limit mu_s: module docstring
        self.coefficient = float(min(platform.plant.static_friction, platform.plant.kinetic_friction))
        self.margin = float(margin)
        limits = [self.margin * self.coefficient, -float(system.effects.gravity[2]), system.coil_model.height]
        profiles = system.profiles
        self._arena = pack_arena(system.ball, profiles.kind, profiles.par, profiles.table, system.coils, limits)
        self._no_heights = np.zeros(0)

    def cap(self, positions, heights, weights, applied, forces, requested) -> bool:
        """The next requests into ``requested`` (B, 2): the requests ``forces`` (B, 2) just solved, but for
        the balls the allocation (``weights`` (K,), ``applied`` (B, 2)) would make slip the largest rolling
        fraction of their applied force. True when any ball would slip.

        ``heights`` (B,) above the coil plane at which the plant feels the coils (None: d + the centre
        surface's height at each ball).
        """
        z = self._no_heights if heights is None else np.ascontiguousarray(heights, dtype=np.float64)
        return cap_requests(positions, z, weights, applied, forces, requested, self._arena)
