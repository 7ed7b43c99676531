"""A scheduler and two workers started as separate processes on 127.0.0.1 (``dask scheduler`` / ``dask worker``):
a driver killed (SIGKILL) and resumed, then a worker killed mid-study; every episode exactly once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from magman.studies import StudyFolder, episode, parse_spec, run_study

from .conftest import tiny_text


def _dask(*args: str) -> list[str]:
    return [sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *args[1:]]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(scheduler address, [worker processes]): the real commands, each its own process."""
    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    env = os.environ.copy()  # PYTHONPATH: the workers import these sources
    logs = open(folder / "log.txt", "w")
    processes = [subprocess.Popen(_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                        "--scheduler-file", str(scheduler_file)),
                                  env=env, stdout=logs, stderr=subprocess.STDOUT)]
    deadline = time.monotonic() + 60
    while not scheduler_file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(scheduler_file.read_text())["address"]
    workers = [subprocess.Popen(_dask("worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                      "--no-dashboard", "--name", f"w{i}"),
                                env=env, stdout=logs, stderr=subprocess.STDOUT) for i in range(2)]
    processes += workers
    try:
        yield address, workers
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.terminate()
        for process in processes:
            try:
                process.wait(3)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)
        logs.close()


DRIVER = """
import sys, tomllib
from magman.studies import parse_spec, run_study
text = open(sys.argv[1]).read()
run_study(parse_spec(tomllib.loads(text)), text, sys.argv[2], scheduler=sys.argv[3], flush_seconds=0.0)
"""


def _keys(folder) -> list[int]:
    return StudyFolder.existing(folder).table(["key"]).column("key").to_pylist()


def test_driver_killed_and_resumed_loses_nothing_and_repeats_nothing(tmp_path, cluster):
    import tomllib

    address, _ = cluster
    text = tiny_text(6)
    spec = parse_spec(tomllib.loads(text))
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(text)
    out = tmp_path / "s"
    driver = subprocess.Popen([sys.executable, "-c", DRIVER, str(spec_file), str(out), address],
                              env=os.environ.copy())
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and len(list((out / "results").glob("part-*.parquet"))) < 3:
            assert driver.poll() is None, "the driver ended before it was killed"
            time.sleep(0.02)
        driver.send_signal(signal.SIGKILL)
    finally:
        driver.wait(10)
    written = len(_keys(out))
    assert 3 <= written < 12
    resumed = run_study(spec, text, out, scheduler=address)
    assert resumed.already == written and resumed.ran == 12 - written
    assert sorted(_keys(out)) == sorted(episode(spec, c, i).key for c in (0, 1) for i in range(6))


def test_a_killed_worker_costs_only_its_tasks(tmp_path, cluster):
    import tomllib

    from distributed import Client

    address, workers = cluster
    text = tiny_text(12)
    spec = parse_spec(tomllib.loads(text))
    client = Client(address, timeout="30s")
    try:
        client.wait_for_workers(2, timeout=60)
        victim = workers[0]
        killed_at = []

        def progress(done: int, total: int) -> None:
            if done >= 4 and not killed_at:
                os.kill(victim.pid, signal.SIGKILL)  # mid-study: it holds batches in flight
                killed_at.append(done)

        outcome = run_study(spec, text, tmp_path / "s", client=client, progress=progress, flush_seconds=0.0)
    finally:
        client.close()
    assert killed_at and victim.wait(10) == -signal.SIGKILL
    assert killed_at[0] < outcome.total == 24
    table = StudyFolder.existing(tmp_path / "s").table(["key", "pid"])
    keys = table.column("key").to_pylist()
    assert sorted(keys) == sorted(episode(spec, c, i).key for c in (0, 1) for i in range(12))
    pids = set(table.column("pid").to_pylist())
    assert workers[1].pid in pids  # the survivor finished the study
