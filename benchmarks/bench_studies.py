"""Studies on Dask: 400 episodes of oscillate-natural (10 s each), serial against a LocalCluster of 2 workers.

Both runs go through ``magman.studies.run_study`` into fresh study folders (Parquet rows, progress
callbacks, batching: everything a user's run does). The serial run (``--local 0``) is the peer:
one process, no engine. Both are warmed first (the serial process and each worker run one short
episode, so numba's kernels are loaded before the clock starts; the cluster's start is timed
apart).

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


def main(episodes: int = EPISODES) -> int:
    from distributed import Client, LocalCluster

    from magman.studies import load_spec, run_study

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
        start = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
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
          f"(target >= {100 * TARGET_EFFICIENCY:.0f} %)")
    print(f"engine overhead per episode {1e3 * overhead:.1f} ms = {100 * overhead / mean_episode:.2f} % of an "
          f"episode (target <= {100 * TARGET_OVERHEAD:.0f} %)")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else EPISODES))
