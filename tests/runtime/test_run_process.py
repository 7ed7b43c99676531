"""`magman run` as a separate process, stopped by Ctrl-C (SIGINT) and by SIGTERM, against the emulated board."""

import json
import signal
import subprocess
import sys
import time

import pytest

from magman.io import list_runs, open_run
from magman.runtime.emulator import EmulatedDevice


@pytest.mark.slow
@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_magman_run_with_the_coils_off(tmp_path, number):
    with EmulatedDevice(16, trace=tmp_path / "trace.jsonl") as device:
        command = [sys.executable, "-m", "magman", "run", "--task", "regulate", "--coils", f"serial:{device.port}",
                   "--camera", "sim", "--duration", "120", "--frame-timeout", "1000", "--rate", "45",
                   "--reply-timeout", "0.022",
                   "--out", str(tmp_path / "runs"), "--json"]
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline:  # wait until the loop drives the coils
                if any(e["kind"] == "coils-on" for e in device.trace()):
                    break
                assert process.poll() is None, process.stderr.read()
                time.sleep(0.05)
            time.sleep(0.5)
            sent = time.monotonic()
            process.send_signal(number)
            out, err = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
        trace = device.trace()
    assert process.returncode == 0, err
    metrics = json.loads(out)
    assert metrics["fail_safe"] == "signal"
    run = open_run(list_runs(tmp_path / "runs")[-1].folder)
    assert any(e["kind"] == "fail-safe" and e["cause"] == "signal" for e in run.events)
    assert run.status == "interrupted"
    assert [e["cause"] for e in run.events if e["kind"] == "stop"] == ["signal"]
    offs = [e for e in trace if e["kind"] == "coils-off" and e["reason"] == "all-off" and e["time"] > sent]
    assert offs and offs[0]["time"] - sent < 0.1


def test_a_signal_during_set_up_or_warm_up_is_recorded_as_interrupted(tmp_path):
    # SIGTERM as soon as the run folder exists: the loop is still being built or warming up
    command = [sys.executable, "-m", "magman", "run", "--task", "regulate", "--duration", "60",
               "--frame-timeout", "1000", "--out", str(tmp_path / "runs"), "--json"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(tmp_path.glob("runs/*/meta.json")):
            assert process.poll() is None, process.stderr.read()
            time.sleep(0.01)
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0 and "Traceback" not in err, err
    run = open_run(list_runs(tmp_path / "runs")[-1].folder)
    assert run.status == "interrupted"
    stops = [e for e in run.events if e["kind"] == "stop"]
    assert len(stops) == 1 and stops[0]["cause"] == "signal"
