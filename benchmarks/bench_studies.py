"""Studies on Dask: 400 episodes of oscillate-natural (10 s each), serial against a LocalCluster of 2 workers.

Both runs go through ``magman.studies.run_study`` into fresh study folders (Parquet rows, progress
callbacks, batching: everything a user's run does). The serial run (``--local 0``) is the peer:
one process, no engine. A third run measures the machine itself: the same episodes, one per task,
on a plain ``multiprocessing`` pool of 2 processes (no engine, no study folder), which tells what
two cores give this workload at best. All are warmed first (each process runs one short episode,
so numba's kernels are loaded before the clock starts; the cluster's start is timed apart).

* scaling efficiency = T_serial / (2 T_dask): target >= 0.90;
* engine overhead per episode = (2 T_dask - sum of the episodes' own wall times) / episodes,
  as a fraction of the mean episode time: the scheduler, the transfers, the driver's writing and
  the idle tail, everything that is not an episode running: target <= 2 %.

The machine must be otherwise idle for the figures to mean anything (two cores, two workers);
the load average before and after is printed.

Usage: python benchmarks/bench_studies.py [EPISODES]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SPEC = HERE.parent / "studies" / "oscillate-natural.toml"
EPISODES = 400
TARGET_EFFICIENCY = 0.90
TARGET_OVERHEAD = 0.02


def _warm() -> None:
    """One short episode in this process (numba's kernels loaded, the caches filled)."""
    from magman import config
    from magman.loop.scenarios import run_scenario

    run_scenario("oscillate-natural", config.load("filip2015"), duration=0.5, seed=1)


def _warm_then_wait(barrier) -> None:
    _warm()
    barrier.wait()  # the clock starts when both pool processes and the parent are here


def _plain_pool(spec, seeds: int) -> float:
    """Wall time of the study's episodes on a plain pool of 2 processes, one episode per task."""
    import json
    import multiprocessing

    from magman.studies import plan, run_batch

    spec_json = json.dumps(spec.model_dump(mode="json"))
    tasks = [(spec_json, [pair]) for pair in plan(spec, seeds)]
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(3)
    with context.Pool(2, initializer=_warm_then_wait, initargs=(barrier,)) as pool:
        barrier.wait()
        start = time.perf_counter()
        pool.starmap(run_batch, tasks, chunksize=1)
        return time.perf_counter() - start


def main(episodes: int = EPISODES) -> int:
    from magman.studies import load_spec, run_study, start_local_cluster

    spec = load_spec(SPEC)
    text = SPEC.read_text()
    seeds = max(1, episodes // len(spec.cells))
    print(f"{seeds * len(spec.cells)} episodes of {spec.scenario}, {spec.scenario_duration:g} s each; "
          f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    _warm()
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        serial = run_study(spec, text, Path(folder) / "serial", local=0, seeds=seeds)
        t_serial = time.perf_counter() - start
        print(f"serial: {t_serial:.1f} s wall, episodes {serial.episode_seconds:.1f} s, "
              f"{serial.batches} batches; driver overhead {100 * (t_serial / serial.episode_seconds - 1):.2f} %")
        t_plain = _plain_pool(spec, seeds)
        print(f"plain pool of 2 processes: {t_plain:.1f} s wall, the machine's scaling "
              f"{100 * t_serial / (2 * t_plain):.1f} % of 2x")
        start = time.perf_counter()
        client, cluster = start_local_cluster(2)
        client.run(_warm)
        print(f"LocalCluster(2) started and warmed in {time.perf_counter() - start:.1f} s (not counted)")
        try:
            start = time.perf_counter()
            dask = run_study(spec, text, Path(folder) / "dask", client=client, seeds=seeds)
            t_dask = time.perf_counter() - start
        finally:
            client.close()
            cluster.close()
    count = dask.ran
    mean_episode = dask.episode_seconds / count
    overhead = (2 * t_dask - dask.episode_seconds) / count
    efficiency = t_serial / (2 * t_dask)
    sizes = sorted(set(dask.batch_sizes))
    print(f"dask:   {t_dask:.1f} s wall, episodes {dask.episode_seconds:.1f} s on 2 workers, {dask.batches} batches "
          f"(sizes {sizes[0]}-{sizes[-1]})")
    print(f"mean episode: serial {serial.episode_seconds / serial.ran:.3f} s, dask {mean_episode:.3f} s")
    print(f"speed-up {t_serial / t_dask:.2f}x; scaling efficiency {100 * efficiency:.1f} % of 2x "
          f"(target >= {100 * TARGET_EFFICIENCY:.0f} %); Dask / plain pool {t_dask / t_plain:.3f}")
    print(f"engine overhead per episode {1e3 * overhead:.1f} ms = {100 * overhead / mean_episode:.2f} % of an "
          f"episode (target <= {100 * TARGET_OVERHEAD:.0f} %)")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else EPISODES))
