"""A directory of episode files: iterate the readable ones, skip and report the rest."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from shared.recording.reader import Episode, EpisodeReadError, read_episode

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkippedFile:
    path: Path
    reason: str


def episode_files(directory: str | os.PathLike[str]) -> list[Path]:
    """Finished episode files under ``directory`` (recursively), sorted by path."""
    root = Path(directory)
    if not root.is_dir():
        raise NotADirectoryError(f"episode directory {root} does not exist")
    return sorted(p for p in root.rglob("*.mcap") if not p.name.startswith("."))


def unfinished_files(directory: str | os.PathLike[str]) -> list[Path]:
    """Temporary files of episodes whose writer never closed (a crash or a kill)."""
    return sorted(Path(directory).rglob(".*.mcap.partial"))


def iter_episodes(
    directory: str | os.PathLike[str],
    images: bool = True,
    depth: bool | None = None,
    skipped: list[SkippedFile] | None = None,
) -> Iterator[Episode]:
    """Yield every readable episode; an unreadable or unfinished file is logged, appended to
    ``skipped`` (when given) and passed over, so one bad file never stops a dataset from loading."""
    for path in unfinished_files(directory):
        _skip(skipped, SkippedFile(path, "unfinished: writer never closed it"))
    for path in episode_files(directory):
        try:
            yield read_episode(path, images=images, depth=depth)
        except EpisodeReadError as e:
            _skip(skipped, SkippedFile(path, e.reason))


def load_dataset(
    directory: str | os.PathLike[str], images: bool = True, depth: bool | None = None
) -> tuple[list[Episode], list[SkippedFile]]:
    """All readable episodes in memory, and the files that were skipped (with why)."""
    skipped: list[SkippedFile] = []
    episodes = list(iter_episodes(directory, images=images, depth=depth, skipped=skipped))
    return episodes, skipped


def _skip(skipped: list[SkippedFile] | None, item: SkippedFile) -> None:
    log.warning("skipping episode %s: %s", item.path, item.reason)
    if skipped is not None:
        skipped.append(item)
