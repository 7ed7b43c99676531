"""The study driver: plans the episodes still to run, hands batches to Dask, writes the rows as they come.

Executors:

* ``local=0``: in this process, one batch after the other (debugging, profiling);
* ``local=N``: a ``distributed.LocalCluster`` of N worker processes with one thread each (the
  kernels are single-threaded numba; threads would only share the GIL);
* ``scheduler="tcp://host:8786"``: an existing Dask cluster (workers started with ``dask worker``,
  dask-jobqueue, Kubernetes; docs/studies.md).

Batches: Dask's cost per task is about a millisecond on the scheduler plus a round trip, so each
task carries enough episodes for about :data:`BATCH_SECONDS` of work, sized from the episodes'
measured wall times (the first tasks carry one episode each, until there is a measurement). At
most :data:`IN_FLIGHT_PER_WORKER` batches per worker are submitted at a time: the driver's memory
does not grow with the study's size, and a worker that joins gets work at once.

A worker that dies costs only its tasks: the scheduler runs them again elsewhere (its
``allowed-failures`` decides how often before a task counts as the killer). The driver writes
each returned batch once (:class:`~magman.studies.store.StudyFolder`), so a batch computed twice
still gives one row per episode.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

from magman.errors import MagmanError

from .episodes import plan
from .spec import StudySpec
from .store import StudyFolder
from .worker import run_batch

#: Work per task (s): at least about 0.5 s, so that the engine's cost per episode stays small.
BATCH_SECONDS = 2.0
#: Batches submitted per worker at any time.
IN_FLIGHT_PER_WORKER = 2
#: Rows are written at least this often (s); a killed driver re-runs at most this much work.
FLUSH_SECONDS = 10.0
#: Part files are merged every this many (a week-long study stays a few hundred files).
MERGE_EVERY = 200
#: Dask settings of the LocalCluster's workers. A worker's event loop runs beside the task in the
#: same process: by default it samples the task's stack 100 times a second for the profile view,
#: checks for a blocked loop every 20 ms and polls memory every 100 ms, about 4 % of a core that
#: the episodes lose on a machine whose cores all run workers. Studies don't use the profile view,
#: and a 1 s memory poll still catches a leak long before it matters; the same settings for
#: workers started by hand are in docs/studies.md.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@dataclass
class StudyRun:
    """What one ``run_study`` call did."""

    total: int
    already: int
    ran: int = 0
    errors: int = 0
    wall: float = 0.0
    episode_seconds: float = 0.0
    batches: int = 0
    workers: int = 0
    batch_sizes: list[int] = field(default_factory=list)


class BatchSizer:
    """Episodes per batch from the measured episode times: about ``target`` seconds of work each."""

    def __init__(self, target: float = BATCH_SECONDS, window: int = 64):
        self.target = target
        self.times: deque[float] = deque(maxlen=window)

    def observe(self, rows) -> None:
        self.times.extend(float(r["wall_time"]) for r in rows)

    def size(self, unassigned: int, workers: int) -> int:
        """Episodes for the next batch, with ``unassigned`` episodes not yet in any batch.

        Near the end the batches shrink with what is left to hand out (a share of
        ``unassigned / (2 workers)``, guided self-scheduling), down to single episodes, so the
        workers finish within about one episode of each other instead of one batch.
        """
        if not self.times:
            return 1
        per_episode = max(statistics.median(self.times), 1e-4)
        size = math.ceil(self.target / per_episode)
        share = max(1, unassigned // max(2 * workers, 1))
        return max(1, min(size, share, 10_000))


def _batches(pairs: Iterator[tuple[int, int]], count: int) -> list[tuple[int, int]]:
    return list(islice(pairs, count))


class _Writer:
    """Collects returned rows and writes them as part files at least every ``FLUSH_SECONDS``."""

    def __init__(self, folder: StudyFolder, flush_seconds: float):
        self.folder, self.flush_seconds = folder, flush_seconds
        self.rows: list[dict] = []
        self.last = time.monotonic()
        self.parts = 0

    def add(self, rows: list[dict]) -> None:
        self.rows.extend(rows)
        if time.monotonic() - self.last >= self.flush_seconds or len(self.rows) >= 5000:
            self.flush()

    def flush(self) -> None:
        if self.folder.append(self.rows) is not None:
            self.parts += 1
            if self.parts % MERGE_EVERY == 0:
                self.folder.merge()
        self.rows = []
        self.last = time.monotonic()


def run_study(spec: StudySpec, spec_text: str, out: Path, *, local: int | None = None, scheduler: str | None = None,
              seeds: int | None = None, progress: Callable[[int, int], None] | None = None,
              flush_seconds: float = FLUSH_SECONDS, client=None, worker: Callable = run_batch) -> StudyRun:
    """Run the episodes of ``spec`` that ``out`` does not hold yet; returns counts and times.

    ``progress(done, total)`` after every returned batch. ``client``: an existing
    ``distributed.Client`` (tests, notebooks, dask-jobqueue); otherwise one is made from ``local`` /
    ``scheduler`` and closed at the end. ``worker``: the batch function (default :func:`run_batch`;
    the same signature for instrumented or synthetic work). Interrupted (Ctrl-C, an error), the rows
    returned so far are written.
    """
    if seeds is not None and seeds < 1:
        raise MagmanError(f"--seeds {seeds}: must be >= 1")
    folder = StudyFolder.for_spec(out, spec, spec_text)
    done = folder.done_keys()
    total = spec.seed_count(seeds) * len(spec.cells)
    todo = plan(spec, seeds, done)
    count, cells = spec.seed_count(seeds), len(spec.cells)
    already = sum(1 for key in done if (key >> 32) < cells and (key & 0xFFFFFFFF) < count)
    summary = StudyRun(total=total, already=already)
    spec_json = json.dumps(spec.model_dump(mode="json"))
    writer = _Writer(folder, flush_seconds)
    sizer = BatchSizer()
    remaining = total - already
    started = time.perf_counter()
    if progress:
        progress(already, total)

    def finished(rows: list[dict]) -> None:
        nonlocal remaining
        writer.add(rows)
        sizer.observe(rows)
        summary.ran += len(rows)
        summary.errors += sum(1 for r in rows if r.get("error"))
        summary.episode_seconds += sum(float(r["wall_time"]) for r in rows)
        remaining -= len(rows)
        if progress:
            progress(already + summary.ran, total)

    try:
        if remaining == 0:
            pass  # nothing to run: no cluster started
        elif local == 0 and client is None:
            summary.workers = 1
            while batch := _batches(todo, sizer.size(remaining, 1)):
                summary.batch_sizes.append(len(batch))
                finished(worker(spec_json, batch))
        else:
            _run_distributed(worker, spec_json, todo, sizer, summary, finished, local=local, scheduler=scheduler,
                             client=client, remaining=lambda: remaining)
    finally:
        writer.flush()
        summary.wall = time.perf_counter() - started
    summary.batches = len(summary.batch_sizes)
    folder.merge()
    return summary


def _client(local: int | None, scheduler: str | None):
    from distributed import Client

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as error:
            raise MagmanError(f"--scheduler {scheduler}: cannot connect ({error})") from None
    return start_local_cluster(local if local is not None else default_workers())


def start_local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` single-threaded processes with :data:`WORKER_CONFIG`, and its client."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    # A worker still busy when the cluster closes is killed after a few seconds: not worth a warning.
    logging.getLogger("distributed.nanny").setLevel(logging.ERROR)
    with dask.config.set(WORKER_CONFIG):  # the nannies hand the configuration to the workers they start
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
    return Client(cluster), cluster


def default_workers() -> int:
    import os

    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def _run_distributed(worker, spec_json, todo, sizer, summary, finished, *, local, scheduler, client, remaining) -> None:
    from distributed import as_completed

    own = client is None
    cluster = None
    if own:
        client, cluster = _client(local, scheduler)
    try:
        def workers() -> int:
            return max(1, len(client.scheduler_info().get("workers", {})))

        summary.workers = workers()
        pending = as_completed()
        in_flight: dict[str, int] = {}  # future key -> its batch's episode count

        def submit() -> bool:
            unassigned = remaining() - sum(in_flight.values())
            batch = _batches(todo, sizer.size(unassigned, summary.workers))
            if not batch:
                return False
            summary.batch_sizes.append(len(batch))
            # pure=False: a batch submitted again after a resume is new work, never a cached result
            future = client.submit(worker, spec_json, batch, pure=False)
            in_flight[future.key] = len(batch)
            pending.add(future)
            return True

        for _ in range(IN_FLIGHT_PER_WORKER * summary.workers):
            if not submit():
                break
        for future in pending:
            rows = future.result()  # a task that killed several workers raises KilledWorker here
            future.release()
            del in_flight[future.key]
            finished(rows)
            if len(summary.batch_sizes) % 16 == 0:  # a cluster may grow or shrink while it runs
                summary.workers = workers()
            while len(in_flight) < IN_FLIGHT_PER_WORKER * summary.workers and submit():
                pass
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
