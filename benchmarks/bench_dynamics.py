"""Fixed-step exact rolling model: ball-steps per second for batches of 1, 100 and 10 000 balls.

10 s at dt = 1 ms on the thesis bowl (ideal plant, coils off), independent balls started at
random on the flat and the rim. Peer, measured in the same run: scipy.integrate.solve_ivp on the
same single trajectory (DOP853 at rtol 1e-10 with the join events = the accurate engine, and
plain RK45 at rtol 1e-8 on the same numba right-hand side, no events).

Targets: >= 20 M ball-steps/s for the 10 000 batch on 2 cores, one 10 s trajectory in
<= 20 ms, relative energy drift <= 1e-6 over 10 s. The 10 000 batch is also run on one thread
(serial ns per ball-step, and the parallel scaling).

Closed loop: ``PlantSimulator.advance(1/270, weights)`` for one ball on the realistic plant (about
4 plant steps; target <= 20 us per call, median), and the same on the ideal plant.

Sliding (physics.md §6a): the rolling-only figures (10 000 batch on 2 threads, one 10 s
trajectory, the realistic advance, which now slides when friction runs out, and the ideal one) of
this checkout and of an untouched checkout given by ``--baseline SRC`` (its ``src`` folder) are
measured in the same run, each in fresh processes taken in turn, and the ratio of the medians
printed (target: within 5 %). Then the cost of a sliding step and of a transition: 1000 lone balls
on the level board, ideal plant with sliding on, one thread, rolling throughout / sliding
throughout / gripping once half-way.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numba
import numpy as np
from scipy.integrate import solve_ivp

from magman import config
from magman.actuation.coils import CoilModel
from magman.dynamics import PlantSimulator, simulate
from magman.dynamics.accurate import branches_of, episode_derivative_flat, episode_fields
from magman.dynamics.fast import run_fixed_step
from magman.dynamics.system import PackedSystem

DURATION = 10.0
DT = 1e-3
STEPS = round(DURATION / DT)
BASELINE_ROUNDS = 5  # fresh processes of each checkout in the comparison with --baseline


def starts(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.0, 0.08, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    return np.column_stack([rho * np.cos(angle), rho * np.sin(angle), rng.normal(0, 0.08, (count, 2)),
                            rng.normal(0, 5, count)])


def kernel_run(system, initial, save_every, parallel=None):
    count = len(initial)
    states = initial.reshape(count, 1, 5).copy()
    ball = system.ball.reshape(count, 1, -1).copy()
    return run_fixed_step(states, np.ones((count, 1), dtype=bool), np.zeros((count, 1, 1), dtype=bool), 0.0, DT, STEPS,
                          save_every, ball, system.profiles, system.effects.bumps, system.env(0.0, np.zeros(16)),
                          system.coils, np.zeros((count, 16)), record_contact=False, parallel=parallel)


def advance_timing(platform, plant: str, calls: int = 3000) -> tuple[float, float]:
    """Median and minimum wall time (us) of PlantSimulator.advance(1/270, w) for one ball, coils on."""
    simulator = PlantSimulator(platform, [[0.03, 0.0, 0.0, 0.1, 0.0]], plant=plant)
    weights = np.zeros(platform.coil_positions.shape[0])
    weights[5] = 0.1 * CoilModel.from_platform(platform).w_max
    period = 1.0 / platform.rates.control
    for _ in range(50):
        simulator.advance(period, weights)
    times = np.empty(calls)
    clock = time.perf_counter
    for n in range(calls):
        start = clock()
        simulator.advance(period, weights)
        times[n] = clock() - start
    return float(np.median(times) * 1e6), float(times.min() * 1e6)


def best_of(repeats, function):
    times = []
    result = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return min(times), result


def rolling_figures(repeats: int = 3) -> dict[str, float]:
    """The rolling-only figures of this checkout: batch 10 000 (M ball-steps/s, 2 threads), one 10 s
    trajectory (ms), realistic and ideal advance (us, median). Uses only the API older checkouts have."""
    platform = config.load("filip2015")
    system = PackedSystem.build(platform, 10_000, plant="ideal")
    initial = starts(10_000, seed=10_000)
    kernel_run(PackedSystem.build(platform, 128, plant="ideal"), initial[:128], STEPS // 10)
    batch, _ = best_of(repeats, lambda: kernel_run(system, initial, STEPS))
    one = starts(1, seed=1)
    simulate(platform, one, 0.01, engine="fast", dt=DT)
    single, _ = best_of(repeats, lambda: simulate(platform, one, DURATION, engine="fast", dt=DT))
    return {"batch": 10_000 * STEPS / batch / 1e6, "single": single * 1e3,
            "advance_realistic": advance_timing(platform, "realistic")[0],
            "advance_ideal": advance_timing(platform, "ideal")[0]}


def checkout_figures(source: str) -> dict[str, float]:
    """:func:`rolling_figures` of the checkout whose package sources are in ``source``, in a fresh subprocess."""
    code = (f"import sys, json; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            "import bench_dynamics; print(json.dumps(bench_dynamics.rolling_figures()))")
    env = {**os.environ, "PYTHONPATH": source}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare_with_baseline(source: str, rounds: int = BASELINE_ROUNDS) -> tuple[dict, dict]:
    """Median :func:`rolling_figures` of this checkout and of ``source``, each in ``rounds`` fresh processes in turn.

    Both sides run in processes of their own: the figures of one process move by a few per cent
    from one process to the next (where its arrays and compiled code land), and a process that
    has just run the parallel batch starts the advance with the worker threads still spinning.
    """
    here = str(Path(__file__).resolve().parent.parent / "src")
    ours, theirs = [], []
    for _ in range(rounds):
        ours.append(checkout_figures(here))
        theirs.append(checkout_figures(source))
    return ({key: float(np.median([run[key] for run in ours])) for key in ours[0]},
            {key: float(np.median([run[key] for run in theirs])) for key in theirs[0]})


def sliding_costs(count: int = 1000, steps: int = 400) -> dict[str, float]:
    """ns per ball-step on one thread: rolling / sliding throughout, and the extra of one grip per ball."""
    from magman.dynamics.sliding import SLIDE_PHASE, SLIDE_SIZE

    platform = config.load("flat")
    rng = np.random.default_rng(3)
    speed = rng.uniform(0.02, 0.05, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    initial = np.column_stack([np.zeros((count, 2)), speed * np.cos(angle), speed * np.sin(angle),
                               np.zeros(count)])
    figures = {}
    # mu_k such that every ball grips at step steps / 2: t* = 2 v / (7 mu_k g); the plant's friction is
    # per platform, so the grip case uses each ball's speed scaled to the one mu_k
    for case in ("rolling", "sliding", "grip"):
        mu = 0.001 if case == "sliding" else 2 * 0.05 / (7 * 9.81 * (steps / 2) * DT)
        case_platform = config.replace(platform, plant={"static_friction": max(mu, 1e-3), "kinetic_friction": mu})
        system = PackedSystem.build(case_platform, count, plant="ideal", sliding=True)
        env = system.env(0.0, np.zeros(16))
        states = initial.copy()
        if case == "grip":
            states[:, 2:4] *= 0.05 / speed[:, None]  # all at 5 cm/s: all grip at the same step
        ball = system.ball.reshape(count, 1, -1).copy()

        def run(states=states, ball=ball, system=system, env=env, case=case):
            slide = np.zeros((count, 1, SLIDE_SIZE))
            if case != "rolling":
                slide[:, 0, SLIDE_PHASE] = 1.0  # launched without spin: omega = 0
            return run_fixed_step(states.reshape(count, 1, 5).copy(), np.ones((count, 1), dtype=bool),
                                  np.zeros((count, 1, 1), dtype=bool), 0.0, DT, steps, steps, ball, system.profiles,
                                  system.effects.bumps, env, system.coils, np.zeros((count, 16)),
                                  record_contact=False, parallel=False, slide=slide)

        run()
        elapsed, out = best_of(3, run)
        figures[case] = elapsed * 1e9 / (count * steps)
        if case == "grip":
            grips = int(np.count_nonzero(out["event_count"]))
            figures["grips"] = grips
    # one grip per ball: half the steps slide, half roll, plus the transition
    figures["transition"] = (figures["grip"] - 0.5 * (figures["rolling"] + figures["sliding"])) * steps
    return figures


def main() -> None:
    baseline_source = None
    if "--baseline" in sys.argv:
        baseline_source = sys.argv[sys.argv.index("--baseline") + 1]
    platform = config.load("filip2015")
    print(f"numba threads: {numba.config.NUMBA_NUM_THREADS}, {STEPS} steps of {DT * 1e3:g} ms, "
          f"load average {os.getloadavg()[0]:.1f}")
    # compile / load the cached kernels first
    warm = PackedSystem.build(platform, 128, plant="ideal")
    kernel_run(warm, starts(128), STEPS // 10)
    kernel_run(warm, starts(128), STEPS // 10, parallel=False)
    kernel_run(PackedSystem.build(platform, 1, plant="ideal"), starts(1), 1)

    rates = {}
    for count in (1, 100, 10_000):
        system = PackedSystem.build(platform, count, plant="ideal")
        initial = starts(count, seed=count)
        save_every = 1 if count == 1 else STEPS
        cpu = time.process_time()
        elapsed, out = best_of(3 if count < 10_000 else 2,
                               lambda system=system, initial=initial, save_every=save_every: kernel_run(system, initial,
                                                                                                        save_every))
        cpu = (time.process_time() - cpu) / (3 if count < 10_000 else 2)
        energy = out["energy"]
        drift = np.max(np.abs(energy[-1] - energy[0]) / np.abs(energy[0]))
        escaped = int(np.count_nonzero(out["event_count"]))
        rates[count] = count * STEPS / elapsed
        print(f"batch {count:>6}: {elapsed * 1e3:9.1f} ms, {rates[count] / 1e6:7.2f} M ball-steps/s, "
              f"max relative energy drift {drift:.1e}, escaped {escaped}")
    parallel_cpu = cpu  # of the 10 000 batch, both threads: equal to the serial CPU time = no contention
    # the same 10 000 batch on one thread: serial cost per ball-step and the parallel scaling
    serial_cpu = []
    serial_wall = []
    for _ in range(2):
        cpu, wall = time.process_time(), time.perf_counter()
        kernel_run(system, initial, STEPS, parallel=False)
        serial_cpu.append(time.process_time() - cpu)
        serial_wall.append(time.perf_counter() - wall)
    ball_steps = 10_000 * STEPS
    serial_rate = ball_steps / min(serial_wall)
    print(f"batch  10000 on one thread: {min(serial_wall) * 1e9 / ball_steps:.0f} ns per ball-step wall, "
          f"{min(serial_cpu) * 1e9 / ball_steps:.0f} ns CPU ({min(serial_cpu) * 1e9 / ball_steps / 4:.0f} ns per "
          f"right-hand side incl. the RK4 update and the join crossings), {serial_rate / 1e6:.2f} M ball-steps/s; "
          f"parallel / serial = {rates[10_000] / serial_rate:.2f} (wall; CPU per ball-step on 2 threads "
          f"{parallel_cpu * 1e9 / ball_steps:.0f} ns: the threads do not slow each other, "
          "the scaling is the free cores)")

    # the public API end to end (one trajectory, every sample kept)
    one = starts(1, seed=1)
    api_time, result = best_of(3, lambda: simulate(platform, one, DURATION, engine="fast", dt=DT))
    drift = float(np.max(np.abs(result.energy[:, 0] - result.energy[0, 0])) / result.energy[0, 0])
    print(f"simulate(engine='fast'), one 10 s trajectory: {api_time * 1e3:.1f} ms (target <= 20 ms), "
          f"energy drift {drift:.1e} (target <= 1e-6)")

    # peers: solve_ivp on the same trajectory (compiled first, like the fast engine)
    simulate(platform, one, 0.01, engine="accurate", dt=DT)
    accurate_time, accurate = best_of(1, lambda: simulate(platform, one, DURATION, engine="accurate", dt=DT))
    gap = float(np.max(np.abs(accurate.states[..., :2] - result.states[..., :2])))
    system = PackedSystem.build(platform, 1, plant="ideal")
    env = system.env(0.0, np.zeros(16))

    model = episode_fields(system.ball, system.profiles, system.effects.bumps, env, system.coils, np.zeros(16))

    def rhs(_t, y):
        return episode_derivative_flat(y, model, branches_of(y.reshape(1, 5), system.ball, system.profiles),
                                       np.ones(1, dtype=bool))

    t_eval = np.arange(STEPS + 1) * DT
    rk45_time, rk45 = best_of(1, lambda: solve_ivp(rhs, (0, DURATION), one[0], method="RK45", rtol=1e-8, atol=1e-11,
                                                   t_eval=t_eval))
    rk45_gap = float(np.max(np.abs(rk45.y[:2].T - result.states[:, 0, :2])))
    print(f"peer solve_ivp DOP853 rtol 1e-10 + events (accurate engine): {accurate_time * 1e3:.0f} ms, "
          f"fast engine {accurate_time / api_time:.0f}x faster, trajectories differ by {gap:.1e} m")
    print(f"peer solve_ivp RK45 rtol 1e-8 (same numba RHS, no events): {rk45_time * 1e3:.0f} ms, "
          f"fast engine {rk45_time / api_time:.0f}x faster, differ by {rk45_gap:.1e} m")
    realistic = advance_timing(platform, "realistic")
    ideal = advance_timing(platform, "ideal")
    print(f"PlantSimulator.advance(1/270 s, w), one ball: realistic plant median {realistic[0]:.1f} us (min "
          f"{realistic[1]:.1f}), ideal plant median {ideal[0]:.1f} us (min {ideal[1]:.1f}) (target <= 20 us)")
    costs = sliding_costs()
    print(f"sliding, 1000 lone balls on the level board, one thread: rolling {costs['rolling']:.0f} ns per "
          f"ball-step, sliding {costs['sliding']:.0f} ns ({costs['sliding'] / costs['rolling']:.1f}x), one grip "
          f"(transition, located by regula falsi) {costs['transition'] / 1e3:.1f} us extra "
          f"({costs['grips']} of 1000 balls gripped)")
    if baseline_source:
        ours, theirs = compare_with_baseline(baseline_source)
        print(f"rolling-only against the baseline {baseline_source} (same run, {BASELINE_ROUNDS} fresh processes "
              "each, alternated; median over them of each process's best of 3 / median):")
        for key, unit, higher in (("batch", "M ball-steps/s", True), ("single", "ms", False),
                                  ("advance_realistic", "us", False), ("advance_ideal", "us", False)):
            ratio = ours[key] / theirs[key] if higher else theirs[key] / ours[key]
            print(f"  {key:18}: {ours[key]:8.2f} vs {theirs[key]:8.2f} {unit}: speed ratio {ratio:.3f} "
                  f"({'within' if ratio >= 0.95 else 'OUTSIDE'} 5 %)")
    print(f"RESULT dynamics advance {realistic[0]:.1f} us (target 20)")
    print(f"RESULT dynamics batch10000 {rates[10_000] / 1e6:.2f} Mball-steps/s (target 20), "
          f"single {api_time * 1e3:.1f} ms "
          f"(target 20), drift {drift:.1e} (target 1e-6)")


if __name__ == "__main__":
    main()
