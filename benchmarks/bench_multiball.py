"""One multi-ball control step: association + estimators + cascade + barrier + coupled allocation.

Measured for two and three balls (sync2 / sync3 controllers, small balls, 210 Hz control), on
the blocks every executor runs (``magman.loop.stack``), with a camera frame arriving at every
step (the worst case: association and estimator correction every step, not every 6th). Two
barrier situations: balls apart (the barrier rows are checked, the box QP suffices) and balls
close (the constrained QP with slack is solved). Peer, in the same run: the same step with the
allocation done by ``scipy.optimize.lsq_linear`` (bounded least squares, exclusion by bounds)
and no barrier. Targets: median <= 200 us (two balls), <= 400 us (three balls).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import lsq_linear

from magman import config
from magman.actuation import CoilModel
from magman.loop.blocks import Estimate, Measurement
from magman.loop.scenarios import SCENARIOS, build_task, multiball_platform
from magman.loop.stack import control_blocks, initial_positions_of

REPEATS = 2000


def _states(controller, close: bool) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities of balls oscillating in phase pattern (or two of them close)."""
    axes = np.asarray(controller.axes)
    phase = 0.7 + np.asarray(controller.lags)
    s = 0.05 * np.sin(phase)
    v = 0.24 * np.cos(phase)
    p = s[:, None] * axes
    vel = v[:, None] * axes
    if close:
        p[1] = p[0] + np.array([0.024, 0.004])
        vel[1] = -vel[0]
    return p, vel


class LsqLinearPeer:
    """Allocation by scipy.optimize.lsq_linear (bvls): min |G w - F|^2, 0 <= w <= w_max, exclusion."""

    def __init__(self, platform, ball_count):
        self.model = CoilModel.from_platform(platform, ball_count)
        self.exclusion = platform.coils.radius / 5

    def solve(self, positions, forces):
        G = self.model.force_matrix(positions).reshape(-1, self.model.coil_count)
        scale = np.max(np.abs(G)) or 1.0
        d = np.linalg.norm(positions[:, None, :] - self.model.positions[None], axis=-1)
        upper = np.where(np.any(d < self.exclusion, axis=0), 1e-12, self.model.w_max)
        result = lsq_linear(G / scale, np.asarray(forces).reshape(-1) / scale, bounds=(0.0, upper), method="bvls")
        return result.x


class _Spec:
    def __init__(self, scenario: str):
        self.ball_count = SCENARIOS[scenario].ball_count


def _prepared_loop(scenario: str, close: bool):
    """The scenario's control stack (the blocks every executor runs) with its estimators at the benchmark's states."""
    nominal = config.load("filip2015-small-ball")
    spec = _Spec(scenario)
    platform = multiball_platform(nominal, spec.ball_count)
    task = build_task(scenario, nominal, seed=0)
    estimator, controller, allocator = control_blocks(platform, task.controller, options=SCENARIOS[scenario].stack,
                                                      initial_positions=initial_positions_of(task.initial_states))
    p, v = _states(task.controller, close)
    for est, pos, vel in zip(estimator.estimators, p, v):
        est.reset(pos, vel, 0.0)
    return platform, spec, task.controller, estimator, (controller, allocator), p, v


def measure(scenario: str, close: bool, peer: bool) -> np.ndarray:
    platform, spec, task, estimator, (controller, allocator), p, v = _prepared_loop(scenario, close)
    estimator.associator.reset(0.0)
    lsq = LsqLinearPeer(platform, spec.ball_count) if peer else None
    rng = np.random.default_rng(0)
    force = np.zeros((spec.ball_count, 2))
    dt = 1.0 / platform.rates.control
    times = np.empty(REPEATS)
    for k in range(REPEATS):
        t = k * dt
        detections = p + rng.normal(0, 3e-4, p.shape)
        frame = Measurement(sequence=k, time=t - 0.02, arrival=t, positions=detections[rng.permutation(len(p))])
        t0 = time.perf_counter()
        estimate = estimator.step(t, {"measurement": frame, "force_applied": force})["estimate"]
        if lsq is None:
            board = {"estimate": estimate}
            board.update(controller.step(t, board))
            force = allocator.step(t, board)["force_applied"]
        else:
            desired = task.update(t, estimate.positions, estimate.velocities)
            w = lsq.solve(estimate.positions, desired)
            force = lsq.model.force(estimate.positions, w)
        times[k] = time.perf_counter() - t0
        # keep the estimators where the states are (the benchmark measures a step, not a drift)
        for est, pos, vel in zip(estimator.estimators, p, v):
            est.reset(pos, vel, t + dt)
    return times[REPEATS // 10:] * 1e6


def breakdown(scenario: str, close: bool) -> dict[str, float]:
    """Median time (us) of each part of the step, measured separately on the same inputs."""
    platform, spec, task, estimator, (controller, allocator), p, v = _prepared_loop(scenario, close)
    assoc = estimator.associator
    assoc.reset(0.0)
    rng = np.random.default_rng(1)
    parts = {"association": [], "estimators": [], "cascade": [], "barrier rows": [], "allocation": []}
    force = np.zeros((spec.ball_count, 2))
    for k in range(REPEATS // 2):
        t = k / platform.rates.control
        det = (p + rng.normal(0, 3e-4, p.shape))[rng.permutation(len(p))]
        t0 = time.perf_counter()
        result = assoc.assign(det, p, t)
        t1 = time.perf_counter()
        for b, est in enumerate(estimator.estimators):
            est.correct(result.measured[b], t - 0.02)
            est.predict(force[b])
        t2 = time.perf_counter()
        task.update(t, p, v)
        t3 = time.perf_counter()
        matrix, lower, _ = allocator.barrier.rows(p, v)
        t4 = time.perf_counter()
        board = {"estimate": Estimate(t, p, v)}
        board.update(controller.step(t, board))
        out = allocator.step(t, board)
        t5 = time.perf_counter()
        force = out["force_applied"]
        for name, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, (t5 - t4) - (t4 - t2))):
            parts[name].append(dt)
        for est, pos, vel in zip(estimator.estimators, p, v):
            est.reset(pos, vel, t)
    return {name: float(np.median(values[len(values) // 10:]) * 1e6) for name, values in parts.items()}


def main() -> None:
    print(f"one multi-ball control step, {REPEATS} repetitions, a frame at every step (us)")
    print(f"{'case':44s} {'median':>8s} {'p99':>8s} {'peer med':>9s} {'peer p99':>9s} {'ratio':>6s} target")
    for scenario, target in (("sync2", 200.0), ("sync3", 400.0)):
        peer = measure(scenario, close=False, peer=True)
        for close in (False, True):
            ours = measure(scenario, close=close, peer=False)
            label = f"{scenario} ({SCENARIOS[scenario].ball_count} balls), barrier {'active' if close else 'idle'}"
            med, p99 = np.median(ours), np.percentile(ours, 99)
            pmed, pp99 = np.median(peer), np.percentile(peer, 99)
            verdict = "ok" if med <= target else "MISSED"
            print(f"{label:44s} {med:8.1f} {p99:8.1f} {pmed:9.1f} {pp99:9.1f} {pmed / med:6.2f} "
                  f"<= {target:.0f}: {verdict}")
    print("peer: the same step with scipy.optimize.lsq_linear (bvls) allocation and no barrier; ratio = peer / ours")
    for scenario in ("sync2", "sync3"):
        for close in (False, True):
            parts = breakdown(scenario, close)
            text = ", ".join(f"{name} {value:.1f}" for name, value in parts.items())
            print(f"breakdown {scenario}, barrier {'active' if close else 'idle'} (median us): {text}")


if __name__ == "__main__":
    main()
