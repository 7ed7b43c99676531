"""Real episodes: serially in-process (each re-runs alone with its command) and on a real distributed.LocalCluster."""

from __future__ import annotations

import json
import os
import pytest

from magman.studies import StudyFolder, episode, parse_spec, run_study, simulate_command

from .conftest import tiny_text


def _spec(seeds: int):
    import tomllib

    text = tiny_text(seeds)
    return parse_spec(tomllib.loads(text)), text


def _keys(folder) -> list[int]:
    return StudyFolder.existing(folder).table(["key"]).column("key").to_pylist()


@pytest.fixture(scope="module")
def client():
    from magman.studies import start_local_cluster

    client, cluster = start_local_cluster(2)
    yield client
    client.close()
    cluster.close()


def test_serial_episode_reruns_alone_with_its_command(tmp_path, capsys):
    import shlex

    from magman.cli.main import main

    spec, text = _spec(2)
    outcome = run_study(spec, text, tmp_path / "s", local=0)
    assert (outcome.total, outcome.ran, outcome.errors) == (4, 4, 0)
    table = StudyFolder.existing(tmp_path / "s").table()
    rows = table.to_pylist()
    assert sorted(r["key"] for r in rows) == sorted(episode(spec, c, i).key for c in (0, 1) for i in (0, 1))
    from magman.studies.metrics import KNOWN_METRICS

    bookkeeping = {"key", "cell", "seed_index", "seed", "passed", "error", "wall_time", "command", "magman_version",
                   "git_commit", "host", "pid", "spec_hash"}
    metrics = {c for c in table.column_names if c not in bookkeeping and not c.startswith(("plant.", "stack."))}
    assert metrics <= KNOWN_METRICS  # the names a spec may judge are the names the scenarios produce
    row = next(r for r in rows if r["cell"] == 1 and r["seed_index"] == 1)
    assert row["spec_hash"] == spec.spec_hash() and row["magman_version"] and row["passed"] in (True, False)
    assert row["command"] == simulate_command(spec, episode(spec, 1, 1))
    command = shlex.split(row["command"])
    capsys.readouterr()
    # A tiny episode may end before its headline metric exists: simulate then exits 1 and says why.
    unscored = 1 if row["steady_time"] != row["steady_time"] else 0
    assert main([*command[1:], "--json", "--out", str(tmp_path / "runs")]) == unscored
    alone = json.loads(capsys.readouterr().out)
    for name in ("cross_rms", "speed_mean", "coil_mean", "frames_dropped"):
        assert alone[name] == pytest.approx(row[name], rel=1e-12, abs=1e-15), name


def test_local_cluster_runs_every_episode_once_and_grows(tmp_path, client):
    spec, text = _spec(3)
    first = run_study(spec, text, tmp_path / "s", client=client)
    assert (first.total, first.already, first.ran) == (6, 0, 6)
    keys = _keys(tmp_path / "s")
    assert len(keys) == len(set(keys)) == 6
    again = run_study(spec, text, tmp_path / "s", client=client)
    assert (again.already, again.ran) == (6, 0)
    more = run_study(spec, text, tmp_path / "s", client=client, seeds=5)  # --seeds 5: the same study, grown
    assert (more.total, more.already, more.ran) == (10, 6, 4)
    keys = _keys(tmp_path / "s")
    assert sorted(keys) == sorted(episode(spec, c, i).key for c in (0, 1) for i in range(5))
    pids = set(StudyFolder.existing(tmp_path / "s").table(["pid"]).column("pid").to_pylist())
    assert os.getpid() not in pids  # the episodes ran in the cluster's worker processes


def test_batches_are_sized_to_the_work_then_shrink_with_what_is_left_to_hand_out():
    from magman.studies.driver import BatchSizer

    sizer = BatchSizer(target=2.0)
    assert sizer.size(1000, 2) == 1  # no measurement yet
    sizer.observe([{"wall_time": 0.1}] * 10)
    assert sizer.size(1000, 2) == 20  # 2 s of 0.1 s episodes
    assert sizer.size(40, 2) == 10  # a quarter of what no batch holds yet
    assert [sizer.size(n, 2) for n in (7, 4, 3, 1)] == [1, 1, 1, 1]


def test_local_cluster_workers_run_with_the_quiet_worker_settings(client):
    import dask

    from magman.studies.driver import WORKER_CONFIG

    for key, value in WORKER_CONFIG.items():
        seen = client.run(dask.config.get, key)
        assert set(map(str, seen.values())) == {str(value)}, key
    threads = client.run(lambda: os.environ.get("OPENBLAS_NUM_THREADS"))
    assert set(threads.values()) == {"1"}
