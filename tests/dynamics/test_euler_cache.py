"""The Euler-angle model's generated code is written owner-only and checked against its hash before import."""

import hashlib
import os

import pytest

from magman.dynamics.euler_sympy import read_verified, write_private
from magman.errors import MagmanError

SOURCE = b"VALUE = 42\n"


def test_written_owner_only_with_its_hash(tmp_path):
    path = tmp_path / "generated" / "model.py"
    write_private(path, SOURCE)
    assert os.stat(path.parent).st_mode & 0o777 == 0o700
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert path.with_suffix(".sha256").read_text() == hashlib.sha256(SOURCE).hexdigest()
    assert read_verified(path) == SOURCE


def test_changed_content_or_hash_or_permissions_are_not_imported(tmp_path):
    path = tmp_path / "generated" / "model.py"
    write_private(path, SOURCE)
    path.write_bytes(b"import os; os.system('rm -rf /')\n")  # content changed behind our back
    assert read_verified(path) is None
    write_private(path, SOURCE)
    path.with_suffix(".sha256").write_text("0" * 64)
    assert read_verified(path) is None
    write_private(path, SOURCE)
    os.chmod(path, 0o644)  # readable by others: not what write_private made
    assert read_verified(path) is None
    assert read_verified(tmp_path / "generated" / "missing.py") is None


def test_a_folder_others_may_write_to_is_refused(tmp_path):
    folder = tmp_path / "generated"
    folder.mkdir(mode=0o700)
    os.chmod(folder, 0o777)
    with pytest.raises(MagmanError, match="writable by nobody else"):
        read_verified(folder / "model.py")
