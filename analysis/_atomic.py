"""Atomic file writes: temp files in the target directory, then renames.

A reader (or a user after a crash) sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
    # the only portable way to read the umask is to set it; set it straight back
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def _temp(path: Path, data: bytes, mode: int) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; the renamed file should have the mode open() would give it
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def write_all(directory: str | os.PathLike, files: dict[str, bytes]) -> None:
    """Write every file to a temp file first and rename only when all are written, so that an
    error (disk full, permission) leaves the previous result set, not a mix of half-files."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    temps: dict[Path, Path] = {}
    mode = 0o666 & ~_umask()
    try:
        for name, data in files.items():
            target = directory / name
            temps[target] = _temp(target, data, mode)
        for target, tmp in temps.items():
            os.replace(tmp, target)
    finally:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)  # left over only when a step failed


def write_text(path: str | os.PathLike, text: str) -> None:
    path = Path(path)
    write_all(path.parent, {path.name: text.encode("utf-8")})
