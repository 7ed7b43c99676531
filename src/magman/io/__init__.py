"""Run logs: crash-safe run folders, reading them back, listing, CSV and MATLAB export."""

from .export import export_csv, export_mat, matlab_name
from .runlog import (
    Channel,
    Run,
    RunInfo,
    RunLog,
    default_root,
    list_runs,
    open_run,
    read_channel,
    resolve_run,
)

__all__ = [
    "Channel",
    "Run",
    "RunInfo",
    "RunLog",
    "default_root",
    "export_csv",
    "export_mat",
    "list_runs",
    "matlab_name",
    "open_run",
    "read_channel",
    "resolve_run",
]
