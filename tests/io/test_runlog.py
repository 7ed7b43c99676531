import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import scipy.io

from magman import config
from magman.errors import MagmanError
from magman.io import RunLog, export_csv, export_mat, list_runs, open_run, resolve_run


@pytest.fixture
def platform():
    return config.load("filip2015")


def test_round_trip_of_channels_events_metrics_config(tmp_path, platform):
    rng = np.random.default_rng(1)
    plant_rows = rng.normal(size=(3000, 6))
    with RunLog.create(tmp_path, name="trip", platform=platform, meta={"task": "regulate", "seed": 3}) as log:
        plant = log.channel("plant", ["t", "x", "y", "vx", "vy", "s"])
        coils = log.channel("coils", ["t", *[f"u{k}" for k in range(16)]])
        for row in plant_rows:
            plant.append(row)
        coils.extend(np.arange(17 * 5, dtype=float).reshape(5, 17))
        log.event(0.5, "escaped", "ball 0 left the rim", ball=0, speed=np.float64(0.3))
        log.write_metrics({"escaped": True, "track_rms": np.float64(1e-3)})
        log.write_metrics({"apex_error": float("nan")})
    run = open_run(log.folder)
    assert log.folder.name.endswith("-trip")
    names, table = run.table("plant")
    assert names == ["t", "x", "y", "vx", "vy", "s"]
    np.testing.assert_array_equal(table, plant_rows)  # float64 bit for bit
    np.testing.assert_array_equal(run.channels["coils"]["u3"], np.arange(5) * 17 + 4)
    assert run.events[0]["kind"] == "escaped" and run.events[0]["ball"] == 0
    assert run.metrics == {"escaped": True, "track_rms": 1e-3, "apex_error": None}
    assert run.platform == platform
    assert run.meta["task"] == "regulate" and run.meta["magman_version"]
    assert run.status == "finished" and run.meta["rows"] == {"plant": 3000, "coils": 5}


def test_failed_block_marks_the_run_failed(tmp_path):
    with pytest.raises(RuntimeError):
        with RunLog.create(tmp_path, name="boom") as log:
            log.channel("a", ["t"]).append([1.0])
            raise RuntimeError("estimator diverged")
    run = open_run(log.folder)
    assert run.status == "failed" and "estimator diverged" in run.meta["error"]
    assert run.channels["a"]["t"].tolist() == [1.0]


def test_partial_trailing_record_and_half_written_event_are_ignored(tmp_path):
    log = RunLog.create(tmp_path, name="partial")
    log.channel("c", ["t", "v"]).extend([[0.0, 1.0], [1.0, 2.0]])
    log.event(0.0, "start")
    log.close()
    with open(log.folder / "channels" / "c.f64", "ab") as handle:
        handle.write(b"\x01\x02\x03\x04\x05")  # a record cut by a crash
    with open(log.folder / "events.jsonl", "a") as handle:
        handle.write('{"t": 3.0, "kind": "hal')
    run = open_run(log.folder)
    assert run.channels["c"]["v"].tolist() == [1.0, 2.0]
    assert [e["kind"] for e in run.events] == ["start"]


def test_bad_names_and_mismatched_rows_are_user_errors(tmp_path):
    with RunLog.create(tmp_path, name="names") as log:
        with pytest.raises(MagmanError):
            log.channel("../evil", ["t"])
        with pytest.raises(MagmanError):
            log.channel("dup", ["t", "t"])
        channel = log.channel("ok", ["t", "x"])
        with pytest.raises(MagmanError):
            log.channel("ok", ["t", "y"])
        with pytest.raises(MagmanError):
            channel.extend(np.zeros((3, 3)))
    with pytest.raises(MagmanError):
        RunLog.create(tmp_path, name="has space")


def test_listing_and_resolving(tmp_path):
    first = RunLog.create(tmp_path, name="alpha", meta={"task": "regulate"})
    first.close()
    second = RunLog.create(tmp_path, name="alpha")  # same second: gets a -2 suffix
    second.close()
    third = RunLog.create(tmp_path, name="beta")
    assert len({first.folder, second.folder, third.folder}) == 3
    runs = list_runs(tmp_path)
    assert [r.name for r in runs] == ["alpha", "alpha", "beta"]
    assert runs[0].task == "regulate" and runs[2].status == "running"
    assert resolve_run("beta", tmp_path) == third.folder
    assert resolve_run("latest", tmp_path) == third.folder
    assert resolve_run(str(first.folder)) == first.folder
    with pytest.raises(MagmanError, match="ambiguous"):
        resolve_run("alpha", tmp_path)
    with pytest.raises(MagmanError, match="no such run"):
        resolve_run("gamma", tmp_path)
    third.close()


def test_csv_and_mat_export_round_trip(tmp_path, platform):
    rng = np.random.default_rng(7)
    data = rng.normal(size=(200, 3)) * 1e-3
    with RunLog.create(tmp_path, name="export", platform=platform) as log:
        log.channel("plant", ["t", "x", "y"]).extend(data)
        log.channel("2nd-channel", ["t", "u.0"]).extend([[0.0, 0.5]])
        log.event(0.25, "fault", "camera", period=3)
        log.write_metrics({"escaped": False, "cross_rms": 4e-4, "note": "ok"})
    run = open_run(log.folder)
    paths = export_csv(run, tmp_path / "csv")
    assert {p.name for p in paths} >= {"plant.csv", "2nd-channel.csv", "events.csv"}
    text = (tmp_path / "csv" / "plant.csv").read_text().splitlines()
    assert text[0] == "t,x,y"
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "csv" / "plant.csv", delimiter=",", skiprows=1), data)
    assert "fault" in (tmp_path / "csv" / "events.csv").read_text()

    mat_path = export_mat(run, tmp_path / "run.mat")
    mat = scipy.io.loadmat(mat_path, squeeze_me=True, struct_as_record=False)
    np.testing.assert_array_equal(mat["plant"].x, data[:, 1])
    assert mat["x2nd_channel"].u_0 == 0.5
    assert mat["events"].kind == "fault" and mat["events"].t == 0.25
    assert mat["metrics"].escaped == 0.0 and mat["metrics"].cross_rms == 4e-4
    assert json.loads(mat["meta_json"])["name"] == "export"


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from magman.io import RunLog
    log = RunLog.create(sys.argv[1], name="crash")
    progress = np.memmap(sys.argv[2], dtype="<f8", mode="r+", shape=(2,))
    fast = log.channel("fast", ["t", "i"])
    idle = log.channel("idle", ["t"])
    for k in range(5):
        idle.append([time.monotonic()])        # then never again: only the flusher thread writes these
    print(log.folder, flush=True)
    i = 0
    while True:
        now = time.monotonic()
        fast.append([now, i])
        progress[0], progress[1] = now, i      # what the writer had appended when it was killed
        i += 1
        time.sleep(0.0005)
    """
)


def test_kill_9_keeps_everything_but_the_last_tenth_of_a_second(tmp_path):
    progress_path = tmp_path / "progress.f64"
    np.zeros(2).tofile(progress_path)
    process = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), str(progress_path)],
                               stdout=subprocess.PIPE, text=True)
    try:
        folder = process.stdout.readline().strip()
        time.sleep(0.6)
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=10)
    assert process.returncode == -signal.SIGKILL
    last_appended_t, last_appended_i = np.fromfile(progress_path, dtype="<f8")
    run = open_run(folder)
    assert run.status == "killed"  # it never closed, and its process is gone
    assert run.meta["status"] == "running" and not run.damaged
    fast = run.channels["fast"]
    assert len(fast["t"]) > 100
    # Measured against the last row the writer appended (a busy machine may not have scheduled the
    # writer in the moments before the kill): everything older than 0.1 s is on disk.
    assert last_appended_t - fast["t"][-1] < 0.1, f"lost {last_appended_t - fast['t'][-1]:.3f} s"
    assert fast["i"][-1] <= last_appended_i
    np.testing.assert_array_equal(fast["i"], np.arange(len(fast["i"])))  # nothing lost in between
    assert len(run.channels["idle"]["t"]) == 5
