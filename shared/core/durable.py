"""Durable file writes: what is on disk after a crash is either the old file or the whole new one."""

from __future__ import annotations

import os
import uuid
from pathlib import Path


def write_synced(path: Path, data: bytes | memoryview) -> None:
    """Write `data` to `path` and fsync it (the directory entry is not synced: see `fsync_dir`)."""
    with path.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    """Make the entries of directory `path` (files created, renamed or removed in it) durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomically(path: Path, data: bytes | memoryview, tmp_dir: Path | None = None) -> None:
    """Write `data` to `path` so that `path` never holds a partial file, even across a crash: a synced
    temporary file in `tmp_dir` (default: beside `path`, same filesystem) renamed over it."""
    tmp_dir = path.parent if tmp_dir is None else tmp_dir
    tmp_dir.mkdir(parents=True, exist_ok=True)
    tmp = tmp_dir / f"{path.name}.{uuid.uuid4().hex}.part"
    try:
        write_synced(tmp, data)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
