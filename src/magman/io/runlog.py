"""Crash-safe run logs: one folder per run, one append-only binary file per signal channel.

Layout of a run folder ``<root>/<YYYYmmdd-HHMMSS>-<name>/``::

    config.toml          the platform the run used (``magman.config.to_toml``), if one was given
    meta.json            software version, git commit, start/end time, command line, status, user meta
    channels/<c>.json    header of channel c: columns, dtype ("<f8"), record size in bytes
    channels/<c>.f64     records of channel c: little-endian float64, one row of len(columns) values each
    events.jsonl         one JSON object per line: {"t", "kind", "message", ...}
    metrics.json         summary numbers written by the run (``write_metrics``)
    <figure>.png         figures (``save_figure``)

Why this format (crash safety). A row appended with :meth:`Channel.append` is copied into a preallocated
block; the block is handed to the kernel with one ``os.write`` when it is full, when more than
``flush_interval`` (default 0.05 s) has passed since the last write, or by a background flusher thread
that wakes every ``flush_interval``. Once ``os.write`` returns, the bytes live in the page cache and survive
``kill -9`` of the process (not a power cut; ``close`` does not fsync on purpose: it would stall a real-time
loop). So after a crash every row older than about 2 * flush_interval <= 0.1 s is on disk. Records have a
fixed size, so a reader simply ignores a partial trailing record; the JSON header is written (atomically,
by rename) before the first data byte. Events are rare and go line-buffered straight to the kernel.
"""

from __future__ import annotations

import json
import math
import os
import platform as python_platform
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import magman
from magman.errors import MagmanError

RECORD_DTYPE = np.dtype("<f8")
"""Every channel value is stored as a little-endian IEEE float64 (integers up to 2**53 are exact)."""

DEFAULT_FLUSH_INTERVAL = 0.05
"""Seconds between forced writes of buffered rows: data older than ~2x this survives a kill -9."""

RUNS_ROOT_ENV = "MAGMAN_RUNS"
"""Environment variable naming the default folder of run logs (else ``./runs``)."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def default_root() -> Path:
    """The default folder of run logs: ``$MAGMAN_RUNS`` or ``./runs``."""
    return Path(os.environ.get(RUNS_ROOT_ENV, "runs"))


def plain(value: Any) -> Any:
    """Nested dicts/lists/numpy values as JSON-ready Python values (non-finite floats -> None)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _write_atomic(path: Path, text: str) -> None:
    """Write a small text file so that a reader sees either the old or the new content, never half."""
    temporary = path.with_name(f".{path.name}.tmp{os.getpid()}")
    temporary.write_text(text)
    os.replace(temporary, path)


def _git_commit() -> str | None:
    """Commit of the source tree magman was imported from, or None when not in a git checkout."""
    source = Path(magman.__file__).resolve().parent
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=source, capture_output=True, text=True, timeout=2.0
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = result.stdout.strip()
    return commit if result.returncode == 0 and commit else None


def _check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise MagmanError(f"{kind} = {name!r}: use letters, digits, '_', '-', '.' (starting with a letter or digit)")
    return name


class Channel:
    """One signal group at its own rate: rows of ``len(columns)`` float64 values, appended in time order.

    Created by :meth:`RunLog.channel`. ``append`` copies into a preallocated buffer (no array allocation);
    see the module docstring for when rows reach the kernel.
    """

    def __init__(self, folder: Path, name: str, columns: Sequence[str], *, flush_interval: float,
                 buffer_rows: int = 1024):
        self.name = _check_name("channel", name)
        self.columns = tuple(str(c) for c in columns)
        if not self.columns:
            raise MagmanError(f"channel {name!r}: needs at least one column")
        if len(set(self.columns)) != len(self.columns):
            raise MagmanError(f"channel {name!r}: duplicate column names in {list(self.columns)}")
        self.width = len(self.columns)
        self.flush_interval = float(flush_interval)
        self.path = folder / f"{name}.f64"
        header = {
            "name": name,
            "columns": list(self.columns),
            "dtype": RECORD_DTYPE.str,
            "record_bytes": RECORD_DTYPE.itemsize * self.width,
        }
        _write_atomic(folder / f"{name}.json", json.dumps(header, indent=1))
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._buffer = np.zeros((max(1, int(buffer_rows)), self.width), dtype=RECORD_DTYPE)
        self._count = 0
        self._rows_written = 0
        self._last_write = time.monotonic()
        self._lock = threading.Lock()

    @property
    def rows(self) -> int:
        """Rows appended so far (written or still buffered)."""
        return self._rows_written + self._count

    def append(self, row: Sequence[float] | np.ndarray) -> None:
        """Append one row (1-D sequence of ``len(columns)`` numbers)."""
        with self._lock:
            if self._fd < 0:
                raise MagmanError(f"channel {self.name!r}: the run log is closed")
            self._buffer[self._count] = row
            self._count += 1
            if self._count == len(self._buffer) or time.monotonic() - self._last_write >= self.flush_interval:
                self._write_locked()

    def extend(self, rows: np.ndarray | Sequence[Sequence[float]]) -> None:
        """Append many rows at once (2-D, shape (n, len(columns)))."""
        block = np.asarray(rows, dtype=RECORD_DTYPE)
        if block.ndim != 2 or block.shape[1] != self.width:
            raise MagmanError(f"channel {self.name!r}: rows must have shape (n, {self.width}), got {block.shape}")
        with self._lock:
            if self._fd < 0:
                raise MagmanError(f"channel {self.name!r}: the run log is closed")
            self._write_locked()
            self._write_bytes(np.ascontiguousarray(block))
            self._rows_written += len(block)

    def flush(self) -> None:
        """Hand every buffered row to the kernel now."""
        with self._lock:
            if self._fd >= 0:
                self._write_locked()

    def flush_if_due(self, now: float) -> None:
        """Write buffered rows if the oldest unwritten data may be older than ``flush_interval``."""
        if self._count and now - self._last_write >= self.flush_interval:
            self.flush()

    def close(self) -> None:
        with self._lock:
            if self._fd >= 0:
                self._write_locked()
                os.close(self._fd)
                self._fd = -1

    def _write_locked(self) -> None:
        if self._count:
            self._write_bytes(self._buffer[: self._count])
            self._rows_written += self._count
            self._count = 0
        self._last_write = time.monotonic()

    def _write_bytes(self, block: np.ndarray) -> None:
        view = memoryview(block).cast("B")
        while len(view):
            written = os.write(self._fd, view)
            view = view[written:]


class RunLog:
    """Writer of one run folder. Use :meth:`create`; it is a context manager.

    >>> with RunLog.create("runs", name="demo", platform=platform) as log:   # doctest: +SKIP
    ...     ch = log.channel("plant", ["t", "x", "y"])
    ...     ch.append([0.0, 0.01, 0.0])
    ...     log.event(0.0, "start", "hello")
    """

    def __init__(self, folder: Path, *, meta: dict[str, Any], flush_interval: float = DEFAULT_FLUSH_INTERVAL,
                 background_flush: bool = True):
        self.folder = Path(folder)
        self.flush_interval = float(flush_interval)
        self.channels: dict[str, Channel] = {}
        self._meta = meta
        self._metrics: dict[str, Any] = {}
        self._start = time.monotonic()
        (self.folder / "channels").mkdir(parents=True, exist_ok=True)
        _write_atomic(self.folder / "meta.json", json.dumps(plain(meta), indent=2))
        self._events = open(self.folder / "events.jsonl", "a", buffering=1, encoding="utf-8")
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if background_flush:
            self._flusher = threading.Thread(target=self._flush_periodically, name="runlog-flush", daemon=True)
            self._flusher.start()

    @classmethod
    def create(cls, root: str | Path | None = None, name: str = "run", *, platform: Any = None,
               meta: dict[str, Any] | None = None, command: Sequence[str] | str | None = None,
               flush_interval: float = DEFAULT_FLUSH_INTERVAL, background_flush: bool = True) -> RunLog:
        """Make ``root/<UTC stamp>-<name>/`` and write config.toml and meta.json into it.

        Parameters
        ----------
        root : folder holding run folders (default :func:`default_root`).
        name : run name (letters, digits, ``_-.``), the folder is ``<stamp>-<name>`` (``-2``, ... if taken).
        platform : a :class:`magman.config.Platform`, written as config.toml (optional).
        meta : extra JSON-able facts (task, seed, plant mismatch, ...) merged into meta.json.
        command : the command line (default ``sys.argv``).
        flush_interval : seconds after which buffered rows are forced to the kernel.
        background_flush : run a daemon thread that flushes idle channels (needed for the 0.1 s crash
            guarantee when a channel stops receiving rows); a real-time loop may instead call
            :meth:`flush_due` in its idle time and pass False.
        """
        _check_name("run name", name)
        root = default_root() if root is None else Path(root)
        root.mkdir(parents=True, exist_ok=True)
        started = datetime.now(UTC)
        stem = f"{started:%Y%m%d-%H%M%S}-{name}"
        folder, suffix = root / stem, 1
        while True:
            try:
                folder.mkdir()
                break
            except FileExistsError:
                suffix += 1
                folder = root / f"{stem}-{suffix}"
        if command is None:
            command = sys.argv
        info: dict[str, Any] = {
            "name": name,
            "status": "running",
            "magman_version": magman.__version__,
            "git_commit": _git_commit(),
            "python": python_platform.python_version(),
            "numpy": np.__version__,
            "host": python_platform.node(),
            "pid": os.getpid(),
            "start_time": started.isoformat(),
            "start_unix": started.timestamp(),
            "command": command if isinstance(command, str) else " ".join(str(c) for c in command),
        }
        if platform is not None:
            from magman.config import to_toml

            (folder / "config.toml").write_text(to_toml(platform))
            info["platform"] = getattr(platform, "name", None)
        for key, value in (meta or {}).items():
            info[key] = value
        return cls(folder, meta=info, flush_interval=flush_interval, background_flush=background_flush)

    # -- writing ---------------------------------------------------------------------------------------
    def channel(self, name: str, columns: Sequence[str], *, buffer_rows: int = 1024) -> Channel:
        """A new channel with the given column names (returns the existing one if the columns match)."""
        with self._lock:
            self._check_open()
            existing = self.channels.get(name)
            if existing is not None:
                if existing.columns != tuple(columns):
                    raise MagmanError(f"channel {name!r} already exists with columns {list(existing.columns)}")
                return existing
            created = Channel(self.folder / "channels", name, columns, flush_interval=self.flush_interval,
                              buffer_rows=buffer_rows)
            self.channels[name] = created
            return created

    def event(self, t: float, kind: str, message: str = "", **fields: Any) -> None:
        """Append one event line: run time ``t`` (s), a short ``kind``, a human message, extra fields."""
        record = {"t": t, "kind": str(kind), "message": str(message), **fields, "wall": time.time()}
        line = json.dumps(plain(record)) + "\n"
        with self._lock:
            if self._events.closed:
                return
            self._events.write(line)

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """Merge ``metrics`` into metrics.json (rewritten atomically; NaN/inf become null)."""
        with self._lock:
            self._metrics.update(metrics)
            _write_atomic(self.folder / "metrics.json", json.dumps(plain(self._metrics), indent=2))

    def update_meta(self, **facts: Any) -> None:
        """Add facts to meta.json (rewritten atomically)."""
        with self._lock:
            self._meta.update(facts)
            _write_atomic(self.folder / "meta.json", json.dumps(plain(self._meta), indent=2))

    def save_figure(self, figure: Any, name: str, *, dpi: int = 120) -> Path:
        """Save a matplotlib figure as ``<name>.png`` in the run folder and return the path."""
        _check_name("figure", name)
        path = self.folder / f"{name}.png"
        figure.savefig(path, dpi=dpi, bbox_inches="tight")
        return path

    def flush(self) -> None:
        """Write every buffered row of every channel now."""
        for channel in list(self.channels.values()):
            channel.flush()

    def flush_due(self) -> None:
        """Write the channels whose oldest buffered row is older than ``flush_interval`` (cheap if none)."""
        now = time.monotonic()
        for channel in list(self.channels.values()):
            channel.flush_if_due(now)

    def stop_background_flush(self) -> None:
        """End the flusher thread; the caller then flushes (e.g. a real-time loop at the end of every tick).

        A real-time thread should not share the GIL with a normal-priority thread that the OS may
        deschedule while holding it (priority inversion).
        """
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join(timeout=1.0)
            self._flusher = None

    def close(self, status: str = "finished", error: str | None = None) -> None:
        """Flush and close everything; record the end time and status in meta.json. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join(timeout=1.0)
        for channel in list(self.channels.values()):
            channel.close()
        facts: dict[str, Any] = {
            "status": status,
            "end_time": datetime.now(UTC).isoformat(),
            "wall_duration": time.monotonic() - self._start,
            "rows": {name: ch.rows for name, ch in self.channels.items()},
        }
        if error:
            facts["error"] = error
        self.update_meta(**facts)
        with self._lock:
            self._events.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted", "KeyboardInterrupt")
        else:
            self.close("failed", f"{exc_type.__name__}: {exc}")

    def _check_open(self) -> None:
        if self._closed:
            raise MagmanError(f"run log {self.folder} is closed")

    def _flush_periodically(self) -> None:
        while not self._stop.wait(self.flush_interval / 2):
            self.flush_due()


# -- reading ---------------------------------------------------------------------------------------------
def read_channel(folder: Path, name: str) -> dict[str, np.ndarray]:
    """Columns of one channel as arrays; a partial trailing record (crash mid-write) is ignored."""
    header = json.loads((folder / f"{name}.json").read_text())
    columns = header["columns"]
    path = folder / f"{name}.f64"
    raw = np.fromfile(path, dtype=np.dtype(header["dtype"])) if path.exists() else np.zeros(0)
    rows = raw.size // len(columns)
    table = raw[: rows * len(columns)].reshape(rows, len(columns))
    return {column: np.ascontiguousarray(table[:, j]) for j, column in enumerate(columns)}


@dataclass
class Run:
    """A run folder read back: every channel, the events, metrics, platform and meta."""

    folder: Path
    meta: dict[str, Any]
    channels: dict[str, dict[str, np.ndarray]]
    events: list[dict[str, Any]]
    metrics: dict[str, Any]
    platform: Any = None
    figures: list[Path] = field(default_factory=list)

    @property
    def name(self) -> str:
        return str(self.meta.get("name", self.folder.name))

    @property
    def status(self) -> str:
        """"finished", "failed", "interrupted", or "running" (which after the fact means it crashed)."""
        return str(self.meta.get("status", "unknown"))

    def table(self, channel: str) -> tuple[list[str], np.ndarray]:
        """(columns, (n, len(columns)) array) of a channel."""
        columns = self.channels[channel]
        names = list(columns)
        return names, np.column_stack([columns[c] for c in names]) if names else np.zeros((0, 0))


def _read_json(path: Path, default: Any) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return default
    except json.JSONDecodeError as error:
        raise MagmanError(f"{path}: not valid JSON ({error})") from None


def read_events(path: Path) -> list[dict[str, Any]]:
    """Events of a run; a half-written last line (crash) is skipped."""
    events: list[dict[str, Any]] = []
    if not path.exists():
        return events
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return events


def open_run(folder: str | Path) -> Run:
    """Read a run folder written by :class:`RunLog` (also one that is still running or crashed)."""
    folder = Path(folder)
    if not (folder / "meta.json").is_file():
        raise MagmanError(f"run = {str(folder)!r}: not a run folder (no meta.json)")
    meta = _read_json(folder / "meta.json", {})
    channel_folder = folder / "channels"
    names = sorted(p.stem for p in channel_folder.glob("*.json")) if channel_folder.is_dir() else []
    channels = {name: read_channel(channel_folder, name) for name in names}
    platform = None
    if (folder / "config.toml").is_file():
        from magman import config

        platform = config.load(folder / "config.toml")
    return Run(
        folder=folder,
        meta=meta,
        channels=channels,
        events=read_events(folder / "events.jsonl"),
        metrics=_read_json(folder / "metrics.json", {}),
        platform=platform,
        figures=sorted(folder.glob("*.png")),
    )


@dataclass(frozen=True)
class RunInfo:
    """One line of a run listing (read from meta.json only, so listing many runs is cheap)."""

    folder: Path
    name: str
    start_time: str
    status: str
    wall_duration: float | None
    task: str | None
    """meta "task" or "scenario" (what the run did), if recorded."""


def list_runs(root: str | Path | None = None) -> list[RunInfo]:
    """Run folders under ``root`` (default :func:`default_root`), oldest first."""
    root = default_root() if root is None else Path(root)
    if not root.is_dir():
        return []
    infos = []
    for meta_path in root.glob("*/meta.json"):
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        infos.append(RunInfo(
            folder=meta_path.parent,
            name=str(meta.get("name", meta_path.parent.name)),
            start_time=str(meta.get("start_time", "")),
            status=str(meta.get("status", "unknown")),
            wall_duration=meta.get("wall_duration"),
            task=meta.get("task") or meta.get("scenario"),
        ))
    return sorted(infos, key=lambda info: (info.start_time, info.folder.name))


def resolve_run(spec: str | Path, root: str | Path | None = None, *, skip_replays: bool = False) -> Path:
    """A run folder from a path, a folder name under ``root``, a unique substring of one, or ``latest``.

    ``skip_replays`` (what ``magman replay`` asks for): ``latest`` means the newest closed-loop run
    that is not itself a replay (``magman replay latest`` twice replays the same run, not the first
    replay; a free-motion run has no camera frames to replay), and a substring that matches a run
    and its replays means the run; a replay named by its path or full folder name is still found.
    """
    path = Path(spec)
    if (path / "meta.json").is_file():
        return path
    root = default_root() if root is None else Path(root)
    if (root / str(spec) / "meta.json").is_file():
        return root / str(spec)
    runs = list_runs(root)
    if str(spec) in ("latest", "last"):
        candidates = [r for r in runs if not (skip_replays and (r.name.startswith("replay-") or r.task == "free"))]
        if candidates:
            return candidates[-1].folder
    found = [info for info in runs if str(spec) in info.folder.name]
    if skip_replays and any(not info.name.startswith("replay-") for info in found):
        found = [info for info in found if not info.name.startswith("replay-")]
    matches = [info.folder for info in found]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        shown = ", ".join(m.name for m in matches[:5])
        raise MagmanError(f"run = {str(spec)!r}: ambiguous, matches {len(matches)} runs ({shown}, ...)")
    raise MagmanError(f"run = {str(spec)!r}: no such run folder (looked in {root})")

