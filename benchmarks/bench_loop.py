"""One-ball closed loop: the cost of one control step and the speed of a whole simulated episode.

1. One control step = estimator block + task controller block + allocator block (the work done
   every 1/270 s), timed inside a running oscillate-natural loop on filip2015 (realistic plant,
   latency-adaptive estimator, the scenarios' default), so the states, frame arrivals and active sets are the real
   ones. Median and p99 over the steps. Target: median <= 100 us.
2. One 30 s episode of oscillate-natural (camera, estimator, controller, allocator and the plant
   at 1080 Hz on the exact clock, signals recorded): wall and thread CPU time and the real-time factor
   (the fastest of 3 episodes for the magman loop, 1 for the slow peer), then the CPU per control
   period of each block, of the recorders and of the scheduler's dispatch.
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
from magman.loop.runner import ClosedLoop, simulated_loop
from magman.loop.scenarios import DEFAULT_ESTIMATOR, build_task
from magman.loop.stack import StackOptions

EPISODE = 30.0
STEP_SAMPLE = 10.0  # simulated seconds over which control steps are timed


class LsqLinearAllocator:
    """Same problem as :class:`Allocator` (same scaling, penalty, exclusion), solved by lsq_linear (bvls)."""

    def __init__(self, platform):
        self.inner = Allocator(platform, 1)
        self.coil_count = self.inner.coil_count

    def solve(self, positions, forces, heights=None):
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
    loop = simulated_loop(platform, task.controller, task.initial_state, seed=0,
                          options=StackOptions(estimator=estimator))
    if allocator is not None:
        loop.block("allocator").allocator = allocator
    return loop


def time_control_steps(platform, allocator=None, estimator: str = DEFAULT_ESTIMATOR) -> np.ndarray:
    """Durations (s) of estimator + controller + allocator per control step inside a running loop."""
    loop = make_loop(platform, allocator, estimator)
    loop.run(1.0)  # warm-up: numba compilation, caches, first frames
    durations = []
    blocks = [loop.block("estimator"), loop.block("controller"), loop.block("allocator")]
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
    """CPU time (s) per control period of each block, of the recorders and of the scheduler in the running loop.

    "recorders" are the loop's signal recorders (scheduler hooks); "scheduler" is what remains of the run's
    CPU time: the tick dispatch and the stop test. The thread CPU clock (this thread's: see
    :func:`time_episode`) costs about a microsecond per read (a system call), so the cost of the timing
    itself, measured on a timed no-op, is taken off every figure.
    """
    loop = make_loop(platform)
    loop.run(1.0)
    totals: dict[str, float] = {}
    calls: dict[str, int] = {}
    clock = time.thread_time

    def timed(function, name):
        def wrapper(*args):
            start = clock()
            out = function(*args)
            totals[name] = totals.get(name, 0.0) + clock() - start
            calls[name] = calls.get(name, 0) + 1
            return out

        return wrapper

    # The timers' own cost: inside = what a timed no-op reports, outside = the rest of a timed call.
    probe = timed(lambda: None, "probe")
    samples = 20000
    start = clock()
    for _ in range(samples):
        probe()
    whole = (clock() - start) / samples
    inside = totals.pop("probe") / samples
    calls.pop("probe")
    for block in loop.scheduler.blocks:
        block.step = timed(block.step, block.name)
    hooks = loop.scheduler._recorders  # the scheduler's own table of hooks (block name -> list)
    for name in hooks:
        hooks[name] = [timed(hook, "recorders") for hook in hooks[name]]
    steps = loop.scheduler.ticks_for(STEP_SAMPLE)
    start = clock()
    loop.run(STEP_SAMPLE)
    run = clock() - start
    costs = {name: max(0.0, total - calls[name] * inside) for name, total in totals.items()}
    costs["scheduler"] = max(0.0, run - sum(totals.values()) - sum(calls.values()) * (whole - inside))
    return {name: cost / steps for name, cost in costs.items()}


def time_episode(platform, allocator=None, repeats: int = 1) -> tuple[float, dict, float]:
    """(wall s, record, CPU s) of one episode, the fastest of ``repeats`` (a shared machine's load only adds
    time); CPU time is what the load inflates least. CPU is this thread's (the loop runs in one):
    the process clock also counts the BLAS worker threads that spin on the other core for a while
    after the peer's numpy calls (0.13 s of a 0.55 s episode, measured)."""
    loop = make_loop(platform, allocator)
    loop.run(0.2)  # compile outside the timing
    best = None
    for _ in range(repeats):
        loop = make_loop(platform, allocator)
        start, cpu = time.perf_counter(), time.thread_time()
        record = loop.run(EPISODE)
        found = (time.perf_counter() - start, record, time.thread_time() - cpu)
        if best is None or found[2] < best[2]:
            best = found
    return best


def main() -> None:
    platform = config.load("filip2015")
    rows = []
    for label, factory, repeats in (("magman.actuation.Allocator", lambda: None, 3),
                                    ("scipy lsq_linear (bvls)", lambda: LsqLinearAllocator(platform), 1)):
        steps = time_control_steps(platform, factory())
        wall, record, cpu = time_episode(platform, factory(), repeats)
        rows.append((label, np.median(steps), np.percentile(steps, 99), wall, record, cpu))
    print(f"one control step (estimator + controller + allocation), {len(steps)} steps of oscillate-natural:")
    for label, median, p99, _wall, _, _ in rows:
        print(f"  {label:36s} median {median * 1e6:8.1f} us   p99 {p99 * 1e6:8.1f} us")
    single = time_control_steps(platform, None, "delay")
    print(f"  {'same, one delay-compensated estimator':36s} median {np.median(single) * 1e6:8.1f} us   "
          f"p99 {np.percentile(single, 99) * 1e6:8.1f} us   (the default is the {DEFAULT_ESTIMATOR} bank)")
    print(f"  target: median <= 100 us -> {'met' if rows[0][1] <= 100e-6 else 'NOT met'}; "
          f"magman step is {rows[1][1] / rows[0][1]:.2f}x faster than with lsq_linear")
    print(f"closed-loop episode: oscillate-natural, {EPISODE:.0f} s simulated, plant at {platform.rates.plant:.0f} Hz:")
    for label, _, _, wall, record, cpu in rows:
        print(f"  {label:36s} wall {wall:6.2f} s   {EPISODE / wall:6.1f}x real time   escaped {record.escaped}   "
              f"(CPU {cpu:.2f} s = {EPISODE / cpu:.1f}x, {cpu / (EPISODE * platform.rates.control) * 1e6:.0f} us "
              "per control period)")
    print(f"  target: >= 50x real time -> wall {'met' if EPISODE / rows[0][3] >= 50 else 'NOT met'}, "
          f"CPU {'met' if EPISODE / rows[0][5] >= 50 else 'NOT met'}; "
          f"ratio to the lsq_linear loop {rows[1][3] / rows[0][3]:.2f}x")
    costs = block_costs(platform)
    print("CPU per control period by block (magman loop; 'scheduler' = tick dispatch and stop test): "
          + ", ".join(f"{name} {cost * 1e6:.1f} us" for name, cost in costs.items())
          + f", total {sum(costs.values()) * 1e6:.0f} us")


if __name__ == "__main__":
    main()
