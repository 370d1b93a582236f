"""Whole-file replacement: a reader sees a file's old contents or its new ones, never half of either.

The new contents go to a temporary file beside the target (`<name>.tmp`, same folder, so the same file
system), which `os.replace` then renames over the target in one step. A process killed while writing
leaves the target as it was (and at most a stale `<name>.tmp`, overwritten by the next write).

    atomic_write(out / "eval.json", json.dumps(doc, indent=1))      # text (UTF-8) or bytes
    with replacing(out / "state.npz") as f:                         # a binary handle, for writers
        np.savez(f, **arrays)                                       # that take one (numpy, torch)
    atomic_write(key_file, pem, mode=0o600)                         # created with these permissions
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def replacing(path: str | os.PathLike[str], mode: int | None = None) -> Iterator[IO[bytes]]:
    """A binary file handle whose contents replace `path` when the block ends; if the block raises,
    `path` is left as it was and the temporary file is removed.

    `mode`: the permission bits the file is created with (e.g. 0o600 for a secret); None gives what
    `open` gives (0o666 less the umask)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666 if mode is None else mode)
    try:
        if mode is not None:
            os.fchmod(fd, mode)  # a stale temporary file keeps its old bits through O_CREAT
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike[str], data: bytes | str, mode: int | None = None) -> Path:
    """Replace `path` with `data` (a str is written as UTF-8) in one step; returns `path`."""
    with replacing(path, mode) as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def numbered_files(folder: Path, pattern: str) -> list[tuple[int, Path]]:
    """(round, path) of the files in `folder` matching `pattern` whose name ends in -NNN, by round number
    (round-1000 after round-999); a name that does not end in a number is not a round's file."""
    found = ((p.stem.rsplit("-", 1)[-1], p) for p in Path(folder).glob(pattern))
    return sorted((int(r), p) for r, p in found if r.isdigit())
