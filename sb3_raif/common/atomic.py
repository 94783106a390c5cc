"""Atomic file writes and clear errors for unreadable saves.

A save killed midway (a crash, a kill, a full disk) must leave the previous file intact: every
writer here writes a temporary file in the target's folder, flushes it to disk, then renames it
over the target (``os.replace`` is atomic on POSIX and Windows within one file system).
"""

from __future__ import annotations

import os
import pathlib
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["atomic_path", "atomic_write_text", "check_model_zip", "resolve_save_path"]


def resolve_save_path(path: str | os.PathLike, suffix: str) -> pathlib.Path:
    """The file SB3's ``save`` writes for ``path``: ``suffix`` appended when the name has none."""
    final = pathlib.Path(path)
    if final.suffix == "" and suffix:
        final = pathlib.Path(f"{final}.{suffix}")
    return final


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[pathlib.Path]:
    """Yield a temporary path to write; on success it replaces ``path`` (with SB3's ``suffix`` rule).

    On an exception the temporary file is removed and the old file, if any, stays as it was.
    """
    final = resolve_save_path(path, suffix)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    tmp = pathlib.Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def check_model_zip(path: str | os.PathLike) -> pathlib.Path:
    """The model file SB3's ``load`` would open for ``path``, checked to be a complete SB3 zip.

    :raises FileNotFoundError: neither ``path`` nor ``path.zip`` exists
    :raises ValueError: the file is not a zip archive (e.g. truncated by an interrupted copy), a
        member fails its CRC check, or the archive lacks SB3's ``data`` member
    """
    candidate = pathlib.Path(path)
    if not candidate.is_file():
        with_suffix = pathlib.Path(f"{candidate}.zip")
        if not with_suffix.is_file():
            raise FileNotFoundError(f"no model file at {candidate} (nor {with_suffix})")
        candidate = with_suffix
    try:
        with zipfile.ZipFile(candidate) as archive:
            names = archive.namelist()
            broken = archive.testzip()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as error:
        raise ValueError(
            f"{candidate} is not a readable model file: expected the zip archive that model.save() "
            f"writes, but {error} (truncated by an interrupted save or copy?)"
        ) from error
    if broken is not None:
        raise ValueError(f"{candidate} is corrupted: its member {broken!r} fails the CRC check")
    if "data" not in names:
        raise ValueError(f"{candidate} is a zip archive but not a saved model: it has no 'data' member")
    return candidate
