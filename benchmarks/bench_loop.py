"""One-ball closed loop: the cost of one control step and the speed of a whole simulated episode.

1. One control step = estimator block + task controller block + allocator block (the work done
   every 1/270 s), timed inside a running oscillate-natural loop on filip2015 (realistic plant,
   latency-adaptive estimator, the scenarios' default), so the states, frame arrivals and active sets are the real
   ones. Median and p99 over the steps. Target: median <= 100 us.
2. One 30 s episode of oscillate-natural (camera, estimator, controller, allocator and the plant
   at 1080 Hz on the exact clock, signals recorded): wall time and the real-time factor.
   Target: >= 50x real time.

Peer, in the same run: the same loop with the allocation solved by scipy.optimize.lsq_linear
(bvls) on the very same scaled problem (``Allocator.reference_problem(...).least_squares()``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import lsq_linear

from magman import config
from magman.actuation import Allocator
from magman.actuation import current_for_weight
from magman.actuation.allocation import AllocationResult
from magman.loop.runner import ClosedLoop
from magman.loop.scenarios import DEFAULT_ESTIMATOR, build_task, make_estimator

EPISODE = 30.0
STEP_SAMPLE = 10.0  # simulated seconds over which control steps are timed


class LsqLinearAllocator:
    """Same problem as :class:`Allocator` (same scaling, penalty, exclusion), solved by lsq_linear (bvls)."""

    def __init__(self, platform):
        self.inner = Allocator(platform, 1)
        self.coil_count = self.inner.coil_count

    def solve(self, positions, forces):
        problem = self.inner.reference_problem(positions, forces)
        k = self.coil_count
        if problem is None:
            zero = np.zeros(k)
            return AllocationResult(zero, zero, zero, np.zeros((1, 2)), "invalid-input", np.zeros((1, 2)))
        matrix, target, free = problem.least_squares()
        x = np.zeros(k)
        x[free] = lsq_linear(matrix, target, bounds=(0.0, 1.0), method="bvls").x
        w = x * self.inner.w_max
        force = self.inner.model.force(np.asarray(positions).reshape(1, 2), w)
        current = current_for_weight(w, self.inner.coefficients)
        u = current / self.inner.i_max
        return AllocationResult(u, w, current, force.reshape(1, 2), "optimal", force.reshape(1, 2) - forces)


def make_loop(platform, allocator=None, estimator: str = DEFAULT_ESTIMATOR) -> ClosedLoop:
    task = build_task("oscillate-natural", platform, seed=0)
    return ClosedLoop(platform, task.controller, make_estimator(estimator, platform), task.initial_state,
                      seed=0, allocator=allocator)


def time_control_steps(platform, allocator=None, estimator: str = DEFAULT_ESTIMATOR) -> np.ndarray:
    """Durations (s) of estimator + controller + allocator per control step inside a running loop."""
    loop = make_loop(platform, allocator, estimator)
    loop.run(1.0)  # warm-up: numba compilation, caches, first frames
    durations = []
    blocks = [loop.estimator_block, loop.controller_block, loop.allocator_block]
    originals = [b.step for b in blocks]
    clock = time.perf_counter
    state = {"start": 0.0}

    def first(t, inputs, step=originals[0]):
        state["start"] = clock()
        return step(t, inputs)

    def last(t, inputs, step=originals[2]):
        out = step(t, inputs)
        durations.append(clock() - state["start"])
        return out

    blocks[0].step, blocks[2].step = first, last
    loop.run(STEP_SAMPLE)
    return np.array(durations)


def block_costs(platform) -> dict[str, float]:
    """CPU time (s) per control step of each block inside the running loop (DAQP allocation)."""
    loop = make_loop(platform)
    loop.run(1.0)
    totals: dict[str, float] = {}
    for block in loop.scheduler.blocks:
        step = block.step

        def timed(t, inputs, step=step, name=block.name):
            start = time.process_time()
            out = step(t, inputs)
            totals[name] = totals.get(name, 0.0) + time.process_time() - start
            return out

        block.step = timed
    steps = loop.scheduler.ticks_for(STEP_SAMPLE)
    loop.run(STEP_SAMPLE)
    return {name: total / steps for name, total in totals.items()}


def time_episode(platform, allocator=None) -> tuple[float, dict, float]:
    """(wall s, record, CPU s) of one episode; CPU time is what a shared machine's load inflates least."""
    loop = make_loop(platform, allocator)
    loop.run(0.2)  # compile outside the timing
    loop = make_loop(platform, allocator)
    start, cpu = time.perf_counter(), time.process_time()
    record = loop.run(EPISODE)
    return time.perf_counter() - start, record, time.process_time() - cpu


def main() -> None:
    platform = config.load("filip2015")
    rows = []
    for label, factory in (("DAQP (magman.actuation.Allocator)", lambda: None),
                           ("scipy lsq_linear (bvls)", lambda: LsqLinearAllocator(platform))):
        steps = time_control_steps(platform, factory())
        wall, record, cpu = time_episode(platform, factory())
        rows.append((label, np.median(steps), np.percentile(steps, 99), wall, record, cpu))
    print(f"one control step (estimator + controller + allocation), {len(steps)} steps of oscillate-natural:")
    for label, median, p99, wall, _, _ in rows:
        print(f"  {label:36s} median {median * 1e6:8.1f} us   p99 {p99 * 1e6:8.1f} us")
    single = time_control_steps(platform, None, "delay")
    print(f"  {'DAQP, one delay-compensated estimator':36s} median {np.median(single) * 1e6:8.1f} us   "
          f"p99 {np.percentile(single, 99) * 1e6:8.1f} us   (the default is the {DEFAULT_ESTIMATOR} bank)")
    print(f"  target: median <= 100 us -> {'met' if rows[0][1] <= 100e-6 else 'NOT met'}; "
          f"DAQP step is {rows[1][1] / rows[0][1]:.2f}x faster than with lsq_linear")
    print(f"closed-loop episode: oscillate-natural, {EPISODE:.0f} s simulated, plant at {platform.rates.plant:.0f} Hz:")
    for label, _, _, wall, record, cpu in rows:
        print(f"  {label:36s} wall {wall:6.2f} s   {EPISODE / wall:6.1f}x real time   escaped {record.escaped}   "
              f"(CPU {cpu:.2f} s = {EPISODE / cpu:.1f}x, {cpu / (EPISODE * platform.rates.control) * 1e6:.0f} us "
              "per control period)")
    print(f"  target: >= 50x real time -> {'met' if EPISODE / rows[0][3] >= 50 else 'NOT met'}; "
          f"ratio to the lsq_linear loop {rows[1][3] / rows[0][3]:.2f}x")
    costs = block_costs(platform)
    print("CPU per control step by block (DAQP loop): "
          + ", ".join(f"{name} {cost * 1e6:.0f} us" for name, cost in costs.items())
          + f", total {sum(costs.values()) * 1e6:.0f} us")


if __name__ == "__main__":
    main()
