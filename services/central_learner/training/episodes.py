"""Which episodes (and which of their steps) a stage trains on, from a curation manifest or directories.

With a manifest (`services.central_learner.curate`), a stage reads the kept episodes routed to its
channel and skips their invalid steps. Without one, every complete episode of the directories is used;
the explicit channel then takes robot episodes and human clips whose mean pose confidence reaches
`Selection.min_confidence` (the same rule curation's routing applies).

`data_hash` identifies the data a stage read; it goes into every stage manifest.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.central_learner.training.recipe import DataSource, Selection
from shared.recording import Episode, EpisodeReadError, episode_files, read_episode

Span = tuple[int, int]


@dataclass(frozen=True)
class EpisodeRef:
    path: Path
    source: str
    task: str
    split: str
    num_steps: int
    spans: tuple[Span, ...]
    """Half-open step ranges that may be used."""

    def usable(self) -> np.ndarray:
        """(num_steps,) bool."""
        mask = np.zeros(self.num_steps, bool)
        for s, e in self.spans:
            mask[s:e] = True
        return mask


def select_episodes(data: DataSource, selection: Selection) -> list[EpisodeRef]:
    """The episodes of `selection`, sorted by path, at most `episodes_per_group` per (source, task), of
    which the first `shares[source]` (rounded up)."""
    refs = list(_from_manifest(data.manifest, selection) if data.manifest else _from_dirs(data.dirs, selection))
    refs.sort(key=lambda r: str(r.path))
    groups: dict[tuple[str, str], list[EpisodeRef]] = {}
    for r in refs:
        groups.setdefault((r.source, r.task), []).append(r)
    for (source, _), group in groups.items():
        del group[selection.episodes_per_group or len(group) :]
        if source in selection.shares:
            del group[math.ceil(selection.shares[source] * len(group)) :]
    kept = {id(r) for group in groups.values() for r in group}
    refs = [r for r in refs if id(r) in kept]
    if not refs:
        where = data.manifest or ", ".join(map(str, data.dirs))
        raise ValueError(
            f"no episodes in {where} match sources {list(selection.sources)}, splits {list(selection.splits)}, "
            f"tasks {list(selection.tasks) if selection.tasks else 'all'} ({selection.channel} channel)"
        )
    return refs


def _wanted(selection: Selection, source: str, task: str, split: str) -> bool:
    return (
        source in selection.sources
        and split in selection.splits
        and (selection.tasks is None or task in selection.tasks)
    )


def _from_manifest(path: Path, selection: Selection) -> Iterator[EpisodeRef]:
    from services.central_learner.curation.manifest import DatasetManifest, spans_from_mask

    manifest = DatasetManifest.load(path)
    for record in manifest.kept(selection.channel):
        episode_path = manifest.episode_path(record, path)
        # The manifest records embodiment and task; the split is only in the episode's metadata.
        if record.embodiment not in selection.sources or (selection.tasks and record.task not in selection.tasks):
            continue
        split = read_episode(episode_path, images=False).meta.split
        if not _wanted(selection, record.embodiment, record.task, split):
            continue
        spans = spans_from_mask(record.valid_mask())
        if spans:
            yield EpisodeRef(episode_path, record.embodiment, record.task, split, record.num_steps, spans)


def _from_dirs(dirs: tuple[Path, ...], selection: Selection) -> Iterator[EpisodeRef]:
    for directory in dirs:
        for path in episode_files(directory):
            try:
                ep = read_episode(path, images=False)
            except EpisodeReadError:
                continue  # unreadable files are the curation screen's business; training skips them
            meta = ep.meta
            if (
                ep.status != "complete"
                or ep.num_steps < 2
                or not _wanted(selection, meta.embodiment, meta.task, meta.split)
            ):
                continue
            if selection.channel == "explicit" and not explicit_ok(ep, selection.min_confidence):
                continue
            yield EpisodeRef(path, meta.embodiment, meta.task, meta.split, ep.num_steps, ((0, ep.num_steps),))


def explicit_ok(ep: Episode, min_confidence: float) -> bool:
    """Robot episodes always; human clips only with a reliable pose track."""
    if ep.confidence is None:
        return True
    return bool(np.nanmean(np.nan_to_num(ep.confidence, nan=0.0)) >= min_confidence)


def data_hash(data: DataSource, refs: list[EpisodeRef]) -> str:
    """sha256 over the manifest file (when used) and every selected file's name, size and spans."""
    h = hashlib.sha256()
    if data.manifest is not None:
        h.update(Path(data.manifest).read_bytes())
    for r in refs:
        h.update(f"{r.path.name}\t{r.path.stat().st_size}\t{r.spans}\n".encode())
    return h.hexdigest()


def load(ref: EpisodeRef, depth: bool = False) -> Episode:
    return read_episode(ref.path, images=True, depth=depth)
