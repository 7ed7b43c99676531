"""A study folder: the spec it runs, and its results as Parquet files that are only ever added.

Layout::

    DIR/study.json            name, spec hash, scenario, created (written once; a folder holds one spec)
    DIR/spec.toml             the spec as given
    DIR/results/part-*.parquet    rows of episodes, one row per episode
    DIR/results/merged-*.parquet  the parts of finished sessions, merged (their footer names the parts)

Rows reach disk in part files written to a temporary name and renamed, so a file is whole or
absent: a driver killed at any instant loses only the rows not yet written (their episodes run
again on resume) and never leaves half a file. At the end of a session the parts are merged
into one file whose metadata lists them, then the parts are deleted; a reader ignores parts a
merged file lists, so a kill between the two steps gives no duplicates either.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from magman.errors import MagmanError

from .spec import StudySpec

MERGED_PARTS = b"magman.merged_parts"


def _write_table(table: pa.Table, path: Path) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, temporary)
    os.replace(temporary, path)


def rows_table(rows: list[dict[str, Any]]) -> pa.Table:
    """A table of rows with possibly different columns (missing values are null)."""
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    return pa.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows])


class StudyFolder:
    """The results of one spec in one folder."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.results = self.root / "results"

    # ------------------------------------------------------------ create / open
    @classmethod
    def for_spec(cls, root: Path, spec: StudySpec, spec_text: str) -> StudyFolder:
        """Open ``root`` for ``spec``: create it, or continue it if it holds the same spec (same hash).

        A folder of another spec is refused: results are never mixed or overwritten.
        """
        folder = cls(root)
        info_path = folder.root / "study.json"
        if info_path.exists():
            info = folder.info()
            if info.get("spec_hash") != spec.spec_hash():
                raise MagmanError(f"{root}: holds study {info.get('name')!r} (spec hash {info.get('spec_hash')}), "
                                  f"not this spec ({spec.spec_hash()}); give another --out")
            return folder
        if folder.root.exists() and any(folder.root.iterdir()):
            raise MagmanError(f"{root}: exists and is not a study folder; give another --out")
        folder.results.mkdir(parents=True, exist_ok=True)
        (folder.root / "spec.toml").write_text(spec_text)
        info = {"name": spec.name, "scenario": spec.scenario, "spec_hash": spec.spec_hash(),
                "created_unix": time.time(), "cells": len(spec.cells)}
        temporary = info_path.with_name(".study.json.tmp")
        temporary.write_text(json.dumps(info, indent=2))
        os.replace(temporary, info_path)
        return folder

    @classmethod
    def existing(cls, root: Path) -> StudyFolder:
        folder = cls(root)
        if not (folder.root / "study.json").exists():
            raise MagmanError(f"{root}: not a study folder (no study.json)")
        return folder

    def info(self) -> dict[str, Any]:
        return json.loads((self.root / "study.json").read_text())

    def spec(self) -> StudySpec:
        from .spec import load_spec

        return load_spec(self.root / "spec.toml")

    # ------------------------------------------------------------ files
    def _covered(self) -> set[str]:
        """Names of the parts that merged files already hold."""
        covered: set[str] = set()
        for path in self.results.glob("merged-*.parquet"):
            metadata = pq.read_schema(path).metadata or {}
            covered.update(json.loads(metadata.get(MERGED_PARTS, b"[]")))
        return covered

    def _files(self) -> list[Path]:
        """The result files that count: merged files, and parts no merged file lists."""
        covered = self._covered()
        parts = [p for p in sorted(self.results.glob("part-*.parquet")) if p.name not in covered]
        return sorted(self.results.glob("merged-*.parquet")) + parts

    def append(self, rows: list[dict[str, Any]]) -> Path | None:
        """Write ``rows`` as one new part file (whole or not at all)."""
        if not rows:
            return None
        path = self.results / f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        _write_table(rows_table(rows), path)
        return path

    def done_keys(self) -> set[int]:
        """Keys of the episodes with a row (reads only the key column)."""
        keys: set[int] = set()
        for path in self._files():
            keys.update(pq.read_table(path, columns=["key"]).column("key").to_pylist())
        return keys

    def table(self, columns: Iterable[str] | None = None) -> pa.Table | None:
        """Every row (None before the first is written)."""
        files = self._files()
        if not files:
            return None
        tables = [pq.read_table(p) for p in files]
        table = pa.concat_tables(tables, promote_options="permissive")
        return table.select(list(columns)) if columns is not None else table

    def merge(self) -> Path | None:
        """Merge the current part files into one (see the module docstring); returns the merged file."""
        covered = self._covered()
        for stale in self.results.glob("part-*.parquet"):  # left by a kill between merging and deleting
            if stale.name in covered:
                stale.unlink(missing_ok=True)
        parts = [p for p in self._files() if p.name.startswith("part-")]
        if len(parts) < 2:
            return None
        # one part in memory at a time: the schema is unified from the footers first
        schema = pa.unify_schemas([pq.read_schema(p) for p in parts], promote_options="permissive")
        metadata = dict(schema.metadata or {})
        metadata[MERGED_PARTS] = json.dumps([p.name for p in parts]).encode()
        schema = schema.with_metadata(metadata)
        path = self.results / f"merged-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        temporary = path.with_name(f".{path.name}.tmp")
        with pq.ParquetWriter(temporary, schema) as writer:
            for part in parts:
                table = pq.read_table(part)
                columns = [table.column(f.name).cast(f.type) if f.name in table.column_names
                           else pa.nulls(table.num_rows, f.type) for f in schema]
                writer.write_table(pa.Table.from_arrays(columns, schema=schema))
        os.replace(temporary, path)
        for part in parts:
            part.unlink(missing_ok=True)
        return path
