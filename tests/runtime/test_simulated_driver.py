import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from magman import config
from magman.runtime import SimulatedCoilDriver
from magman.runtime.emulator import EmulatedDevice


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class RecordingPlant:
    dt = 1 / 1080

    def __init__(self):
        self.calls = []

    def advance(self, duration, weights):
        self.calls.append((duration, np.array(weights)))


def test_plant_stays_locked_to_the_wall_clock_with_whole_steps_and_held_weights():
    platform = config.load("filip2015")
    clock, plant = FakeClock(), RecordingPlant()
    driver = SimulatedCoilDriver(platform, plant, clock=clock).open()
    rng = np.random.default_rng(3)
    u = np.zeros(16)
    elapsed = 0.0
    for k in range(400):
        gap = rng.uniform(0.0, 0.006)  # irregular calls, often shorter than one plant step
        clock.now += gap
        elapsed += gap
        previous = driver.weights.copy()
        calls_before = len(plant.calls)
        u = np.zeros(16)
        u[k % 16] = 0.5
        reply = driver.send(u)
        for duration, weights in plant.calls[calls_before:]:
            # Whole steps only, with the weights held from the previous command (zero-order hold).
            assert duration / plant.dt == pytest.approx(round(duration / plant.dt), abs=1e-6)
            np.testing.assert_array_equal(weights, previous)
        np.testing.assert_allclose(reply.currents, u * platform.coils.i_max)
    advanced = sum(d for d, _ in plant.calls)
    assert elapsed - plant.dt <= advanced <= elapsed + 1e-9
    driver.all_off()
    assert not driver.weights.any()


def test_a_long_stall_is_clipped_not_integrated_in_one_giant_step():
    clock, plant = FakeClock(), RecordingPlant()
    driver = SimulatedCoilDriver(config.load("filip2015"), plant, clock=clock, max_step=0.1).open()
    clock.now += 5.0
    driver.send(np.zeros(16))
    assert sum(d for d, _ in plant.calls) <= 0.1 + 1e-12


def test_non_finite_requests_mean_off_and_wrong_sizes_are_refused():
    driver = SimulatedCoilDriver(config.load("filip2015")).open()
    reply = driver.send(np.r_[np.nan, np.inf, -1.0, 2.0, np.zeros(12)])
    assert reply.currents[:4].tolist() == [0.0, 0.0, 0.0, 0.42]
    with pytest.raises(ValueError):
        driver.send(np.zeros(15))


HOST = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from magman.runtime import SerialCoilDriver
    driver = SerialCoilDriver(sys.argv[1], 16, reply_timeout=0.1).open()
    driver.send(np.full(16, 0.7))
    print("on", flush=True)
    while True:
        driver.send(np.full(16, 0.7))
        time.sleep(0.004)
    """
)


def test_board_switches_off_when_the_host_is_killed(tmp_path):
    with EmulatedDevice(16, trace=tmp_path / "trace.jsonl") as device:
        host = subprocess.Popen([sys.executable, "-c", HOST, device.port], stdout=subprocess.PIPE, text=True)
        try:
            assert host.stdout.readline().strip() == "on"
            time.sleep(0.1)
            killed = time.monotonic()
            host.kill()  # SIGKILL: no finally block, no atexit, nothing from the host any more
            host.wait(timeout=10)
            time.sleep(0.2)
        finally:
            if host.poll() is None:
                host.kill()
        off = [e for e in device.trace() if e["kind"] == "coils-off" and e["reason"] == "watchdog"]
        assert len(off) == 1
        # At most 50 ms after the last command (which came before the kill), plus scheduling.
        assert off[0]["time"] - killed < 0.05 + 0.05
