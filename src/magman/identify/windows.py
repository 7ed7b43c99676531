"""Cutting a measured log into windows and estimating the ball's state at each window's start.

A window is a stretch of whole control ticks (``ticks`` of them from ``start`` on) with the coil
currents of those ticks and the camera frames whose exposure lies inside it. Which frames belong
to a window must not change while the latency is being fitted (the residual vector keeps its
length), so a frame is assigned only if its exposure stays inside the window for every latency
within ``latency_margin`` of the nominal one.

The first guess of a window's initial state is a quadratic fitted in time to its first frames
(each frame taken at its exposure middle, arrival - latency + exposure / 2): position and
velocity at the window's start. The model-based estimate refines it (:mod:`.fit`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magman.errors import MagmanError

from .log import MeasuredLog

#: Frames of a window that the quadratic first guess of its start state uses.
GUESS_FRAMES = 6
#: The latency may move this far (s) from the nominal one without frames changing windows.
LATENCY_MARGIN = 0.015


@dataclass
class Windows:
    """The windows of one or several logs, ready to simulate in lock step.

    Per window w: ``currents[w]`` (ticks, K) A; per assigned frame f: ``window[f]``, ``arrival[f]``
    (s after its window's start), ``measured[f]`` (2,) m and ``source[f]`` (log index). Times
    inside a window are relative to its start.
    """

    tick: float
    ticks: int
    steps: int
    exposure: float
    latency: float
    latency_bounds: tuple[float, float]
    start_time: np.ndarray  # (W,) absolute start of each window (s, its log's clock)
    log_index: np.ndarray  # (W,)
    currents: np.ndarray  # (W, ticks, K)
    window: np.ndarray  # (F,)
    arrival: np.ndarray  # (F,)
    measured: np.ndarray  # (F, 2)

    @property
    def count(self) -> int:
        return len(self.start_time)

    @property
    def duration(self) -> float:
        return self.ticks * self.tick

    @property
    def plant_dt(self) -> float:
        return self.tick / self.steps

    def frames_of(self, w: int) -> np.ndarray:
        return np.nonzero(self.window == w)[0]

    def subset(self, keep) -> Windows:
        """The windows ``keep`` (indices or a mask), renumbered."""
        keep = np.arange(self.count)[keep]
        renumber = np.full(self.count, -1)
        renumber[keep] = np.arange(len(keep))
        frames = np.isin(self.window, keep)
        return Windows(self.tick, self.ticks, self.steps, self.exposure, self.latency, self.latency_bounds,
                       self.start_time[keep], self.log_index[keep], self.currents[keep], renumber[self.window[frames]],
                       self.arrival[frames], self.measured[frames])


def cut_windows(logs: list[MeasuredLog], length: float, *, min_frames: int = 6, platform=None,
                latency_margin: float = LATENCY_MARGIN, skip: float = 0.0) -> Windows:
    """Consecutive windows of ``length`` s over every log (at least ``min_frames`` frames each).

    ``platform`` (default the first log's) gives the exposure, the nominal latency and the plant
    rate; every log must have its control period. ``skip`` s at each log's start are left out.
    """
    platform = platform or logs[0].platform
    tick = logs[0].tick
    for log in logs[1:]:
        if abs(log.tick - tick) > 1e-6 * tick:
            raise MagmanError(f"{log.source}: control period {log.tick:.6g} s differs from {tick:.6g} s of "
                              f"{logs[0].source}; identify logs of one control rate together")
    if not (np.isfinite(length) and length > 0):
        raise MagmanError(f"--window = {length}: must be a positive number of seconds")
    ticks = max(1, round(length / tick))
    steps = max(1, round(tick * platform.rates.plant))
    exposure = platform.camera.exposure
    latency = platform.camera.latency
    low, high = max(exposure, latency - latency_margin), latency + latency_margin
    starts, owners, currents, frame_window, frame_arrival, frame_measured = [], [], [], [], [], []
    for index, log in enumerate(logs):
        first = int(np.searchsorted(log.t, log.t[0] + skip - 1e-12))
        for start in range(first, len(log.t) - ticks + 1, ticks):
            t0 = log.t[start]
            t_end = t0 + ticks * tick
            inside = np.nonzero((log.arrival >= t0 + high) & (log.arrival - low + exposure <= t_end))[0]
            if len(inside) < min_frames:
                continue
            w = len(starts)
            starts.append(t0)
            owners.append(index)
            currents.append(log.currents[start:start + ticks])
            frame_window.append(np.full(len(inside), w))
            frame_arrival.append(log.arrival[inside] - t0)
            frame_measured.append(log.positions[inside])
    if not starts:
        raise MagmanError(f"no window of {length:g} s with {min_frames} camera frames in the log(s); "
                          f"logs of {', '.join(f'{log.duration:.3g} s' for log in logs)}")
    return Windows(tick, ticks, steps, exposure, latency, (low, high), np.array(starts), np.array(owners),
                   np.array(currents), np.concatenate(frame_window), np.concatenate(frame_arrival),
                   np.concatenate(frame_measured))


def guess_states(windows: Windows, latency: float | None = None, frames: int = GUESS_FRAMES) -> np.ndarray:
    """(W, 4) first guesses (x, y, vx, vy) at the windows' starts: quadratic in time through the first frames."""
    latency = windows.latency if latency is None else latency
    guess = np.zeros((windows.count, 4))
    for w in range(windows.count):
        index = windows.frames_of(w)[:frames]
        tau = windows.arrival[index] - latency + windows.exposure / 2
        degree = min(2, len(index) - 1)
        for axis in range(2):
            coefficients = np.polyfit(tau, windows.measured[index, axis], degree)
            guess[w, axis] = np.polyval(coefficients, 0.0)
            guess[w, 2 + axis] = np.polyval(np.polyder(coefficients), 0.0) if degree else 0.0
    return guess
