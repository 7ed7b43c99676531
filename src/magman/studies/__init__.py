"""Studies at scale: Monte-Carlo and parameter sweeps of any scenario, on Dask, resumable, with reports.

=================  ==========================================================================
``spec``           the TOML spec (pydantic, checked before anything runs): scenario, seeds,
                   plant/stack grids and distributions, success criteria
``episodes``       SeedSequence seeds, the drawn parameters, the plan, the re-run command
``worker``         :func:`run_batch`: the unit of work every executor runs
``store``          the study folder: Parquet parts written whole, resume without duplicates
``driver``         :func:`run_study`: serial, LocalCluster or a scheduler address; batching
``report``         Wilson intervals per cell, distributions, trends, worst cases; Markdown + PNG
=================  ==========================================================================

docs/studies.md explains the design and how to run on one machine, a scheduler, Slurm/PBS and
Kubernetes.
"""

from .driver import run_study, start_local_cluster
from .episodes import Episode, episode, plan, simulate_command
from .spec import StudySpec, load_spec, parse_spec
from .store import StudyFolder
from .worker import run_batch

__all__ = ["Episode", "StudyFolder", "StudySpec", "episode", "load_spec", "parse_spec", "plan", "run_batch",
           "run_study", "simulate_command", "start_local_cluster"]
