"""The model over the windows: the exact rolling model with the logged currents, and the camera's average.

Every window is an independent lone-ball episode of the fast engine
(:func:`magman.dynamics.fast.run_fixed_step`, the fixed-step RK4 of ``simulate(engine="fast")``
and of ``PlantSimulator``): all windows, and all the variants a finite-difference Jacobian needs
(shifted start states, shifted parameters), are stepped together one control tick at a time,
each episode under its own coil weights f(i)^2 for that tick. The engine takes one environment
vector (drag, rolling resistance, gravity) per call, so variants that differ in those are run
as separate groups; variants that differ only in the ball's force scale, the coil law or the
start states share a call.

A frame's model value is what the camera measures: the mean centre over its exposure
[arrival - latency, arrival - latency + exposure], integrated exactly on the cubic Hermite
interpolant of the simulated positions and velocities at the plant steps (the camera block's
formula, :func:`magman.loop.camera.hermite_integral`). The latency therefore never needs a new
simulation: it only moves where the trajectories are averaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magman.actuation.coils import field_weight
from magman.dynamics import exact as ex
from magman.dynamics.fast import run_fixed_step
from magman.dynamics.system import PackedSystem
from magman.loop.camera import hermite_integral

from .windows import Windows

#: Run the engine's parallel lone-ball kernel (2 threads) instead of the serial one. Off by default:
#: on a shared machine the parallel kernel's threads wait for each other and one call of a few hundred
#: episodes x 4 steps took 3-40x longer than the serial kernel (measured under a load of 10 on 2 cores).
PARALLEL = False


@dataclass(frozen=True)
class Variant:
    """One simulation of every window: a platform (its parameters) and the start states (W, 4)."""

    platform: object
    states: np.ndarray


def simulate_variants(windows: Windows, variants: list[Variant], ticks: int | None = None) -> np.ndarray:
    """Trajectories (V, S, W, 4) of x, y, vx, vy at every plant step (S = ticks * steps + 1) of every window.

    ``ticks`` limits the simulation to the first ticks of the windows (default all).
    """
    ticks = windows.ticks if ticks is None else min(int(ticks), windows.ticks)
    steps, dt = windows.steps, windows.plant_dt
    W = windows.count
    systems = [PackedSystem.build(v.platform, 1, plant="realistic", model="exact") for v in variants]
    envs = [s.env(0.0, None) for s in systems]
    groups: dict[bytes, list[int]] = {}
    for v, env in enumerate(envs):
        groups.setdefault(env.tobytes(), []).append(v)
    out = np.empty((len(variants), ticks * steps + 1, W, 4))
    for members in groups.values():
        system = systems[members[0]]
        E = W * len(members)
        states = np.zeros((E, 1, ex.STATE_SIZE))
        ball = np.empty((E, 1, ex.BALL_SIZE))
        weights = np.empty((ticks, E, windows.currents.shape[2]))
        for slot, v in enumerate(members):
            rows = slice(slot * W, (slot + 1) * W)
            states[rows, 0, :4] = variants[v].states
            ball[rows, 0] = systems[v].ball[0]
            coefficients = variants[v].platform.coils.field_coefficients
            weights[:, rows] = np.swapaxes(field_weight(windows.currents[:, :ticks], coefficients), 0, 1)
        active = np.ones((E, 1), dtype=np.bool_)
        touching = np.zeros((E, 1, 1), dtype=np.bool_)
        trajectory = np.empty((ticks * steps + 1, E, 4))
        trajectory[0] = states[:, 0, :4]
        profiles, bumps, env, coils = system.profiles, system.effects.bumps, envs[members[0]], system.coils
        for j in range(ticks):
            result = run_fixed_step(states, active, touching, j * windows.tick, dt, steps, 1, ball, profiles, bumps,
                                    env, coils, np.ascontiguousarray(weights[j]), record_contact=False,
                                    parallel=PARALLEL)
            trajectory[1 + j * steps: 1 + (j + 1) * steps] = result["states"][1:, :, 0, :4]
        for slot, v in enumerate(members):
            out[v] = trajectory[:, slot * W:(slot + 1) * W]
    return out


def camera_means(windows: Windows, trajectories: np.ndarray, latency: float, frames: np.ndarray | None = None
                 ) -> np.ndarray:
    """The exposure means (..., F, 2) of frames ``frames`` (default all) on trajectories (..., S, W, 4)."""
    frames = np.arange(len(windows.window)) if frames is None else frames
    w = windows.window[frames]
    start = windows.arrival[frames] - latency
    end = start + windows.exposure
    integral = _cumulative(windows, trajectories, w, end) - _cumulative(windows, trajectories, w, start)
    return integral / windows.exposure


def _cumulative(windows: Windows, trajectories: np.ndarray, w: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Integral of the Hermite interpolant of the positions from the window start to tau (..., F, 2)."""
    h = windows.plant_dt
    last = trajectories.shape[-3] - 2
    j = np.clip(np.floor(tau / h).astype(int), 0, last)
    p = trajectories[..., :2]
    v = trajectories[..., 2:]
    # full steps before j: the Hermite integral over a whole step is h (p0 + p1) / 2 + h^2 (v0 - v1) / 12
    whole = h * (p[..., :-1, :, :] + p[..., 1:, :, :]) / 2 + h * h * (v[..., :-1, :, :] - v[..., 1:, :, :]) / 12
    cumulative = np.concatenate([np.zeros_like(whole[..., :1, :, :]), np.cumsum(whole, axis=-3)], axis=-3)
    before = cumulative[..., j, w, :]
    p0, v0 = p[..., j, w, :], v[..., j, w, :]
    p1, v1 = p[..., j + 1, w, :], v[..., j + 1, w, :]
    offset = (tau - j * h)[:, None]
    partial = hermite_integral(0.0, p0, v0, h, p1, v1, 0.0, offset)
    return before + partial
