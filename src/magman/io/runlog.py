"""Crash-safe run logs: one folder per run, one append-only binary file per signal channel.

Layout of a run folder ``<root>/<YYYYmmdd-HHMMSS>-<name>/``::

    config.toml          the platform the run used (``magman.config.to_toml``), if one was given
    meta.json            software version, git commit, start/end time, command line, status, user meta
    channels/<c>.json    header of channel c: columns, dtype ("<f8"), record size in bytes
    channels/<c>.f64     records of channel c: little-endian float64, one row of len(columns) values each
    channels/<c>.crc     the checksum index of c.f64: per written block (first row, rows, CRC-32)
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

Why the checksums (integrity). A run log is evidence: a reader must never hand back bytes that are not
what the run wrote (a disk error, a truncated copy, bytes appended to a finished run) as if they were
data. Every block handed to the kernel gets a 16-byte entry in ``<c>.crc``: the block's first row,
its row count and the CRC-32 of its bytes (``zlib.crc32``, about 1 GB/s: a tick's block of a few
hundred bytes costs well under a microsecond). The entries are collected and written like the rows,
at most ``flush_interval`` after their block and at close, so a loop that writes a block per tick
pays no extra system call per tick.
:func:`open_run` checks every block against its entry, the entries against each other (contiguous
from row 0) and, for a run that closed, the row counts against ``meta.json``'s ``rows``. Rows that
fail are not returned; each problem is a :class:`Damage` naming the channel, the rows, the time
range around them and why. ``open_run`` refuses a damaged run by default (``damaged="flag"``
returns the verified rows and the list). Rows after the last entry of a run whose process died
(the last ``flush_interval`` or so of blocks, whose entries were still pending) are kept and
flagged as unverified.

A run's ``status`` in meta.json is ``running`` until the writer closes it; :func:`run_status` turns
``running`` into ``killed`` when the writing process (pid and start time, on this host) is gone.
"""

from __future__ import annotations

import json
import math
import os
import platform as python_platform
import re
import struct
import subprocess
import sys
import threading
import time
import zlib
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

CHECKSUM = "crc32-blocks"
"""The channel header's ``checksum`` value when ``<c>.crc`` holds an entry per written block."""
INDEX_ENTRY = struct.Struct("<QII")
"""One entry of a channel's checksum index: first row, row count, CRC-32 of the block's bytes."""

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
                 buffer_rows: int = 1024, checksums: bool = True):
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
        if checksums:
            header["checksum"] = CHECKSUM
        _write_atomic(folder / f"{name}.json", json.dumps(header, indent=1))
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._index_fd = (os.open(folder / f"{name}.crc", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                          if checksums else -1)
        self._index = bytearray()
        self._last_index_write = time.monotonic()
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

    def flush(self) -> None:
        """Hand every buffered row to the kernel now."""
        with self._lock:
            if self._fd >= 0:
                self._write_locked()

    def flush_if_due(self, now: float) -> None:
        """Write buffered rows (and checksum entries) if the oldest unwritten may be older than ``flush_interval``."""
        if (self._count and now - self._last_write >= self.flush_interval) or (
                self._index and now - self._last_index_write >= self.flush_interval):
            self.flush()

    def close(self) -> None:
        with self._lock:
            if self._fd >= 0:
                self._write_locked()
                os.close(self._fd)
                self._fd = -1
                if self._index_fd >= 0:
                    self._write_index()
                    os.close(self._index_fd)
                    self._index_fd = -1

    def _write_locked(self) -> None:
        if self._count:
            self._write_bytes(self._buffer[: self._count])
            self._count = 0
        now = time.monotonic()
        self._last_write = now
        if self._index and now - self._last_index_write >= self.flush_interval:
            self._write_index()

    def _write_bytes(self, block: np.ndarray) -> None:
        """Write the rows of ``block`` (C-contiguous), then their checksum entry."""
        rows = len(block)
        if not rows:
            return
        data = memoryview(block).cast("B")
        view = data
        while len(view):
            written = os.write(self._fd, view)
            view = view[written:]
        if self._index_fd >= 0:
            self._index += INDEX_ENTRY.pack(self._rows_written, rows, zlib.crc32(data))
        self._rows_written += rows

    def _write_index(self) -> None:
        """Hand the pending checksum entries to the kernel (every ``flush_interval``, and on close)."""
        view = memoryview(self._index)
        while len(view):
            view = view[os.write(self._index_fd, view):]
        del view
        self._index.clear()
        self._last_index_write = time.monotonic()


class RunLog:
    """Writer of one run folder. Use :meth:`create`; it is a context manager.

    >>> with RunLog.create("runs", name="demo", platform=platform) as log:   # doctest: +SKIP
    ...     ch = log.channel("plant", ["t", "x", "y"])
    ...     ch.append([0.0, 0.01, 0.0])
    ...     log.event(0.0, "start", "hello")
    """

    def __init__(self, folder: Path, *, meta: dict[str, Any], flush_interval: float = DEFAULT_FLUSH_INTERVAL,
                 background_flush: bool = True, checksums: bool = True):
        self.folder = Path(folder)
        self.flush_interval = float(flush_interval)
        self.checksums = bool(checksums)
        self._stop_logged = False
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
               flush_interval: float = DEFAULT_FLUSH_INTERVAL, background_flush: bool = True,
               checksums: bool = True) -> RunLog:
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
        checksums : write each channel's checksum index (see the module docstring); off only to measure
            what it costs.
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
        return cls(folder, meta=info, flush_interval=flush_interval, background_flush=background_flush,
                   checksums=checksums)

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
                              buffer_rows=buffer_rows, checksums=self.checksums)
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
            if kind == "stop":
                self._stop_logged = True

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
        if status == "interrupted" and not self._stop_logged:
            # stopped before the loop could log its own stop (set-up, warm-up): say so in the events
            self.event(time.monotonic() - self._start, "stop", error or "interrupted", cause="signal")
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
@dataclass(frozen=True)
class Damage:
    """Rows of a channel (or lines of the events) that failed a check, and the time range around them."""

    channel: str
    first: int
    """First damaged row (0-based; for ``events`` the line number)."""
    stop: int
    """One past the last damaged row."""
    reason: str
    after: float | None = None
    """Time of the last good row before the damage (None: from the start)."""
    before: float | None = None
    """Time of the first good row after it (None: to the end)."""
    unverified: bool = False
    """Rows kept but not covered by a checksum: the tail of a run whose process died mid-write."""

    def time_range(self) -> str:
        after = "the start" if self.after is None else f"t = {self.after:.4f} s"
        before = "the end" if self.before is None else f"t = {self.before:.4f} s"
        return f"between {after} and {before}"

    def describe(self) -> str:
        rows = "lines" if self.channel == "events" else "rows"
        span = f"{rows} {self.first}-{self.stop - 1}" if self.stop - self.first > 1 else f"{rows[:-1]} {self.first}"
        return f"{self.channel}: {span} ({self.time_range()}): {self.reason}"


def _time_column(columns: Sequence[str]) -> int | None:
    for name in ("t", "arrival"):
        if name in columns:
            return list(columns).index(name)
    return None


def _damage_times(table: np.ndarray, good: np.ndarray, column: int | None, first: int, stop: int
                  ) -> tuple[float | None, float | None]:
    if column is None:
        return None, None
    before_rows = np.flatnonzero(good[:first])
    after_rows = np.flatnonzero(good[stop:])
    after = float(table[before_rows[-1], column]) if len(before_rows) else None
    before = float(table[stop + after_rows[0], column]) if len(after_rows) else None
    return after, before


def _channel_header(folder: Path, name: str) -> dict[str, Any]:
    header = _read_json(folder / f"{name}.json", None)
    columns = header.get("columns") if isinstance(header, dict) else None
    if (not isinstance(columns, list) or not columns or not all(isinstance(c, str) for c in columns)
            or header.get("dtype") != RECORD_DTYPE.str
            or header.get("record_bytes") != RECORD_DTYPE.itemsize * len(columns)):
        raise MagmanError(f"{folder / (name + '.json')}: not a channel header (columns, dtype \"<f8\", "
                          "record_bytes); the channel cannot be read")
    return header


def _checked_blocks(raw: bytes, rows: int, record: int, index: bytes) -> tuple[np.ndarray, list[tuple[int, int, str]],
                                                                             int]:
    """Rows whose block matches its checksum entry; the failed spans; the rows covered by the index."""
    good = np.zeros(rows, dtype=bool)
    problems: list[tuple[int, int, str]] = []
    covered = 0
    for offset in range(0, len(index) - INDEX_ENTRY.size + 1, INDEX_ENTRY.size):
        first, count, crc = INDEX_ENTRY.unpack_from(index, offset)
        if first != covered or count == 0:
            problems.append((covered, rows, "checksum index damaged (entries not contiguous)"))
            return good, problems, rows
        stop = first + count
        if stop > rows:
            if first < rows:
                problems.append((first, rows, f"block of {count} rows cut short (file truncated)"))
            problems.append((rows, stop, "rows missing (file truncated)"))
            return good, problems, stop
        if zlib.crc32(raw[first * record: stop * record]) == crc:
            good[first:stop] = True
        else:
            problems.append((first, stop, "checksum mismatch"))
        covered = stop
    return good, problems, covered


def read_channel(folder: Path, name: str, *, closed: bool = False, expected_rows: int | None = None
                 ) -> tuple[dict[str, np.ndarray], list[Damage]]:
    """Columns of one channel (only rows that pass the checks) and the damage found.

    ``closed``: the run was closed by its writer, so every row must be covered by a checksum entry
    and ``expected_rows`` (meta.json's count) must match. A partial trailing record (a crash
    mid-write) carries no value and is ignored.
    """
    header = _channel_header(folder, name)
    columns = header["columns"]
    width = len(columns)
    record = int(header["record_bytes"])
    path = folder / f"{name}.f64"
    raw = path.read_bytes() if path.exists() else b""
    rows = len(raw) // record
    table = np.frombuffer(raw, dtype=RECORD_DTYPE, count=rows * width).reshape(rows, width)
    damage: list[tuple[int, int, str, bool]] = []
    if header.get("checksum") == CHECKSUM:
        index_path = folder / f"{name}.crc"
        index = index_path.read_bytes() if index_path.exists() else b""
        good, problems, covered = _checked_blocks(raw, rows, record, index)
        damage += [(first, stop, reason, False) for first, stop, reason in problems]
        if covered < rows:
            if closed:
                damage.append((covered, rows, "rows without a checksum (written after the run closed?)", False))
            else:
                good[covered:rows] = True
                damage.append((covered, rows, "not yet covered by a checksum (the writer stopped mid-block)", True))
    else:  # a log from before the checksums: nothing to verify against
        good = np.ones(rows, dtype=bool)
        covered = rows
    if closed and expected_rows is not None:
        total = max(rows, covered)
        if expected_rows > total:
            damage.append((total, expected_rows, f"rows missing (meta.json records {expected_rows})", False))
        elif expected_rows < rows:
            extra = [(a, b) for a, b, _, _ in damage if b > expected_rows]
            if not extra:
                damage.append((expected_rows, rows, f"rows beyond the {expected_rows} meta.json records", False))
            good[expected_rows:] = False
    column = _time_column(columns)
    found = []
    for first, stop, reason, kept in sorted(damage):
        after, before = _damage_times(table, good, column, min(first, rows), min(stop, rows))
        found.append(Damage(name, first, stop, reason, after, before, unverified=kept))
    kept_table = table[good]
    return {c: np.ascontiguousarray(kept_table[:, j]) for j, c in enumerate(columns)}, found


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
    damage: list[Damage] = field(default_factory=list)
    """What failed the checks (empty for an intact run); see :func:`open_run`."""

    @property
    def name(self) -> str:
        return str(self.meta.get("name", self.folder.name))

    @property
    def status(self) -> str:
        """"finished", "failed", "interrupted", "killed" (its process died) or "running"."""
        return run_status(self.meta)

    @property
    def damaged(self) -> bool:
        """Some data failed the checks (rows refused); an unverified tail alone does not count."""
        return any(not d.unverified for d in self.damage)

    def table(self, channel: str) -> tuple[list[str], np.ndarray]:
        """(columns, (n, len(columns)) array) of a channel."""
        columns = self.channels[channel]
        names = list(columns)
        return names, np.column_stack([columns[c] for c in names]) if names else np.zeros((0, 0))


def _process_alive(pid: Any, started: Any) -> bool:
    """Whether process ``pid`` exists, is not a zombie, and is the one that started at ``started`` (unix s)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, belongs to someone else
    except OSError:
        return False
    try:  # Linux: state and start time of the process, to tell a reused pid apart
        stat = Path(f"/proc/{pid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] in ("Z", "X"):
            return False
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime"))
        process_start = boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
        if isinstance(started, (int, float)) and process_start > started + 2.0:
            return False  # a younger process has the pid now
    except (OSError, ValueError, IndexError, StopIteration):
        pass
    return True


def run_status(meta: dict[str, Any]) -> str:
    """meta.json's status, with ``running`` turned into ``killed`` when its process is gone.

    Only decided on the host that wrote the run (another host's pid means nothing here).
    """
    status = str(meta.get("status", "unknown"))
    if status != "running" or meta.get("host") != python_platform.node():
        return status
    return "running" if _process_alive(meta.get("pid"), meta.get("start_unix")) else "killed"


def _read_json(path: Path, default: Any) -> Any:
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        return default
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise MagmanError(f"{path}: damaged, not valid JSON ({error})") from None
    except RecursionError:
        raise MagmanError(f"{path}: damaged, nested too deeply") from None


def read_events_checked(path: Path) -> tuple[list[dict[str, Any]], list[Damage]]:
    """Events of a run and the lines that are not JSON objects (a half-written last line is skipped)."""
    events: list[dict[str, Any]] = []
    bad: list[int] = []
    if not path.exists():
        return events, []
    lines = path.read_bytes().split(b"\n")
    last = len(lines) - 1 if lines[-1] else len(lines) - 2  # the last line with content
    times: list[float | None] = []
    for number, line in enumerate(lines):
        if not line:
            continue
        try:
            event = json.loads(line.decode("utf-8"))
            if not isinstance(event, dict):
                raise ValueError
        except (ValueError, UnicodeDecodeError, RecursionError):
            if number != last:
                bad.append(number)
                times.append(None)
            continue
        events.append(event)
        t = event.get("t")
        times.append(float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None)
    damage = []
    for number in bad:
        position = [i for i, line in enumerate(lines) if line][:len(times)].index(number)
        after = next((t for t in reversed(times[:position]) if t is not None), None)
        before = next((t for t in times[position + 1:] if t is not None), None)
        damage.append(Damage("events", number, number + 1, "not a JSON event line", after, before))
    return events, damage


def read_events(path: Path) -> list[dict[str, Any]]:
    """Events of a run; a half-written last line (crash) is skipped, so are damaged lines."""
    return read_events_checked(path)[0]


def open_run(folder: str | Path, *, damaged: str = "refuse") -> Run:
    """Read a run folder written by :class:`RunLog` (also one that is still running or crashed).

    Every channel is checked (module docstring). ``damaged="refuse"`` (default) raises a
    ``MagmanError`` listing each damaged channel, its rows and time range; ``damaged="flag"``
    returns the rows that passed and the damage in ``Run.damage``.
    """
    if damaged not in ("refuse", "flag"):
        raise ValueError(f"damaged = {damaged!r}: 'refuse' or 'flag'")
    folder = Path(folder)
    if not (folder / "meta.json").is_file():
        raise MagmanError(f"run = {str(folder)!r}: not a run folder (no meta.json)")
    meta = _read_json(folder / "meta.json", {})
    if not isinstance(meta, dict):
        raise MagmanError(f"{folder / 'meta.json'}: damaged, not a JSON object")
    status = run_status(meta)
    closed = status in ("finished", "failed", "interrupted")
    expected = meta.get("rows") if isinstance(meta.get("rows"), dict) else {}
    channel_folder = folder / "channels"
    names = sorted(p.stem for p in channel_folder.glob("*.json")) if channel_folder.is_dir() else []
    channels = {}
    damage: list[Damage] = []
    for name in names:
        rows = expected.get(name)
        channels[name], found = read_channel(channel_folder, name, closed=closed,
                                             expected_rows=rows if isinstance(rows, int) else None)
        damage += found
    if closed:
        for name in sorted(set(expected) - set(names)):
            damage.append(Damage(str(name), 0, int(expected[name] or 0) or 1, "channel missing (no header)"))
    events, event_damage = read_events_checked(folder / "events.jsonl")
    damage += event_damage
    platform = None
    if (folder / "config.toml").is_file():
        from magman import config

        platform = config.load(folder / "config.toml")
    run = Run(
        folder=folder,
        meta=meta,
        channels=channels,
        events=events,
        metrics=_read_json(folder / "metrics.json", {}),
        platform=platform,
        figures=sorted(folder.glob("*.png")),
        damage=damage,
    )
    if damaged == "refuse" and run.damaged:
        raise MagmanError(damage_message(run))
    return run


def damage_message(run: Run, most: int = 4) -> str:
    """One line naming the damaged channels, their rows and time ranges."""
    refused = [d for d in run.damage if not d.unverified]
    shown = "; ".join(d.describe() for d in refused[:most])
    more = f"; and {len(refused) - most} more" if len(refused) > most else ""
    return (f"run {run.folder.name} is damaged: {shown}{more} (`magman runs show` lists it; the files are left "
            "as they are)")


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
            meta = json.loads(meta_path.read_bytes().decode("utf-8"))
        except OSError:
            continue
        except (ValueError, RecursionError):
            meta = None
        if not isinstance(meta, dict):
            infos.append(RunInfo(meta_path.parent, meta_path.parent.name, "", "damaged", None, None))
            continue
        infos.append(RunInfo(
            folder=meta_path.parent,
            name=str(meta.get("name", meta_path.parent.name)),
            start_time=str(meta.get("start_time", "")),
            status=run_status(meta),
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

