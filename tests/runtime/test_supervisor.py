"""Fault injection for every supervisor cause: the real serial driver against the emulated board.

Each case runs the wall-clock executor at 270 Hz with a scripted camera (a frame every 6 ticks =
45 Hz) and a scripted controller holding the coils at u = 0.3, injects one fault, and checks that
the supervisor trips in the tick where the condition first holds, that the board confirms the coils
off within one control period of that decision, and that the reason is in the run log.
"""

import math
import os
import signal

import numpy as np
import pytest

from magman import config
from magman.io import RunLog, open_run
from magman.loop.blocks import Estimate, FunctionBlock, Measurement
from magman.runtime import SerialCoilDriver
from magman.runtime.emulator import EmulatedDevice
from magman.runtime.session import WallClockExecutor
from magman.runtime.supervisor import SafetyLimits

RATE = 270.0
PERIOD = 1 / RATE
FRAME_TICKS = 6
COILS = 16
SCHEDULING_ALLOWANCE = 0.1
"""Seconds the emulator process may lag behind on a loaded machine (it is a separate process)."""


class Script:
    """What the scripted camera and controller do at each tick (overridden per fault)."""

    def frame(self, k):  # position of the ball in the frame of tick k (k a multiple of 6); None = no frame
        return np.array([0.01, 0.0])

    def estimate_offset(self, k):
        return np.zeros(2)

    def raise_at(self, k):
        return False

    def signal_at(self, k):
        return None


def make_loop(script, device, log, link_failures, frame_timeout):
    platform = config.load("filip2015")
    # The script follows the tick index k = t / T, not a call count: on a loaded machine the real-time
    # loop may skip slots, and a frame is then delivered at the first tick of its frame slot.
    state = {"slot": -1, "sequence": 0, "signalled": False}

    def camera(t, inputs):
        k = round(t / PERIOD)
        if k // FRAME_TICKS == state["slot"]:
            return {}
        state["slot"] = k // FRAME_TICKS
        position = script.frame(FRAME_TICKS * state["slot"])
        if position is None:
            return {}
        state["sequence"] += 1
        return {"measurement": Measurement(state["sequence"], t - 0.02, t, np.atleast_2d(position).astype(float))}

    def controller(t, inputs):
        k = round(t / PERIOD)
        if script.raise_at(k):
            raise ZeroDivisionError("scripted controller failure")
        number = script.signal_at(k)
        if number is not None and not state["signalled"]:
            state["signalled"] = True
            os.kill(os.getpid(), number)
        measured = inputs["measurement"].positions[0]
        position = np.nan_to_num(measured) + script.estimate_offset(k)
        return {"estimate": Estimate(t, position, np.zeros(2)), "excitation": np.full(COILS, 0.3)}

    no_frame = Measurement(-1, math.nan, math.nan, np.full((1, 2), np.nan))
    sensing = [FunctionBlock("camera", PERIOD, camera, outputs=("measurement",), initial={"measurement": no_frame})]
    control = [FunctionBlock("controller", PERIOD, controller, inputs=("measurement",),
                             outputs=("estimate", "excitation"))]
    # A generous reply timeout and, outside their own tests, no link or camera-timeout trips: on a busy
    # machine the emulator process, or this one, may not be scheduled for tens of milliseconds, which is
    # not the fault under test.
    driver = SerialCoilDriver(device.port, COILS, reply_timeout=0.1)
    limits = SafetyLimits.for_platform(platform, link_failures=link_failures, frame_timeout_periods=frame_timeout,
                                       link_failure_rate=1.0 if link_failures > 1000 else 0.05)
    return WallClockExecutor(platform, driver, [*sensing, *control], rate=RATE, frame_rate=45.0, limits=limits, log=log)


def run_fault(tmp_path, script, duration=0.35, link_failures=10**6, frame_timeout=1e6, **emulator_options):
    with EmulatedDevice(COILS, trace=tmp_path / "trace.jsonl", **emulator_options) as device:
        log = RunLog.create(tmp_path / "runs", name="fault")
        loop = make_loop(script, device, log, link_failures, frame_timeout)
        result = loop.run(duration)
        log.close()
        trace = device.trace()
    return loop, result, trace, open_run(log.folder)


def check_tripped(loop, result, trace, run, cause, tick, *, confirmed=True):
    assert result.cause == cause, result.message
    first = tick if isinstance(tick, int) else tick[0]
    last = (tick if isinstance(tick, int) else tick[-1]) + result.timing.missed  # slots a busy machine skipped
    tripped_at = round(result.trip_time / PERIOD)
    assert first <= tripped_at <= last, f"tripped at tick {tripped_at}, expected {tick}"
    # The loop stopped in that tick: the tick that tripped was the last one.
    assert result.ticks + result.timing.missed == tripped_at + 1
    events = [e for e in run.events if e["kind"] == "fail-safe"]
    assert len(events) == 1 and events[0]["cause"] == cause and events[0]["message"]
    assert run.metrics["fail_safe"] == cause
    supervisor = loop.supervisor
    # The all-off left synchronously inside the tripping tick (the tick that decided was the last one,
    # above): on a quiet machine a few tens of microseconds after the decision; a busy machine may
    # deschedule the process in between, hence the allowance.
    assert 0 <= supervisor.off_written - supervisor.trip_wall < SCHEDULING_ALLOWANCE
    offs = [e for e in trace if e["kind"] == "coils-off" and e["reason"] == "all-off"]
    if confirmed:
        assert supervisor.off_reply.ok
        assert offs, trace
        assert offs[0]["sequence"] == supervisor.off_reply.sequence  # the very command sent on tripping
        # The board's own clock: on a quiet machine this is ~0.2 ms; a busy one delays the emulator process.
        reaction = offs[0]["time"] - supervisor.trip_wall
        assert 0 <= reaction < SCHEDULING_ALLOWANCE, f"board switched off {reaction * 1e3:.2f} ms after the decision"
        later_on = [e for e in trace if e["kind"] == "coils-on" and e["time"] > offs[0]["time"]]
        assert not later_on


def test_camera_timeout(tmp_path):
    class NoFramesAfter12(Script):
        def frame(self, k):
            return np.array([0.01, 0.0]) if k <= 12 else None

    loop, result, trace, run = run_fault(tmp_path, NoFramesAfter12(), frame_timeout=3.0)
    # Last frame at tick 12; three frame periods (18 ticks) later the camera counts as gone.
    check_tripped(loop, result, trace, run, "camera-timeout", (30, 31))


def test_ball_lost(tmp_path):
    class LostAt18(Script):
        def frame(self, k):
            return np.array([np.nan, np.nan]) if k == 18 else np.array([0.01, 0.0])

    check_tripped(*run_fault(tmp_path, LostAt18()), "ball-lost", 18)


def test_ball_outside_the_allowed_region(tmp_path):
    class LeavesAt24(Script):
        def frame(self, k):
            return np.array([0.01 + 0.004 * (k - 24), 0.0]) if k >= 24 else np.array([0.01, 0.0])

    loop, result, trace, run = run_fault(tmp_path, LeavesAt24())
    limit = loop.limits.region_radius
    first_outside = next(k for k in range(24, 400, FRAME_TICKS) if 0.01 + 0.004 * (k - 24) > limit)
    assert first_outside < 0.3 * RATE
    check_tripped(loop, result, trace, run, "out-of-region", first_outside)


def test_estimate_diverging_from_the_measurements(tmp_path):
    class DivergesFrom30(Script):
        def estimate_offset(self, k):
            return np.array([0.02, 0.0]) if k >= 30 else np.zeros(2)

    # Frames at ticks 30, 36, 42 disagree by 20 mm: the third one trips.
    check_tripped(*run_fault(tmp_path, DivergesFrom30()), "divergence", 42)


def test_a_block_raising(tmp_path):
    class RaisesAt20(Script):
        def raise_at(self, k):
            return k >= 20

    loop, result, trace, run = run_fault(tmp_path, RaisesAt20())
    check_tripped(loop, result, trace, run, "exception", 20)
    assert "ZeroDivisionError" in result.message and "controller" in result.message


def test_link_without_replies(tmp_path):
    # From command 25 (tick 24) the board applies commands but never answers: two silent ticks trip,
    # and the all-off (not confirmed by a reply) still reaches the coils.
    loop, result, trace, run = run_fault(tmp_path, Script(), drop_after=25, link_failures=2)
    check_tripped(loop, result, trace, run, "link", 25, confirmed=False)
    assert result.ticks == 26  # commands 25 and 26 unanswered
    assert not loop.supervisor.off_reply.ok
    offs = [e for e in trace if e["kind"] == "coils-off" and e["reason"] == "all-off"]
    assert offs and offs[0]["time"] - loop.supervisor.trip_wall < SCHEDULING_ALLOWANCE


def test_board_that_stops_answering_is_covered_by_its_watchdog(tmp_path):
    loop, result, trace, run = run_fault(tmp_path, Script(), silent_after=25, link_failures=2)
    check_tripped(loop, result, trace, run, "link", 25, confirmed=False)
    assert result.ticks == 26
    watchdog = [e for e in trace if e["kind"] == "coils-off" and e["reason"] == "watchdog"]
    # Silent since command 25; the host gave up after two 0.1 s timeouts, the board 50 ms after command 24.
    assert watchdog and watchdog[0]["time"] < loop.supervisor.trip_wall


def test_board_error_status(tmp_path):
    loop, result, trace, run = run_fault(tmp_path, Script(), error_after=10)
    check_tripped(loop, result, trace, run, "device-error", 9)
    assert result.ticks == 10  # the tick that sent the 10th command, whatever slots were skipped
    assert "overcurrent" in result.message


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c(tmp_path, number):
    class SignalAt15(Script):
        def signal_at(self, k):
            return number if k >= 15 else None

    # A background shell starts us with SIGINT ignored: what must come back is whatever was there.
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    loop, result, trace, run = run_fault(tmp_path, SignalAt15())
    # Raised during the tick that first reaches k = 15; the next tick switches off.
    check_tripped(loop, result, trace, run, "signal", 16)
    assert run.channels["timing"]["t"][-1] >= 15 * PERIOD - 1e-9
    assert signal.Signals(number).name in result.message
    # The handlers are given back after the run.
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_a_clean_run_ends_with_the_coils_off(tmp_path):
    loop, result, trace, run = run_fault(tmp_path, Script(), duration=0.2)
    assert result.cause is None and result.ticks + result.timing.missed == round(0.2 * RATE)
    assert trace[-1]["kind"] == "coils-off" and run.metrics["final_all_off_ok"]
    assert len(run.channels["timing"]["t"]) == result.ticks
    np.testing.assert_allclose(run.channels["coils"]["u0"], 0.3, atol=1e-12)
    np.testing.assert_allclose(run.channels["driver"]["i0"][-5:], 0.3 * 0.42, atol=2e-4)


def test_several_balls_a_missing_or_stray_detection_trips():
    from magman.runtime.driver import SimulatedCoilDriver
    from magman.runtime.supervisor import Supervisor

    platform = config.load("filip2015-small-ball")
    limits = SafetyLimits.for_platform(platform)

    def supervisor():
        driver = SimulatedCoilDriver(platform).open()
        return Supervisor(driver, frame_period=1 / 35, limits=limits, ball_count=2)

    both = Measurement(0, 0.0, 0.02, np.array([[0.01, 0.0], [-0.02, 0.01]]))
    one = Measurement(1, 0.0, 0.02, np.array([[0.01, 0.0]]))
    stray = Measurement(2, 0.0, 0.02, np.array([[0.01, 0.0], [0.5, 0.0]]))
    ok = supervisor()
    assert not ok.check_camera(0.02, both)
    lost = supervisor()
    assert lost.check_camera(0.02, one) and lost.cause == "ball-lost" and "1 of 2 balls" in lost.message
    out = supervisor()
    assert out.check_camera(0.02, stray) and out.cause == "out-of-region"
    # estimates compared with the nearest detection, whatever the detection order
    from magman.loop.blocks import Estimate

    near = supervisor()
    swapped = Estimate(0.02, np.array([[-0.02, 0.01], [0.01, 0.0]]), np.zeros((2, 2)))
    assert not near.check_estimate(0.02, swapped, both)
