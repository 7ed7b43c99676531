"""An identification experiment for one ball: informative motion on the flat, kept safe.

A plant parameter is only identifiable from a log that excites it (docs/identification.md):
the drag needs speed, the rolling resistance and the tilt slow free rolling over a wide area, the
force scale strong coil forces, the latency sudden changes of the currents. The controller
cycles through seeded segments of 0.8-2.0 s:

* ``step``: a new target on the flat (up to ``reach`` of the flat radius) held by a position
  regulator; its error steps drive the ball across the flat at up to ~20 cm/s in any direction;
* ``perturb``: the regulator plus a pseudo-random force, a new random vector (up to
  ``perturbation`` N) every 60-250 ms, so the currents jump often;
* ``throw``: a short strong push (0.15-0.25 N for 80-200 ms) towards a random point of the flat,
  then coils off: the ball crosses the flat at 15-30 cm/s;
* ``coast``: coils off while the ball rolls freely (drag, rolling resistance and tilt alone).

Safety overrides every segment: beyond ``safe`` of the flat radius the ball is pulled back to the
centre with the perturbation off, and a coast ends early when the ball leaves the inner region.
"""

from __future__ import annotations

import numpy as np

from .regulation import PositionRegulator, limit_norm

SEGMENTS = ("step", "perturb", "throw", "coast")


class ExcitationController:
    """Seeded excitation of one ball (``update(t, p, v) -> force``); ``reset`` repeats the same sequence."""

    def __init__(self, platform, *, seed: int = 0, reach: float = 0.6, safe: float = 0.8, perturbation: float = 0.08,
                 force_limit: float = 0.25):
        self.flat_radius = platform.surface.flat_radius
        self.reach, self.safe = float(reach), float(safe)
        self.perturbation = float(perturbation)
        self.force_limit = float(force_limit)
        self.seed = int(seed)
        self.regulator = PositionRegulator(platform, (0.0, 0.0))
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.regulator.reset()
        self.regulator.target = np.zeros(2)
        self.segment = "step"
        self.segment_end = 0.0
        self.kick = np.zeros(2)
        self.kick_end = 0.0
        self.segments: list[tuple[float, str]] = []

    def _next_segment(self, t: float) -> None:
        rng = self.rng
        self.segment = SEGMENTS[int(rng.integers(0, len(SEGMENTS)))]
        self.segment_end = t + float(rng.uniform(0.8, 2.0))
        radius = self.reach * self.flat_radius * np.sqrt(rng.random())
        angle = rng.uniform(0.0, 2 * np.pi)
        self.regulator.target = radius * np.array([np.cos(angle), np.sin(angle)])
        self.kick_end = t
        if self.segment == "throw":
            self.throw_force = float(rng.uniform(0.15, 0.25))
            self.kick_end = t + float(rng.uniform(0.08, 0.2))
            self.kick = np.zeros(2)
        self.segments.append((t, self.segment))

    def update(self, t: float, position, velocity) -> np.ndarray:
        p = np.asarray(position, dtype=float)
        if t >= self.segment_end:
            self._next_segment(t)
        rho = float(np.hypot(p[0], p[1]))
        if rho > self.safe * self.flat_radius:
            # back to the centre, no perturbation; the segment restarts from there
            self.regulator.target = np.zeros(2)
            if self.segment in ("coast", "throw"):
                self.segment, self.segment_end = "step", t + 0.5
            return limit_norm(self.regulator.update(t, p, velocity), self.force_limit)
        if self.segment == "throw" and t < self.kick_end:
            if not self.kick.any():
                direction = self.regulator.target - p
                self.kick = self.throw_force * direction / max(float(np.hypot(*direction)), 1e-9)
            return self.kick.copy()
        if self.segment in ("coast", "throw"):
            self.regulator.reset()  # no integral wind-up while the coils are off
            return np.zeros(2)
        force = self.regulator.update(t, p, velocity)
        if self.segment == "perturb":
            if t >= self.kick_end:
                angle = self.rng.uniform(0.0, 2 * np.pi)
                self.kick = self.perturbation * self.rng.random() * np.array([np.cos(angle), np.sin(angle)])
                self.kick_end = t + float(self.rng.uniform(0.06, 0.25))
            force = force + self.kick
        return limit_norm(force, self.force_limit)
