"""Files that are never half-written, and their hashes.

A write goes to a temporary file in the target directory, is fsynced and then renamed over the
target, so a reader (or a user after a crash) sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from commplan_study.errors import BadInput


def check_output_file(out: Path, suffix: str, *, field: str, overwrite: bool = True) -> None:
    """An output file the user named (as `field`): not a directory, in a directory that exists
    and is writable, and (unless `overwrite`) not an existing file; BadInput otherwise, before any
    work starts."""
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise BadInput(f"is a directory, expected a file name ending in {suffix}", field=field,
                       value=out)
    if out.exists() and not overwrite:
        raise BadInput("already exists; not overwritten (the overwrite option replaces it)",
                       field=field, value=out)
    if not parent.is_dir():
        raise BadInput(f"directory {parent} does not exist", field=field, value=out)
    if not os.access(parent, os.W_OK):
        raise BadInput(f"directory {parent} is not writable", field=field, value=out)


def sha256_file(path: str | os.PathLike) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def fsync_dir(path: str | os.PathLike) -> None:
    """Make a rename in directory `path` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    # the only portable way to read the umask is to set it; set it straight back
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def _temp(path: Path, data: bytes, mode: int) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes it 0600; an ordinary data file gets the mode open() would give it
        # (0644 under umask 022, private under umask 077)
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def write_all(directory: str | os.PathLike, files: dict[str, bytes], *,
              mode: int | None = None) -> None:
    """Write every file to a temp file first and rename only when all are written, so that an
    error (disk full, permission) leaves the previous result set, not a mix of half-files. The
    files get `mode` (default: what open() would give them under the umask)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    temps: dict[Path, Path] = {}
    mode = 0o666 & ~_umask() if mode is None else mode
    try:
        for name, data in files.items():
            target = directory / name
            temps[target] = _temp(target, data, mode)
        for target, tmp in temps.items():
            os.replace(tmp, target)
        fsync_dir(directory)
    finally:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)  # left over only when a step failed


def write_atomic(path: str | os.PathLike, data: bytes, *, mode: int | None = None) -> None:
    path = Path(path)
    write_all(path.parent, {path.name: data}, mode=mode)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_atomic(path, text.encode("utf-8"))


def replace_block(text: str, begin: str, end: str, block: str, *, field: str, value) -> str:
    """`text` with the part from the line `begin` to the line `end` (both kept) replaced by
    `begin`, `block`, `end`: how a generated page goes into a hand-written README. BadInput
    (naming `field` = `value`) unless each marker occurs exactly once, `begin` first."""
    i, j = text.find(begin), text.find(end)
    if text.count(begin) != 1 or text.count(end) != 1 or j < i:
        raise BadInput(f"expected one generated block, the lines {begin!r} and {end!r}",
                       field=field, value=value)
    return text[:i] + marked_block(begin, end, block) + text[j + len(end):]


def marked_block(begin: str, end: str, block: str) -> str:
    return begin + "\n" + block.rstrip("\n") + "\n" + end


def publish_block(readme: Path, begin: str, end: str, block: str, docs: dict[str, bytes], *,
                  field: str) -> list[Path]:
    """Write `docs` (name -> bytes) into `docs/` beside `readme` and replace the README's block
    between the lines `begin` and `end` by `block` (replace_block); the README is read first, so
    a bad README (BadInput naming `field`) leaves everything as it was. Returns what was written."""
    readme = Path(readme)
    new = replace_block(read_with_block(readme, begin, end, field=field), begin, end, block,
                        field=field, value=readme)
    folder = readme.parent / "docs"
    write_all(folder, docs)
    write_all(readme.parent, {readme.name: new.encode("utf-8")})
    return [folder / name for name in docs] + [readme]


def read_with_block(readme: Path, begin: str, end: str, *, field: str) -> str:
    """The text of `readme`, which must hold one block between the lines `begin` and `end`;
    BadInput (naming `field`) if it cannot be read or does not: checked before long work starts
    and again when its result is written."""
    try:
        text = Path(readme).read_text(encoding="utf-8")
    except OSError as exc:
        raise BadInput(f"cannot read ({exc.strerror})", field=field, value=readme) from None
    replace_block(text, begin, end, "", field=field, value=readme)
    return text
