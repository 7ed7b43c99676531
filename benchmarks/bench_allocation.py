"""Force allocation: time per call, including building G(p), for 1 and 2 balls.

For each ball count: 3000 random cases (ball positions uniform over a disc of 60 mm radius on the
filip2015 bowl, i.e. the flat and the foot of the rim; desired forces uniform up to 0.2 N per ball,
the thesis controller's output limit, in random directions; many of them beyond what the coils
can give there, so both the "optimal" and the "saturated" regimes are timed). ``Allocator.solve``
(numba G(p) and the warm-started active-set box solver; the cases are unrelated, so its warm start
from the previous case helps little) is timed per call; the peer, in the same run and on the same
problems, is ``scipy.optimize.lsq_linear(method="bvls")`` on the exactly equivalent bounded least-squares form
(``Allocator.reference_problem(...).least_squares()``, whose G(p) comes from the same kernel), also
timed including the building of G(p). Both optima are compared by their objective values.

Also timed (no target): two balls with one soft constraint row, the multi-ball barrier's use; and
the no-slip cap (``no_slip=True``, on by default in the loops) against the same allocator without
it, both ``reuse_results=True`` and timed alternately on the same cases (either first in turn) so
that the machine's load falls on both alike: on the preset's friction (mu_s = 0.3, where the cap checks every answer and
seldom binds) and on a smooth surface (mu_s = 0.05, where it binds on many cases and solves again).

Targets: 1 ball median <= 25 us, 2 balls <= 50 us, >= 8x faster than lsq_linear, the same optimum
(relative objective difference <= 1e-6). Exit status 1 only if the optima differ.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.optimize import lsq_linear

from magman import config
from magman.actuation import Allocator, LinearForceConstraints

CASES = 3000
TARGET_MEDIAN_US = {1: 25.0, 2: 50.0}
TARGET_RATIO = 8.0
TARGET_GAP = 1e-6


def cases(rng, count, balls):
    rho = 0.06 * np.sqrt(rng.uniform(0, 1, (count, balls)))
    phi = rng.uniform(0, 2 * np.pi, (count, balls))
    positions = np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)
    magnitude = rng.uniform(0, 0.2, (count, balls))
    theta = rng.uniform(0, 2 * np.pi, (count, balls))
    forces = np.stack([magnitude * np.cos(theta), magnitude * np.sin(theta)], axis=-1)
    return positions, forces


def solve_bvls(allocator, p, F):
    problem = allocator.reference_problem(p, F)
    matrix, target, free = problem.least_squares()
    x = np.zeros(allocator.coil_count)
    x[free] = lsq_linear(matrix, target, bounds=(0.0, 1.0), method="bvls").x
    return problem, x


def run(platform, balls: int) -> bool:
    allocator = Allocator(platform, balls)
    rng = np.random.default_rng(2015 + balls)
    positions, forces = cases(rng, CASES, balls)
    clock = time.perf_counter
    for p, F in zip(positions[:200], forces[:200]):  # warm up (numba, caches)
        allocator.solve(p, F)
        solve_bvls(allocator, p, F)

    ours = np.empty(CASES)
    results = []
    for n, (p, F) in enumerate(zip(positions, forces)):
        start = clock()
        result = allocator.solve(p, F)
        ours[n] = clock() - start
        results.append(result)
    peer = np.empty(CASES)
    gaps = np.empty(CASES)
    for n, (p, F) in enumerate(zip(positions, forces)):
        start = clock()
        problem, x = solve_bvls(allocator, p, F)
        peer[n] = clock() - start
        reference = problem.objective(x)
        mine = problem.objective(results[n].w / allocator.w_max)
        gaps[n] = abs(mine - reference) / max(abs(reference), 1e-12)

    reusing = Allocator(platform, balls, reuse_results=True)  # the loop's allocator: no arrays per call
    for p, F in zip(positions[:200], forces[:200]):
        reusing.solve(p, F)
    reused = np.empty(CASES)
    for n, (p, F) in enumerate(zip(positions, forces)):
        start = clock()
        reusing.solve(p, F)
        reused[n] = clock() - start

    statuses = {}
    for r in results:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    median, p99 = np.median(ours) * 1e6, np.percentile(ours, 99) * 1e6
    peer_median, peer_p99 = np.median(peer) * 1e6, np.percentile(peer, 99) * 1e6
    ratio = peer_median / median
    daqp_path = "C API" if allocator.direct else "daqp.solve"
    print(f"{balls} ball(s), {CASES} cases, active-set hot path (DAQP {daqp_path} for constraints); "
          f"statuses {statuses}")
    print(f"  Allocator.solve        median {median:7.1f} us   p99 {p99:8.1f} us   "
          f"(target median <= {TARGET_MEDIAN_US[balls]:.0f} us)")
    reused_median, reused_p99 = np.median(reused) * 1e6, np.percentile(reused, 99) * 1e6
    print(f"  reuse_results=True     median {reused_median:7.1f} us   p99 {reused_p99:8.1f} us")
    print(f"  lsq_linear(bvls) peer  median {peer_median:7.1f} us   p99 {peer_p99:8.1f} us")
    print(f"  speed-up (median)      {ratio:7.1f} x       (target >= {TARGET_RATIO:.0f} x)")
    print(f"  max relative objective difference {gaps.max():.2e}  (target <= {TARGET_GAP:.0e}); "
          f"mean iterations {np.mean([r.iterations for r in results]):.1f}")
    met = median <= TARGET_MEDIAN_US[balls] and ratio >= TARGET_RATIO
    print(f"  speed targets {'met' if met else 'NOT met'} on this run (timings depend on the machine's load)")
    return bool(gaps.max() <= TARGET_GAP)


def run_constrained(platform) -> None:
    """Two balls with one soft separating row (the multi-ball barrier's use): (F1 - F0) . e >= 0."""
    allocator = Allocator(platform, 2)
    rng = np.random.default_rng(7)
    positions, forces = cases(rng, CASES, 2)
    clock = time.perf_counter
    times = np.empty(CASES)
    relaxed = 0
    for n, (p, F) in enumerate(zip(positions, forces)):
        e = p[1] - p[0]
        e = e / max(np.linalg.norm(e), 1e-9)
        constraint = LinearForceConstraints(np.concatenate([-e, e])[None, :], np.zeros(1))
        start = clock()
        result = allocator.solve(p, F, constraints=constraint)
        times[n] = clock() - start
        relaxed += result.status == "relaxed"
    print(f"2 balls + 1 soft constraint row: median {np.median(times) * 1e6:.1f} us, "
          f"p99 {np.percentile(times, 99) * 1e6:.1f} us ({relaxed} of {CASES} relaxed); no target")


def run_no_slip_cap(platform, balls: int, label: str) -> None:
    """The loops' allocator with and without the no-slip cap, alternately on the same cases."""
    allocators = {cap: Allocator(platform, balls, reuse_results=True, no_slip=cap) for cap in (False, True)}
    rng = np.random.default_rng(31 + balls)
    positions, forces = cases(rng, CASES, balls)
    clock = time.perf_counter
    for p, F in zip(positions[:200], forces[:200]):  # warm up (numba, caches)
        for allocator in allocators.values():
            allocator.solve(p, F)
    times = {cap: np.empty(CASES) for cap in allocators}
    capped = 0
    for n, (p, F) in enumerate(zip(positions, forces)):
        for cap in ((False, True) if n % 2 else (True, False)):  # either first on every other case
            allocator = allocators[cap]
            start = clock()
            status = allocator.solve(p, F).status
            times[cap][n] = clock() - start
            capped += cap and status == "slip-capped"
    off, on = (np.median(times[cap]) * 1e6 for cap in (False, True))
    print(f"{balls} ball(s), reuse_results=True, {label}: cap off median {off:.1f} us "
          f"(p99 {np.percentile(times[False], 99) * 1e6:.1f}), cap on median {on:.1f} us "
          f"(p99 {np.percentile(times[True], 99) * 1e6:.1f}), {on - off:+.1f} us; capped {capped} of {CASES}; "
          "no target")


def main() -> int:
    platform = config.load("filip2015")
    same = [run(platform, balls) for balls in (1, 2)]
    run_constrained(platform)
    smooth = config.replace(platform, plant={"static_friction": 0.05, "kinetic_friction": 0.04})
    for balls in (1, 2):
        run_no_slip_cap(platform, balls, "mu_s 0.3")
        run_no_slip_cap(smooth, balls, "mu_s 0.05")
    return 0 if all(same) else 1


if __name__ == "__main__":
    sys.exit(main())
