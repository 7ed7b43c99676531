"""PID gain sets in SI (error in m, output in N) and the thesis's set (thesis Tab. 5.1).

The thesis tunes with the error in coil pitches: K_P = 0.065 N/pitch, K_I = 0.025 N/(pitch s),
K_D = 0.015 N s/pitch, N = 30 1/s, |F| <= 0.2 N, for the 110 g ball; for a lighter ball it scales
the controller output by the mass ratio (thesis eq. 5.10). In SI, K_SI = K_pitch / d_c.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .pid import PID

#: Thesis Tab. 5.1 in its own units (error in coil pitches, output in N) and its ball mass.
THESIS_KP_PITCH = 0.065
THESIS_KI_PITCH = 0.025
THESIS_KD_PITCH = 0.015
THESIS_DERIVATIVE_FILTER = 30.0
THESIS_OUTPUT_LIMIT = 0.2
THESIS_BALL_MASS = 0.110


@dataclass(frozen=True)
class PIDGains:
    """One axis's PID gains in SI.

    Attributes
    ----------
    kp : float
        N/m.
    ki : float
        N/(m s).
    kd : float
        N s/m.
    derivative_filter : float
        N (1/s).
    output_limit : float or None
        |F| <= output_limit per axis (N).
    """

    kp: float
    ki: float
    kd: float
    derivative_filter: float = THESIS_DERIVATIVE_FILTER
    output_limit: float | None = THESIS_OUTPUT_LIMIT

    @classmethod
    def thesis(cls, platform=None, ball_index: int = 0) -> PIDGains:
        """Thesis Tab. 5.1 in SI (pitch from the platform, default 25 mm), scaled by m / 110 g."""
        pitch = 0.025 if platform is None else platform.coils.pitch
        scale = 1.0 if platform is None else platform.balls[ball_index].mass / THESIS_BALL_MASS
        return cls(
            kp=scale * THESIS_KP_PITCH / pitch,
            ki=scale * THESIS_KI_PITCH / pitch,
            kd=scale * THESIS_KD_PITCH / pitch,
            output_limit=THESIS_OUTPUT_LIMIT * scale,
        )

    @classmethod
    def from_bandwidth(
        cls,
        inertance: float,
        bandwidth: float,
        damping: float = 0.8,
        integral_ratio: float = 0.2,
        derivative_filter: float = 60.0,
        output_limit: float | None = 0.3,
        drag: float = 0.0,
    ) -> PIDGains:
        """Gains that make M s^2 + (b + K_D) s + K_P have natural frequency ``bandwidth`` (rad/s).

        K_P = M w^2, K_D = 2 zeta w M - b, K_I = integral_ratio w K_P (slow integral).
        """
        kp = inertance * bandwidth**2
        kd = max(2.0 * damping * bandwidth * inertance - drag, 0.0)
        return cls(kp, integral_ratio * bandwidth * kp, kd, derivative_filter, output_limit)

    @classmethod
    def cross_axis(cls, platform, ball_index: int = 0) -> PIDGains:
        """Default cross-axis gains of the oscillation tasks: bandwidth 8 rad/s, damping 0.9.

        Stiffer than the thesis's set (about 4 rad/s): measured in the closed loop with the
        realistic plant, the cross-axis RMS drops from 1.1 mm to about 0.7 mm.
        """
        ball = platform.balls[ball_index]
        return cls.from_bandwidth((1.0 + ball.inertia_factor) * ball.mass, 8.0, damping=0.9)

    @classmethod
    def tracking(cls, platform, ball_index: int = 0) -> PIDGains:
        """Default gains of the path tracker: bandwidth ``[controller] tracking_bandwidth`` (10 rad/s), damping 0.8.

        Measured in the closed loop (realistic plant, 30 mm circle): RMS 2.0 mm at 6 rad/s,
        0.9 mm at 10 rad/s, still 1.5 mm with one extra frame of camera latency.
        """
        ball = platform.balls[ball_index]
        return cls.from_bandwidth((1.0 + ball.inertia_factor) * ball.mass, platform.controller.tracking_bandwidth,
                                  damping=0.8)

    def scaled(self, factor: float) -> PIDGains:
        """All gains and the limit times ``factor`` (e.g. a mass ratio)."""
        limit = None if self.output_limit is None else self.output_limit * factor
        return replace(self, kp=self.kp * factor, ki=self.ki * factor, kd=self.kd * factor, output_limit=limit)

    def make(self, period: float, method: str = "backward") -> PID:
        """A :class:`PID` with these gains at ``period``."""
        return PID(self.kp, self.ki, self.kd, period, self.derivative_filter, self.output_limit, method)
