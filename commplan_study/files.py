"""Files that are never half-written, and their hashes; and which file a recorded trial replays.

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
        raise BadInput(
            f"is a directory, expected a file name ending in {suffix}", field=field, value=out
        )
    if out.exists() and not overwrite:
        raise BadInput(
            "already exists; not overwritten (--overwrite replaces it)",
            field=field,
            value=out,
        )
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


def write_all(
    directory: str | os.PathLike, files: dict[str, bytes], *, mode: int | None = None
) -> None:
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
        raise BadInput(
            f"expected one generated block, the lines {begin!r} and {end!r}",
            field=field,
            value=value,
        )
    return text[:i] + marked_block(begin, end, block) + text[j + len(end) :]


def marked_block(begin: str, end: str, block: str) -> str:
    return begin + "\n" + block.rstrip("\n") + "\n" + end


def block_home(readme: str | os.PathLike, begin: str, end: str, *, field: str) -> tuple[Path, str]:
    """Where the generated block between the lines `begin` and `end` lives, and that file's text:
    `readme` itself or one of the Markdown pages in `docs/` beside it (a block moves into docs/
    with the prose that reads it, and its command follows it there); exactly one of them holds
    it. BadInput (naming `field`) otherwise: checked before long work starts and again when its
    result is written."""
    readme = Path(readme)
    if not readme.is_file():
        raise BadInput("no such file", field=field, value=readme)
    homes = []
    for path in [readme, *sorted((readme.parent / "docs").glob("*.md"))]:
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise BadInput(f"cannot read ({exc.strerror})", field=field, value=path) from None
        if begin in text or end in text:
            homes.append((path, text))
    if len(homes) != 1:
        where = ", ".join(str(h) for h, _ in homes) if homes else "none of them"
        raise BadInput(
            f"expected one generated block, the lines {begin!r} and {end!r}, in it or "
            f"in one of the docs/*.md beside it (found in {where})",
            field=field,
            value=readme,
        )
    path, text = homes[0]
    replace_block(text, begin, end, "", field=field, value=path)
    return path, text


def write_block(page: str | os.PathLike, begin: str, end: str, text: str, *, field: str) -> Path:
    """Replace the generated block between the lines `begin` and `end`, wherever it lives beside
    `page` (`block_home`), by `text`: a table with no figure of its own (`pipeline.beside`,
    `benchmarks.heterogeneity --update-readme`). Returns the file written."""
    home, old = block_home(page, begin, end, field=field)
    new = replace_block(old, begin, end, text, field=field, value=home)
    write_all(home.parent, {home.name: new.encode("utf-8")})
    return home


def publish_block(
    readme: str | os.PathLike,
    begin: str,
    end: str,
    render,
    figure: str,
    docs: dict[str, bytes],
    *,
    field: str,
) -> list[Path]:
    """The one way a generated page goes into the documentation (`replicate`, `sweep` and
    `power --update-readme`): write `docs` (name -> bytes) into `docs/` beside `readme` and
    replace the block between the lines `begin` and `end`, wherever it lives (`block_home`), by
    `render(href)`, `href` being the figure `docs/FIGURE` as seen from that file. Everything is
    read and checked first, so a bad README (BadInput naming `field`) leaves everything as it
    was. Returns what was written."""
    readme = Path(readme)
    home, text = block_home(readme, begin, end, field=field)
    folder = readme.parent / "docs"
    href = Path(os.path.relpath(folder / figure, home.parent)).as_posix()
    new = replace_block(text, begin, end, render(href), field=field, value=home)
    write_all(folder, docs)
    write_all(home.parent, {home.name: new.encode("utf-8")})
    return [folder / name for name in docs] + [home]


def recording_for(path: str, log_name: str) -> Path:
    """The recording a trial replays: the file itself, or the same-named log in a directory."""
    p = Path(path)
    if p.is_dir():
        p = p / log_name
        if not p.is_file():
            raise BadInput(
                f"no recording {log_name} in that directory",
                field="human",
                value=f"recorded:{path}",
            )
    return p
