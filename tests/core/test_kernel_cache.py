"""The compiled-kernel cache follows the package's sources: an edit anywhere starts a fresh folder."""

import os

from magman import kernel_cache


def _package(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "layout.py").write_text("OFFSET = 3\n")
    return package


def test_the_hash_changes_with_any_source_file_and_only_then(tmp_path):
    package = _package(tmp_path)
    first = kernel_cache.source_hash(package)
    assert kernel_cache.source_hash(package) == first
    (package / "__pycache__").mkdir()
    (package / "__pycache__" / "x.py").write_text("ignored")  # caches are not sources
    assert kernel_cache.source_hash(package) == first
    (package / "sub" / "layout.py").write_text("OFFSET = 4\n")  # a constant another module's kernel freezes
    assert kernel_cache.source_hash(package) != first


def test_configure_uses_a_folder_per_version_and_keeps_a_few(tmp_path, monkeypatch):
    package = _package(tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)
    folders = []
    for k in range(kernel_cache.KEPT_VERSIONS + 3):
        (package / "sub" / "layout.py").write_text(f"OFFSET = {k}\n")
        folder = kernel_cache.configure(package)
        monkeypatch.delenv("NUMBA_CACHE_DIR")
        folders.append(folder)
        assert folder.is_dir() and folder.parent == package / "__pycache__"
        assert numba.config.CACHE_DIR == str(folder)
        os.utime(folder, (1000 + k, 1000 + k))
    assert len(set(folders)) == len(folders)
    left = sorted(p.name for p in (package / "__pycache__").glob("numba-*"))
    assert len(left) == kernel_cache.KEPT_VERSIONS + 1 and folders[-1].name in left


def test_a_cache_folder_chosen_by_the_user_is_left_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert kernel_cache.configure(_package(tmp_path)) is None
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")
