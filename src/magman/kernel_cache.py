"""Where numba keeps magman's compiled kernels: a folder per version of the package's sources.

numba's on-disk cache (``cache=True``) checks only the source file that defines a kernel. Many of
magman's kernels compile in code from other modules (``packing``'s field views, a layout's offsets
frozen as constants, the allocation's solver stages, the camera model's ray helpers), so after an
edit to such a module a cached caller would silently keep running the old code. Keying the cache
folder by a hash of every source file of the package makes any edit start a fresh cache, which
numba then fills as the kernels are first called; unchanged sources share one folder across
processes (test workers, ``magman`` commands started by tests, study workers).

The folder is ``__pycache__/numba-<hash>`` next to the package (or under the user's cache folder
when the package is not writable); the newest few are kept, older ones removed. A user who sets
``NUMBA_CACHE_DIR`` keeps full control: nothing is changed then.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

#: Cache folders of other source versions kept (a test run of another checkout may still use one).
KEPT_VERSIONS = 4


def source_hash(package: Path) -> str:
    """A short hash of the package's Python sources (paths and contents, in a fixed order)."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(str(path.relative_to(package)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _writable_root(package: Path) -> Path:
    root = package / "__pycache__"
    try:
        root.mkdir(exist_ok=True)
        probe = root / ".write-test"
        probe.touch()
        probe.unlink()
        return root
    except OSError:
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "magman"
        base.mkdir(parents=True, exist_ok=True)
        return base


def _prune(root: Path, current: Path) -> None:
    versions = sorted((p for p in root.glob("numba-*") if p.is_dir() and p != current),
                      key=lambda p: p.stat().st_mtime, reverse=True)
    for old in versions[KEPT_VERSIONS:]:
        shutil.rmtree(old, ignore_errors=True)


def configure(package: Path | None = None) -> Path | None:
    """Point numba's cache at this source version's folder (unless NUMBA_CACHE_DIR is set); returns it."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    package = Path(__file__).resolve().parent if package is None else package
    try:
        root = _writable_root(package)
        folder = root / f"numba-{source_hash(package)}"
        folder.mkdir(exist_ok=True)
        os.utime(folder)  # most recently used first when pruning
        _prune(root, folder)
    except OSError:
        return None  # numba's default (next to each source file) still works
    os.environ["NUMBA_CACHE_DIR"] = str(folder)  # processes started from here inherit it
    try:
        import numba

        numba.config.CACHE_DIR = str(folder)  # numba may already have read the environment
    except ImportError:
        pass
    return folder
