"""The real SerialCoilDriver against the board emulator running in its own process on a pty."""

import time

import numpy as np
import pytest

from magman.runtime import SerialCoilDriver
from magman.runtime.emulator import EmulatedDevice
from magman.runtime.protocol import STATUS_BAD_FRAME, STATUS_OVERTEMPERATURE, STATUS_WATCHDOG, MagmanProtocol

COILS = 16


@pytest.fixture
def emulator(tmp_path):
    devices = []

    def start(**options):
        device = EmulatedDevice(COILS, trace=tmp_path / f"trace{len(devices)}.jsonl", **options).start()
        devices.append(device)
        return device

    yield start
    for device in devices:
        device.stop()


def driver_for(device, timeout=0.1):
    return SerialCoilDriver(device.port, COILS, reply_timeout=timeout).open()


def test_round_trip_currents_follow_the_set_points(emulator):
    device = emulator(time_constant=0.002)
    driver = driver_for(device)
    u = np.linspace(0.0, 1.0, COILS)
    first = driver.send(u)
    assert first.ok and first.status == 0 and first.sequence == 1
    assert np.all(first.currents <= u * 0.42 + 1e-4)
    time.sleep(0.02)  # ten time constants: the lag has settled
    settled = driver.send(u)
    np.testing.assert_allclose(settled.currents, u * 0.42, atol=2e-4)
    assert settled.sequence == 2 and 0 < settled.round_trip < 0.05
    driver.close()
    assert device.trace()[-1]["kind"] == "coils-off"


def test_watchdog_switches_the_coils_off_after_50_ms_of_silence(emulator):
    device = emulator()
    driver = driver_for(device)
    sent = time.monotonic()
    assert driver.send(np.full(COILS, 0.8)).ok
    answered = time.monotonic()
    time.sleep(0.15)
    off = [e for e in device.trace() if e["kind"] == "coils-off" and e["reason"] == "watchdog"]
    assert len(off) == 1
    silence = off[0]["time"] - answered
    # Never early; late only by the emulator process's scheduling (a few 0.1 ms on a quiet machine).
    assert 0.05 - (answered - sent) <= silence <= 0.05 + 0.05, f"watchdog after {silence * 1e3:.1f} ms"
    reply = driver.send(np.zeros(COILS))
    assert reply.ok and reply.status & STATUS_WATCHDOG
    np.testing.assert_allclose(reply.currents, 0.0, atol=2e-4)
    driver.close()


def test_a_steady_command_stream_keeps_the_watchdog_quiet(emulator):
    device = emulator()
    driver = driver_for(device)
    sent = []
    for _ in range(30):
        sent.append(time.monotonic())
        assert driver.send(np.full(COILS, 0.3)).ok
        time.sleep(0.01)
    driver.close()
    # The watchdog may only have fired where the host itself fell silent for 50 ms (a busy machine can
    # deschedule the test process); with commands every 10 ms it never does.
    for event in device.trace():
        if event.get("reason") == "watchdog":
            before = [t for t in sent if t < event["time"]]
            assert before and event["time"] - before[-1] >= 0.05 - 1e-3


def test_dropped_and_corrupted_replies_time_out_and_the_link_recovers(emulator):
    device = emulator(drop_every=3, corrupt_every=5)
    driver = driver_for(device, timeout=0.1)
    replies = [driver.send(np.full(COILS, 0.1)) for _ in range(15)]
    bad = [k + 1 for k, r in enumerate(replies) if not r.ok]
    assert bad == [3, 5, 6, 9, 10, 12, 15]
    assert all(replies[k - 1].error == "timeout" for k in bad)
    assert driver.crc_errors == 2  # commands 5 and 10 (15 is dropped, not corrupted)
    assert driver.send(np.full(COILS, 0.1)).ok  # command 16: fine again
    driver.close()


def test_error_status_is_reported(emulator):
    device = emulator(error_after=3, error_status=STATUS_OVERTEMPERATURE)
    driver = driver_for(device)
    replies = [driver.send(np.full(COILS, 0.2)) for _ in range(4)]
    assert [r.ok for r in replies] == [True, True, False, False]
    assert replies[2].status & STATUS_OVERTEMPERATURE and "overtemperature" in replies[2].error
    driver.close()


def test_a_silent_device_times_out_and_its_watchdog_still_fires(emulator):
    device = emulator(silent_after=3)
    driver = driver_for(device, timeout=0.1)
    replies = [driver.send(np.full(COILS, 0.5)) for _ in range(5)]
    assert [r.ok for r in replies] == [True, True, False, False, False]
    time.sleep(0.1)
    assert any(e.get("reason") == "watchdog" for e in device.trace())
    driver.close()


def test_device_resyncs_after_garbage_on_the_line(emulator):
    device = emulator()
    driver = driver_for(device)
    protocol = MagmanProtocol()
    broken = bytearray(protocol.encode_command(99, np.full(COILS, 0.9)))
    broken[8] ^= 0x01
    driver._serial.write(b"\x00\xa5\x5a\x01\xff" + bytes(broken) + b"\xa5")
    reply = driver.send(np.full(COILS, 0.25))
    assert reply.ok and reply.status & STATUS_BAD_FRAME
    assert reply.sequence == 1
    # The broken 0.9 command was never applied.
    assert not [e for e in device.trace() if e.get("max_setpoint", 0) > 0.5]
    driver.close()
