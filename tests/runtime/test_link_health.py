"""Serial link health: failed replies counted by kind, a failure-rate trip, bounded supervisor limits, and a
receiver that never holds a short valid frame behind a truncated long one. Against the real emulator on a pty."""

import json
import time

import numpy as np
import pytest

from magman import config
from magman.cli.main import main
from magman.errors import MagmanError
from magman.io import open_run
from magman.runtime import SerialCoilDriver
from magman.runtime.driver import DriverReply
from magman.runtime.emulator import EmulatedDevice
from magman.runtime.protocol import MagmanProtocol
from magman.runtime.supervisor import SafetyLimits, Supervisor

COILS = 16
PROTOCOL = MagmanProtocol()


class Off:
    coil_count = COILS

    def all_off(self):
        return DriverReply(True, np.zeros(COILS), 0, 0, 0.0)


def _reply(ok):
    return DriverReply(ok, np.zeros(COILS), 0 if ok else -1, 0, 0.001 if ok else float("nan"),
                       "" if ok else "timeout")


def test_every_other_reply_failing_trips_by_rate_not_by_the_consecutive_count():
    supervisor = Supervisor(Off(), frame_period=1 / 45, limits=SafetyLimits())
    for k in range(200):
        if supervisor.check_reply(k * 0.0037, _reply(k % 2 == 0)):
            break
    assert supervisor.cause == "link" and "of the last" in supervisor.message
    assert k == 11  # the sixth failure among the last 100 commands (5 % allowed)
    assert supervisor.link_counts["failures"] == 6 and supervisor.link_counts["timeout"] == 6
    metrics = supervisor.link_metrics({"crc": 6, "late": 0})
    assert metrics["link_commands"] == 12 and metrics["link_failure_share"] == 0.5 and metrics["link_crc"] == 6


def test_sparse_failures_within_the_limit_do_not_trip():
    supervisor = Supervisor(Off(), frame_period=1 / 45, limits=SafetyLimits())
    for k in range(1000):
        assert not supervisor.check_reply(k * 0.0037, _reply(k % 25 != 0))  # 4 % of the commands fail
    assert supervisor.link_counts["failures"] == 40


def test_a_valid_all_off_after_a_truncated_command_is_taken_at_once():
    receiver = PROTOCOL.command_receiver()
    long = PROTOCOL.encode_command(7, np.full(COILS, 0.5))
    off = PROTOCOL.encode_all_off(8)
    frames = receiver.feed(long[:21] + off)
    assert len(frames) == 1 and PROTOCOL.decode_command(frames[0]).kind == MagmanProtocol.ALL_OFF
    assert receiver.truncated_frames == 1
    # and a long frame that merely arrives in pieces is still assembled
    assert receiver.feed(long[:5]) == [] and receiver.feed(long[5:30]) == []
    assert PROTOCOL.decode_command(receiver.feed(long[30:])[0]).sequence == 7


def test_the_emulated_board_switches_off_on_an_all_off_after_a_cut_command(tmp_path):
    with EmulatedDevice(COILS, trace=tmp_path / "trace.jsonl") as device:
        driver = SerialCoilDriver(device.port, COILS, reply_timeout=0.5).open()
        assert driver.send(np.full(COILS, 0.6)).ok
        port = driver._serial
        cut = PROTOCOL.encode_command(100, np.full(COILS, 0.9))[:23]  # the line dropped the rest
        written = time.monotonic()
        port.write(cut + PROTOCOL.encode_all_off(101))
        receiver, replies = PROTOCOL.reply_receiver(), []
        deadline = written + 0.04  # well inside the 50 ms watchdog: the frame is not held for more bytes
        while time.monotonic() < deadline and not replies:
            replies = [PROTOCOL.decode_reply(b) for b in receiver.feed(port.read(port.in_waiting or 1))]
        driver.close()
        trace = device.trace()
    assert replies and replies[0].sequence == 101
    offs = [e for e in trace if e["kind"] == "coils-off" and e["reason"] == "all-off" and e["time"] > written]
    assert offs and offs[0]["sequence"] == 101 and offs[0]["time"] - written < 0.04


def test_a_link_corrupting_every_other_reply_stops_the_run_and_is_reported(tmp_path, capsys):
    with EmulatedDevice(COILS, trace=tmp_path / "trace.jsonl", corrupt_every=2) as device:
        code = main(["run", "--task", "regulate", "--coils", f"serial:{device.port}", "--camera", "sim",
                     "--duration", "1.5", "--rate", "45", "--reply-timeout", "0.022", "--frame-timeout", "1000",
                     "--out", str(tmp_path / "runs"), "--json"])
    metrics = json.loads(capsys.readouterr().out)
    assert code == 1 and metrics["fail_safe"] == "link", metrics["fail_safe_message"]
    assert metrics["link_crc"] >= 5 and metrics["link_failures"] >= 5 and 0.3 < metrics["link_failure_share"] < 0.7
    run = open_run(metrics["run_folder"])
    faults = [e for e in run.events if e["kind"] == "link-fault"]
    assert len(faults) == metrics["link_failures"] and faults[-1]["crc"] >= 1
    assert [e for e in run.events if e["kind"] == "link-health"]


@pytest.mark.parametrize(("options", "message"), [
    (["--reply-timeout", "0.01"], r"--reply-timeout = 0.01: must be in \(0, 0.0037\d*\] s, at most one control period"),
    (["--region", "0.5"], r"--region = 0.5: must be in \[0.001, 0.0\d+\] m"),
    (["--camera", "video.avi", "--frame-timeout", "50"], r"--frame-timeout = 50: must be in \[1, 5\] camera periods"),
])
def test_limits_that_would_blind_the_supervisor_are_refused_before_the_port_opens(tmp_path, capsys, options,
                                                                                 message):
    import re

    code = main(["run", "--coils", "serial:/dev/nonexistent-board", *options, "--out", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert code == 2 and re.search(message, err), err
    assert not (tmp_path / "runs").exists()


def test_the_limits_follow_the_rate_and_the_bowl():
    platform = config.load("filip2015")
    limits = SafetyLimits.checked(platform, region=0.05, frame_timeout=3, reply_timeout=0.003)
    assert limits.region_radius == 0.05 and limits.frame_timeout_periods == 3
    slower = config.replace(platform, rates={"control": 45.0, "plant": 2700.0})
    SafetyLimits.checked(slower, reply_timeout=0.02)  # one 22 ms period
    with pytest.raises(MagmanError, match="at most one control period"):
        SafetyLimits.checked(platform, reply_timeout=0.02)
    SafetyLimits.checked(platform, reply_timeout=0.02, hardware=False)  # the simulated coils: nothing to blind
    SafetyLimits.checked(platform, frame_timeout=1000, real_camera=False)


def test_late_replies_and_crc_errors_are_counted_by_the_driver(tmp_path):
    with EmulatedDevice(COILS, trace=tmp_path / "trace.jsonl", corrupt_every=3) as device:
        driver = SerialCoilDriver(device.port, COILS, reply_timeout=1e-5).open()
        first = driver.send(np.full(COILS, 0.2))  # the board cannot answer within 10 us
        assert not first.ok and first.error == "timeout"
        driver.reply_timeout = 0.5
        second = driver.send(np.full(COILS, 0.2))  # the late answer to the first arrives first
        assert second.ok and driver.link_counts()["late"] == 1
        third = driver.send(np.full(COILS, 0.2))  # the emulator corrupts every third reply
        assert not third.ok and driver.link_counts()["crc"] == 1
        driver.close()
