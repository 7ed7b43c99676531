"""Two balls exchange their positions without touching: a half turn about their midpoint.

The task controller of the ``swap`` scenario (thesis §5.7 leaves the exchange of two balls
undone). The pair barrier of the allocation (``magman.control.barrier``) guards the pass; the
path itself keeps the balls apart so that the barrier stays idle on a clean run.
"""

from __future__ import annotations

import numpy as np


class SwapController:
    """Both balls turn half a circle about their midpoint, moving apart on the way.

    The turn angle follows a minimum-jerk profile over ``duration``; the radius of the turn grows
    from half the start distance to ``radius`` at mid-turn and shrinks back (a sin^2 bulge), so
    the balls pass each other with room to spare for tracking errors instead of grazing the
    barrier. Tracking: F = M (a_ref + k_p e + k_d edot) + b v, the reference's velocity and
    acceleration by central differences of the (smooth) path.
    """

    def __init__(self, platform, start: np.ndarray, *, t_start: float = 0.5, duration: float = 5.0,
                 radius: float = 0.025, stiffness: float = 30.0, damping: float = 11.0, force_limit: float = 0.2):
        self.start = np.asarray(start, dtype=float)
        self.mid = self.start.mean(axis=0)
        self.offset = self.start - self.mid  # (2, 2): +r and -r
        self.r0 = float(np.linalg.norm(self.offset[0]))
        self.radius = max(float(radius), self.r0)
        self.t_start, self.duration = t_start, duration
        self.stiffness, self.damping = stiffness, damping
        balls = platform.balls
        self.inertance = np.array([(1 + b.inertia_factor) * b.mass for b in balls])
        self.force_limit = force_limit * np.array([b.mass for b in balls]) / 0.110
        self.drag = platform.plant.viscous_drag

    def position(self, t: float) -> np.ndarray:
        """Reference positions (2, 2) at time t."""
        tau = min(max((t - self.t_start) / self.duration, 0.0), 1.0)
        angle = np.pi * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        grow = 1.0 + (self.radius / max(self.r0, 1e-9) - 1.0) * np.sin(np.pi * tau) ** 2
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        return self.mid + grow * (self.offset @ rot.T)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = 1e-3
        p, before, after = self.position(t), self.position(t - h), self.position(t + h)
        return p, (after - before) / (2 * h), (after - 2 * p + before) / h**2

    def update(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        p_ref, v_ref, a_ref = self.reference(t)
        acc = a_ref + self.stiffness * (p_ref - positions) + self.damping * (v_ref - velocities)
        force = self.inertance[:, None] * acc + self.drag * velocities
        norm = np.linalg.norm(force, axis=1)
        return force * np.minimum(1.0, self.force_limit / np.maximum(norm, 1e-12))[:, None]

    ball_count = 2

    def reset(self) -> None:
        """Stateless: the reference is a function of time."""
