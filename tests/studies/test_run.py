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
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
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
