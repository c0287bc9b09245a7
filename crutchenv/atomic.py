"""Atomic file writes: a temporary file in the target's folder, fsync, rename.

Every file the package writes (solutions, gains, figures, videos, tables, JSON
reports, the plugin library) goes through here, so a crash or an error never
leaves a half-written file behind and never replaces a good file with a bad
one: on any failure the temporary file is removed and the target is untouched.

    with replacing("videos/low.mp4") as tmp:     # tmp keeps the suffix (.mp4)
        encode(tmp)                               # any writer that takes a path
    write_file("a.npz", lambda f: np.savez(f, x=x))
    write_text("index.csv", text)
    write_json("report.json", report, indent=2)
"""

from __future__ import annotations

import json
import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator


@contextmanager
def replacing(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path`, renamed over it when the block succeeds.

    The temporary name ends in `path`'s own suffix (writers such as ffmpeg or
    ``numpy.savez`` go by it); it is fsynced before the rename, and the folder
    after it.  If the block raises, the temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)


def write_file(path: str | os.PathLike, write: Callable[[BinaryIO], Any]) -> Path:
    """Write `path` atomically; ``write`` receives the open binary file."""
    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            write(f)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically."""
    return write_file(path, lambda f: f.write(text.encode("utf-8")))


def write_json(path: str | os.PathLike, obj: Any, **dump_kwargs) -> Path:
    """Write `obj` as JSON to `path` atomically (``json.dumps`` keyword arguments)."""
    return write_text(path, json.dumps(obj, **dump_kwargs))


def _fsync_file(path: Path) -> None:
    """fsync a written file; an I/O error here is a failed write and propagates."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    """Best-effort fsync of a folder, so that the rename is durable (some file
    systems refuse to fsync a folder: that is no failed write)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
