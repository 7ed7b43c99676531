"""Fail-safe supervisor: switch every coil off, at once, when the loop can no longer be trusted.

A steel ball under a live coil array is pulled towards the nearest energized coil and can be flung off
the rim; a stale command is never safe. The supervisor is consulted at every control tick and trips,
sending ``all_off`` to the driver in the same tick (so within one control period) and logging the
reason, on any of:

=================  ==========================================================================
cause              condition
=================  ==========================================================================
camera-timeout     no camera frame for ``frame_timeout_periods`` (3) frame periods
ball-lost          ``lost_frames`` (1) consecutive frames without the controlled ball
out-of-region      measured ball centre farther than ``region_radius`` from the axis
divergence         estimate (propagated back to the frame time) farther than ``divergence``
                   (10 mm) from the measurement for ``divergence_frames`` (3) frames, or NaN
exception          any block raised
link               ``link_failures`` (2) consecutive commands without a valid reply, more than
                   ``link_failure_rate`` (5 %) of the last ``link_window`` (100) commands without
                   one (a degraded link that fails every other reply), or the port failed
device-error       the board reported an error status bit (overcurrent, temperature, ...)
signal             SIGINT (Ctrl-C) or SIGTERM
=================  ==========================================================================

The limits themselves are bounded (:meth:`SafetyLimits.checked`, used by ``magman run``) so that none
can switch a check off or leave the supervisor blind for long: the region at most the reach of the
ball centre on the bowl (a larger one never trips), the camera timeout at most
``MAX_FRAME_TIMEOUT_PERIODS`` (5) frame periods with a real camera, the serial reply timeout at most
one control period (with two consecutive failures tripping, the supervisor is blind for at most two
control periods against a hung board).

Link health: every failed reply is counted by kind (timeout, CRC error, late reply, device status) in
``link_counts`` and logged as a ``link-fault`` event (the first ``LINK_EVENTS`` of them, then one in a
hundred), so a degraded link shows in the run's metrics and events, not only when it trips.

Every exit path also ends with the coils off: the session's ``try/finally``, the ``atexit`` hook
registered by :meth:`install`, and, if the host dies outright, the board's own 50 ms watchdog.
"""

from __future__ import annotations

import atexit
import math
import signal
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

from .protocol import STATUS_ERROR_MASK, describe_status

MIN_REGION = 0.001
"""Smallest allowed region radius (m)."""
MAX_FRAME_TIMEOUT_PERIODS = 5.0
"""Longest camera timeout with a real camera, in frame periods (111 ms at 45 Hz)."""
LINK_EVENTS = 20
"""Link faults logged one by one; after these, one event in a hundred (the counts are complete)."""
LINK_FAULT_KINDS = ("timeout", "crc", "late", "status", "other")

CAUSES = ("camera-timeout", "ball-lost", "out-of-region", "divergence", "exception", "link", "device-error",
          "signal")


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the supervisor (see the module docstring)."""

    frame_timeout_periods: float = 3.0
    lost_frames: int = 1
    region_radius: float | None = None
    """Largest allowed distance of the ball centre from the axis (m); None = no region check."""
    divergence: float = 0.01
    divergence_frames: int = 3
    link_failures: int = 2
    link_failure_rate: float = 0.05
    """Largest share of the last ``link_window`` commands that may go without a valid reply."""
    link_window: int = 100

    @classmethod
    def checked(cls, platform: Any, *, region: float | None = None, frame_timeout: float = 3.0,
                reply_timeout: float | None = None, link_failure_rate: float = 0.05, real_camera: bool = True,
                hardware: bool = True) -> SafetyLimits:
        """Limits for ``platform`` from the command line's values, refused (one line naming the option) when
        one would switch a check off or blind the supervisor.

        ``region`` (m, default 0.98 of the reach) in [1 mm, the reach of the ball centre on this bowl];
        ``frame_timeout`` (camera periods) in [1, 5] with a real camera (``real_camera``); ``reply_timeout``
        (s) at most one control period with a serial board (``hardware``). A simulated side has nothing
        to protect, so there the wide ranges of the command line stand (a busy test machine may need them).
        """
        from magman.errors import MagmanError
        from magman.geometry.profiles import centre_profile

        reach = float(centre_profile(platform.surface, platform.ball.radius).rho_max)
        control_period = 1.0 / float(platform.rates.control)
        if region is not None and not MIN_REGION <= region <= reach:
            raise MagmanError(f"--region = {region:g}: must be in [{MIN_REGION:g}, {reach:.4g}] m: the ball centre "
                              f"reaches {reach * 1e3:.1f} mm from the axis on this bowl, a larger region never trips")
        if real_camera and not 1.0 <= frame_timeout <= MAX_FRAME_TIMEOUT_PERIODS:
            frame_period = 1.0 / float(platform.camera.rate)
            longest = MAX_FRAME_TIMEOUT_PERIODS * frame_period * 1e3
            raise MagmanError(f"--frame-timeout = {frame_timeout:g}: must be in [1, {MAX_FRAME_TIMEOUT_PERIODS:g}] "
                              f"camera periods with a real camera (at most {longest:.0f} ms at "
                              f"{platform.camera.rate:g} Hz without seeing the ball)")
        if hardware and reply_timeout is not None and not 0 < reply_timeout <= control_period * (1 + 1e-9):
            raise MagmanError(f"--reply-timeout = {reply_timeout:g}: must be in (0, {control_period:.4g}] s, at most "
                              f"one control period at {platform.rates.control:g} Hz (two missed replies in a row then "
                              "trip within two periods); a slower board needs a lower --rate")
        if not 0 < link_failure_rate <= 1:
            raise MagmanError(f"--link-failure-limit = {link_failure_rate:g}: must be in (0, 1]")
        limits = cls.for_platform(platform, frame_timeout_periods=frame_timeout, link_failure_rate=link_failure_rate)
        return limits if region is None else replace(limits, region_radius=float(region))

    @classmethod
    def for_platform(cls, platform: Any, *, margin: float = 0.98, **changes: Any) -> SafetyLimits:
        """Limits with the region set to ``margin`` times the reach of the ball centre on the surface."""
        from magman.geometry.profiles import centre_profile

        reach = centre_profile(platform.surface, platform.ball.radius).rho_max
        return cls(**{"region_radius": margin * float(reach), **changes})


def _point(positions: Any, ball: int) -> tuple[float, float]:
    """(x, y) of one ball in a (B, 2) array of measured positions, as floats."""
    row = positions[ball]
    return float(row[0]), float(row[1])


class Supervisor:
    """Watches the loop's signals and trips the coils off (see the module docstring).

    Parameters
    ----------
    driver : the :class:`~magman.runtime.driver.CoilDriver` to switch off.
    frame_period : camera frame period (s).
    limits : :class:`SafetyLimits`.
    log : a :class:`magman.io.RunLog` for the ``fail-safe`` event (optional).
    on_trip : called after tripping (e.g. the real-time loop's ``stop``).
    ball : index of the controlled ball in the measurements.

    Attributes: ``tripped``, ``cause``, ``message``, ``trip_time`` (loop time), ``trip_wall``
    (``time.monotonic()`` when tripping), ``off_reply`` (the driver's answer to the all-off),
    ``off_latency`` (wall seconds from entering :meth:`trip` to that answer), ``off_written``
    (``time.monotonic()`` when a serial driver had written the all-off command).
    """

    def __init__(self, driver: Any, *, frame_period: float, limits: SafetyLimits | None = None, log: Any = None,
                 on_trip: Callable[[], None] | None = None, ball: int = 0, ball_count: int = 1):
        self.driver = driver
        self.frame_period = float(frame_period)
        self.limits = limits or SafetyLimits()
        self.log = log
        self.on_trip = on_trip
        self.ball = int(ball)
        self.ball_count = int(ball_count)
        self.tripped = False
        self.cause: str | None = None
        self.message = ""
        self.trip_time = math.nan
        self.trip_wall = math.nan
        self.off_reply: Any = None
        self.off_latency = math.nan
        self.off_written = math.nan
        self._last_frame = 0.0
        self._lost = 0
        self._diverged = 0
        self._link_failures = 0
        window = max(1, int(self.limits.link_window))
        self._link_outcomes = bytearray(window)
        self._link_recent = 0
        self._link_sent = 0
        self.link_counts: dict[str, int] = {"commands": 0, "failures": 0, **{kind: 0 for kind in LINK_FAULT_KINDS}}
        """Commands checked and failed replies by kind (``crc``: rejected frames counted by the driver)."""
        self._estimate_started = False
        self._pending_signal: str | None = None
        self._previous_handlers: dict[int, Any] = {}
        self._installed = False

    # -- life cycle -----------------------------------------------------------------------------------
    def start(self, t: float) -> None:
        """The loop starts at loop time ``t``: the camera timeout counts from here."""
        self._last_frame = t

    def install(self) -> Supervisor:
        """Take over SIGINT and SIGTERM (they trip the supervisor at the next tick) and register atexit."""
        if self._installed:
            return self
        for number in (signal.SIGINT, signal.SIGTERM):
            try:
                previous = signal.signal(number, self._on_signal)
            except ValueError:  # not the main thread: signals stay with the caller
                continue
            self._previous_handlers[number] = previous
            held = getattr(previous, "pending", None)  # a caller's handler that held a signal back for us
            if held is not None and self._pending_signal is None:
                self._pending_signal = signal.Signals(held).name
        atexit.register(self._at_exit)
        self._installed = True
        return self

    def uninstall(self) -> None:
        """Give the signals back (the atexit hook stays harmless: all_off is idempotent)."""
        for number, handler in self._previous_handlers.items():
            signal.signal(number, handler)
        self._previous_handlers.clear()
        if self._installed:
            atexit.unregister(self._at_exit)
        self._installed = False

    def _on_signal(self, number: int, frame: Any) -> None:
        if self._pending_signal is not None and number == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: the loop is stuck, leave through the finally blocks
        self._pending_signal = signal.Signals(number).name

    def _at_exit(self) -> None:
        try:
            self.driver.all_off()
        except Exception:
            pass

    # -- the checks, called by the loop every tick ------------------------------------------------------
    def check_signals(self, t: float) -> bool:
        """Trip if SIGINT/SIGTERM arrived. Returns ``tripped``."""
        if self._pending_signal is not None and not self.tripped:
            self.trip(t, "signal", f"{self._pending_signal} received")
        return self.tripped

    def check_camera(self, t: float, measurement: Any) -> bool:
        """``measurement``: the frame that arrived at this tick (``.positions`` (N, 2)), or None.

        With one ball its row is the ball; with several the rows are detections in any order: a frame
        that shows fewer than ``ball_count`` balls counts as a lost frame, and every detection must be
        inside the region.
        """
        if self.tripped:
            return True
        limits = self.limits
        if measurement is None:
            silence = t - self._last_frame
            if silence > limits.frame_timeout_periods * self.frame_period:
                self.trip(t, "camera-timeout", f"no camera frame for {silence * 1e3:.1f} ms "
                          f"({silence / self.frame_period:.1f} frame periods)")
            return self.tripped
        self._last_frame = t
        positions = measurement.positions
        rows = (self.ball,) if self.ball_count == 1 else range(len(positions))
        found, farthest = 0, 0.0
        for row in rows:
            if row >= len(positions):
                continue
            x, y = _point(positions, row)  # floats: no array made in the tick
            if math.isfinite(x) and math.isfinite(y):
                found += 1
                farthest = max(farthest, math.hypot(x, y))
        if found < self.ball_count:
            self._lost += 1
            if self._lost >= limits.lost_frames:
                what = (f"ball {self.ball}" if self.ball_count == 1
                        else f"{self.ball_count - found} of {self.ball_count} balls")
                self.trip(t, "ball-lost", f"{what} not found in {self._lost} frame(s)")
            return self.tripped
        self._lost = 0
        if limits.region_radius is not None and farthest > limits.region_radius:
            which = f"ball {self.ball}" if self.ball_count == 1 else "a ball"
            self.trip(t, "out-of-region", f"{which} at {farthest * 1e3:.1f} mm from the axis "
                      f"(allowed {limits.region_radius * 1e3:.1f} mm)")
        return self.tripped

    def check_estimate(self, t: float, estimate: Any, measurement: Any) -> bool:
        """Compare the estimate (``.positions``, ``.velocities`` at ``t``) with a fresh measurement.

        Each ball's estimate is taken back to the frame's time, p - v (t - t_frame), before comparing: the
        camera is ~26 ms late, a moving ball is legitimately that far ahead of its picture. With several
        balls a ball is compared with the nearest detection.
        """
        if self.tripped or measurement is None:
            return self.tripped
        positions = measurement.positions
        age = t - float(measurement.time) if math.isfinite(float(measurement.time)) else 0.0
        worst = 0.0
        for ball in range(estimate.positions.shape[0]):
            px, py = float(estimate.positions[ball, 0]), float(estimate.positions[ball, 1])
            vx, vy = float(estimate.velocities[ball, 0]), float(estimate.velocities[ball, 1])
            if not all(math.isfinite(value) for value in (px, py, vx, vy)):
                if self._estimate_started:
                    self.trip(t, "divergence", "estimate is not finite")
                return self.tripped
            nearest = math.inf
            rows = (self.ball,) if self.ball_count == 1 else range(len(positions))
            for row in rows:
                if row >= len(positions):
                    continue
                mx, my = _point(positions, row)
                if math.isfinite(mx) and math.isfinite(my):
                    nearest = min(nearest, math.hypot(px - vx * age - mx, py - vy * age - my))
            if not math.isfinite(nearest):
                return False
            worst = max(worst, nearest)
        self._estimate_started = True
        if worst > self.limits.divergence:
            self._diverged += 1
            if self._diverged >= self.limits.divergence_frames:
                self.trip(t, "divergence", f"estimate {worst * 1e3:.1f} mm from the measurement for "
                          f"{self._diverged} frames (allowed {self.limits.divergence * 1e3:.1f} mm)")
        else:
            self._diverged = 0
        return self.tripped

    def check_reply(self, t: float, reply: Any) -> bool:
        """Check the driver's answer to this tick's command; count it in the link's health."""
        if self.tripped:
            return True
        failed = not reply.ok
        self._count_link(t, reply, failed)
        if reply.status >= 0 and reply.status & STATUS_ERROR_MASK:
            self.trip(t, "device-error", f"coil driver reports {describe_status(reply.status)}")
        elif failed:
            self._link_failures += 1
            limits = self.limits
            window = len(self._link_outcomes)
            if self._link_failures >= limits.link_failures:
                self.trip(t, "link", f"coil driver: {reply.error or 'no valid reply'} "
                          f"({self._link_failures} in a row)")
            elif self._link_recent > limits.link_failure_rate * window:
                self.trip(t, "link", f"coil driver: {self._link_recent} of the last {min(self._link_sent, window)} "
                          f"commands without a valid reply (allowed {limits.link_failure_rate:.0%} of {window}); "
                          f"latest: {reply.error or 'no valid reply'}")
        else:
            self._link_failures = 0
        return self.tripped

    def _count_link(self, t: float, reply: Any, failed: bool) -> None:
        counts = self.link_counts
        outcomes = self._link_outcomes
        slot = self._link_sent % len(outcomes)
        self._link_recent += int(failed) - outcomes[slot]
        outcomes[slot] = int(failed)
        self._link_sent += 1
        counts["commands"] += 1
        if not failed:
            return
        counts["failures"] += 1
        error = reply.error or ""
        kind = ("timeout" if error.startswith("timeout") else "status" if error.startswith("status")
                else "other")
        counts[kind] += 1
        failures = counts["failures"]
        if self.log is not None and (failures <= LINK_EVENTS or failures % 100 == 0):
            seen_by_driver = getattr(self.driver, "link_counts", dict)()
            self.log.event(t, "link-fault", error or "no valid reply", fault=kind, failures=failures,
                           commands=counts["commands"], **seen_by_driver)

    def link_metrics(self, driver_counts: dict[str, int] | None = None) -> dict[str, Any]:
        """The link's health for the run's metrics: counts, and the share of commands that failed."""
        counts = dict(self.link_counts)
        for key, value in (driver_counts or {}).items():
            counts[key] = value  # the driver sees CRC errors and late replies the supervisor cannot
        commands = counts["commands"]
        metrics: dict[str, Any] = {f"link_{key}": value for key, value in counts.items()}
        metrics["link_failure_share"] = counts["failures"] / commands if commands else 0.0
        return metrics

    def check_exception(self, t: float, where: str, error: BaseException) -> bool:
        """A block raised: trip (the loop then ends)."""
        cause = "link" if type(error).__name__ == "LinkError" else "exception"
        self.trip(t, cause, f"{where}: {type(error).__name__}: {error}")
        return True

    # -- tripping -----------------------------------------------------------------------------------------
    def trip(self, t: float, cause: str, message: str) -> None:
        """Switch the coils off now, log why, and call ``on_trip``. Only the first trip counts."""
        if self.tripped:
            return
        entered = time.monotonic()
        self.tripped = True
        self.cause = cause
        self.message = message
        self.trip_time = t
        self.trip_wall = entered
        try:
            self.off_reply = self.driver.all_off()
        except Exception as error:  # the board's watchdog is the last line of defence
            self.off_reply = None
            message = f"{message}; all-off failed: {error}"
        self.off_latency = time.monotonic() - entered
        self.off_written = getattr(self.driver, "last_write", math.nan)
        if self.log is not None:
            self.log.event(t, "fail-safe", message, cause=cause,
                           coils_off_confirmed=bool(getattr(self.off_reply, "ok", False)),
                           off_latency=self.off_latency)
        if self.on_trip is not None:
            self.on_trip()
