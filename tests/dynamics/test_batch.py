"""The lone-ball batch kernels (lean and general, serial and parallel) and the allocation-free plant step."""

import copy
import pickle
import platform
import tracemalloc

import numba
import numpy as np
import pytest

from magman import config
from magman.dynamics.sliding import SLIDE_SIZE
from magman.dynamics import PlantSimulator, fast, simulate
from magman.dynamics import exact as ex
from magman.dynamics.column_step import Columns, LeanBall, lean_case, uniform_step
from magman.dynamics.system import PackedSystem


def _starts(count, seed):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.0, 0.085, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    return np.column_stack([rho * np.cos(angle), rho * np.sin(angle), rng.normal(0, 0.12, (count, 2)),
                            rng.normal(0, 5, count)])


def _run(system, initial, steps, dt, weights, *, lone, parallel=False):
    """The batch as independent episodes, either by the lone-ball kernels or by the general episode kernel."""
    count = len(initial)
    states = initial.reshape(count, 1, 5).copy()
    ball = system.ball.reshape(count, 1, -1).copy()
    env = system.env(0.0, weights)
    w = np.tile(weights, (count, 1))
    active = np.ones((count, 1), dtype=bool)
    if lone:
        out = fast.run_fixed_step(states, active, np.zeros((count, 1, 1), dtype=bool), 0.0, dt, steps, steps, ball,
                                  system.profiles, system.effects.bumps, env, system.coils, w, parallel=parallel)
        return states, active, out["event_count"], lean_case(system.profiles, system.effects.bumps, env, ball)
    p = system.profiles
    saved, log = fast.new_outputs(2, count, 1)
    batch = fast.Batch(ball, p.kind, p.par, p.table, system.effects.bumps, env, system.coils, w,
                       np.zeros((count, 1, SLIDE_SIZE)))
    fast.run_fixed_step_serial(states, active, np.zeros((count, 1, 1), dtype=bool), (0.0, dt, steps, steps, True),
                               tuple(batch), tuple(saved), tuple(log))
    return states, active, log.event_count, None


@pytest.mark.parametrize("plant, coils_on", [("ideal", False), ("realistic", True)])
def test_lone_ball_kernel_equals_the_general_event_kernel(bowl, plant, coils_on):
    # 80 balls over 1.5 s cross the join many times, some escape over the rim; the lone-ball kernel
    # (scalar stages, crossings redone by the general step) must follow the general episode kernel
    count, steps, dt = 80, 1500, 1e-3
    system = PackedSystem.build(bowl, count, plant=plant)
    weights = np.zeros(16)
    if coils_on:
        weights[[5, 10]] = 0.3 * system.coil_model.w_max
    initial = _starts(count, seed=3)
    outward = initial[:6, :2] / np.linalg.norm(initial[:6, :2], axis=1, keepdims=True)
    initial[:6, 2:4] = 0.8 * outward  # fast enough to leave over the rim
    lone, lone_active, lone_events, lean = _run(system, initial, steps, dt, weights, lone=True)
    general, general_active, general_events, _ = _run(system, initial, steps, dt, weights, lone=False)
    assert lean == (not coils_on)
    np.testing.assert_array_equal(lone_active, general_active)
    np.testing.assert_array_equal(lone_events, general_events)
    assert (~lone_active).any() and lone_active.any()  # both kinds of ball are exercised
    # the lone kernels fuse multiply-adds: the trajectories agree to rounding, amplified by the rim passes
    np.testing.assert_allclose(lone, general, rtol=0, atol=1e-9)


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="x86 instruction names")
def test_lean_column_step_compiles_to_simd_code():
    # the batch benchmark's speed rests on this loop being vectorized: packed square roots (sqrtpd,
    # on xmm or ymm lanes), which a bool column or a short-circuit `and` in the loop silently undoes
    fresh = numba.njit(cache=False, error_model="numpy", fastmath={"contract"})(uniform_step.py_func)
    columns = Columns(*[np.zeros(8) for _ in range(5)])
    system = PackedSystem.build(config.load("filip2015"), 1, plant="ideal")
    environment = ex.environment_scalars(system.env(0.0, np.zeros(16)))
    fresh(columns, np.zeros(8), np.zeros(8), 1e-3, LeanBall(False, 0.05, 0.09, 0.095, 0.015, 0.4), environment)
    assert "sqrtpd" in fresh.inspect_asm(fresh.signatures[0])


@pytest.mark.parametrize("preset", ["filip2015", "flat"])
def test_lean_column_step_takes_every_step_that_crosses_nothing(preset):
    # a step the column step refuses is redone by the slow general step: it must refuse only
    # crossings (a NaN on the flat profile, whose arc radius is 0, once refused every step)
    system = PackedSystem.build(config.load(preset), 1, plant="ideal")
    par = system.profiles.par[0]
    rb, k = system.ball[0, ex.BALL_RADIUS], system.ball[0, ex.BALL_K]
    rng = np.random.default_rng(4)
    rho = rng.uniform(0.0, 0.9 * par[ex.PROF_RHO_MAX], 64)
    angle = rng.uniform(0, 2 * np.pi, 64)
    columns = [rho * np.cos(angle), rho * np.sin(angle), *rng.normal(0, 0.01, (2, 64)), rng.normal(0, 5, 64)]
    columns[0][0] = columns[1][0] = 0.0  # one ball on the axis
    start = [c.copy() for c in columns]
    live, good = np.ones(64), np.zeros(64)
    flat = system.profiles.kind[0] == ex.KIND_FLAT
    lean = LeanBall(flat, par[ex.PROF_R], par[ex.PROF_ARC], par[ex.PROF_RHO_MAX], rb, k)
    uniform_step(Columns(*columns), live, good, 1e-3, lean, ex.environment_scalars(system.env(0.0, np.zeros(16))))
    join = par[ex.PROF_R]
    far = flat | (np.abs(rho - join) > 1e-3)  # 10 mm/s for 1 ms cannot reach the join from 1 mm
    assert good[far].all()
    assert all(np.isfinite(c).all() for c in columns)
    disc = flat | (rho < join - 1e-3)  # on the disc the ball moves straight at its speed
    np.testing.assert_allclose(columns[0][disc], (start[0] + 1e-3 * start[2])[disc], rtol=0, atol=1e-15)
    np.testing.assert_allclose(columns[1][disc], (start[1] + 1e-3 * start[3])[disc], rtol=0, atol=1e-15)


@pytest.mark.slow  # compiles the parallel kernel (~30 s CPU cold) that only large batches and the benchmark use
def test_parallel_lone_kernel_equals_the_serial_one(bowl):
    count = 100
    system = PackedSystem.build(bowl, count, plant="ideal")
    initial = _starts(count, seed=5)
    serial = _run(system, initial, 400, 1e-3, np.zeros(16), lone=True, parallel=False)[0]
    parallel = _run(system, initial, 400, 1e-3, np.zeros(16), lone=True, parallel=True)[0]
    # the same algorithm; the compiler may contract differently inside the parallel loop body
    np.testing.assert_allclose(serial, parallel, rtol=0, atol=1e-13)


@pytest.mark.slow  # compiles the parallel episode kernel, which only large batches of several-ball episodes use
def test_parallel_episode_kernel_equals_the_serial_one(bowl):
    # two balls per episode on the realistic plant: attraction, impacts and the general step in the
    # parallel loop's body
    episodes = 64
    system = PackedSystem.build(bowl.with_ball_count(2), 2, plant="realistic")
    starts = _starts(2 * episodes, seed=6).reshape(episodes, 2, 5)
    starts[:, 1, :2] = -0.6 * starts[:, 0, :2]
    ball = np.tile(system.ball[None], (episodes, 1, 1))
    env = system.env(0.0, np.zeros(16))
    runs = []
    for parallel in (False, True):
        states = starts.copy()
        out = fast.run_fixed_step(states, np.ones((episodes, 2), dtype=bool), np.zeros((episodes, 2, 2), dtype=bool),
                                  0.0, 1e-3, 400, 400, ball, system.profiles, system.effects.bumps, env, system.coils,
                                  np.zeros((episodes, 16)), parallel=parallel)
        runs.append((states, out))
    (serial, serial_out), (parallel, parallel_out) = runs
    np.testing.assert_array_equal(parallel, serial)
    np.testing.assert_array_equal(parallel_out["event_count"], serial_out["event_count"])
    np.testing.assert_array_equal(parallel_out["contacts"], serial_out["contacts"])
    assert serial_out["contacts"].sum() > 0  # some pairs did collide


def _driven_plant(bowl, periods):
    """One ball on the realistic plant after ``periods`` control periods under one coil; (plant, weights)."""
    plant = PlantSimulator(bowl, [[0.03, 0.0, 0.0, 0.1, 0.0]], plant="realistic")
    weights = np.zeros(16)
    weights[5] = 0.2 * plant.system.coil_model.w_max
    for _ in range(periods):
        plant.advance(1 / 270, weights)
    return plant, weights


def test_plant_advance_allocates_nothing_in_the_steady_state(bowl):
    plant, weights = _driven_plant(bowl, 20)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(200):
            assert plant.advance(1 / 270, weights) == []
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # nothing kept, and no per-call output arrays: the event buffer alone is 10 kB, the transient
    # Python objects of one call (numba's argument handling) about 3 kB
    assert current - before < 256 and peak - before < 8192
    # and it still is the fast engine under held weights
    reference = simulate(bowl, [[0.03, 0.0, 0.0, 0.1, 0.0]], 220 * plant.dt * 4, plant="realistic", engine="fast",
                         dt=plant.dt, weights=weights)
    np.testing.assert_allclose(plant.states, reference.states[-1], rtol=0, atol=1e-15)


def test_a_copied_or_pickled_plant_steps_like_the_original(bowl):
    # its buffers are views of packed arenas: a copy must get its own arenas, views rebuilt
    plant, weights = _driven_plant(bowl, 5)
    twins = [copy.deepcopy(plant), pickle.loads(pickle.dumps(plant))]
    for _ in range(30):
        plant.advance(1 / 270, weights)
        for twin in twins:
            twin.advance(1 / 270, weights)
    for twin in twins:
        np.testing.assert_array_equal(twin.states, plant.states)
        np.testing.assert_array_equal(twin.last_slip_ratio, plant.last_slip_ratio)
        assert twin.t == plant.t
    # and the original was not touched by its copies' steps
    alone, _ = _driven_plant(bowl, 35)
    np.testing.assert_array_equal(alone.states, plant.states)


def test_plant_reports_slip_once_per_episode_of_slipping(bowl):
    slippery = config.replace(bowl, plant={"static_friction": 0.02, "kinetic_friction": 0.015})
    plant = PlantSimulator(slippery, [[0.0, 0.0, 0.0, 0.0, 0.0]], plant="ideal")
    strong = np.zeros(16)
    strong[5] = plant.system.coil_model.w_max
    slips = plant.advance(1 / 270, strong)
    assert [e.kind for e in slips] == ["slip"] and slips[0].detail["ratio"] > 1.0
    assert slips[0].t == pytest.approx(plant.dt)
    assert plant.advance(1 / 270, strong) == []  # still slipping: no new event
    plant.advance(1 / 270, np.zeros(16))  # at rest, coils off: grips again
    assert plant.last_slip_ratio[0] < 1.0
    assert [e.kind for e in plant.advance(1 / 270, strong)] == ["slip"]
