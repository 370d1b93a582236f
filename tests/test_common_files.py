"""common.files: a file is replaced whole or not at all, with the permissions asked for."""

from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

import pytest
from repo_paths import REPO

from common.files import atomic_write, replacing


def test_text_and_bytes_replace_the_file_and_leave_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "eval.json"
    assert atomic_write(path, "± 1\n") == path
    assert path.read_bytes() == "± 1\n".encode()
    atomic_write(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json"]


def test_a_failed_write_leaves_the_old_contents(tmp_path: Path) -> None:
    path = tmp_path / "state.npz"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), replacing(path) as f:
        f.write(b"half of the new")
        raise RuntimeError("killed")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz"]


def test_the_mode_is_the_files_whatever_the_umask_or_a_stale_temporary_file(tmp_path: Path) -> None:
    secret = tmp_path / "key.pem"
    (tmp_path / "key.pem.tmp").write_bytes(b"stale")
    (tmp_path / "key.pem.tmp").chmod(0o644)
    atomic_write(secret, b"secret", mode=0o600)
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600 and secret.read_bytes() == b"secret"
    # under a strict umask (in a process of its own: the umask is the whole process's)
    code = ("import os, sys; os.umask(0o077); from common.files import atomic_write; "
            "atomic_write(sys.argv[1] + '/cert.pem', b'cert', mode=0o644); "
            "atomic_write(sys.argv[1] + '/plain.txt', 'x')")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, check=True, timeout=60)
    assert stat.S_IMODE((tmp_path / "cert.pem").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode) == 0o600  # no mode: what open() gives
