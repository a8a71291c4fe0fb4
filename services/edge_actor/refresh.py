"""Replay refresh after a VLWA sync: relabel stored reference chunks and embeddings, or drop them.

The paper: "to keep off-policy optimization stable across such updates, we refresh the replay buffer
and warm up the actor-critic networks before resuming residual training". Every stored row carries the
VLWA's reference chunk and embedding for its observation and next observation; under a new VLWA both
are stale. Mode ``relabel`` asks the inference service (now serving the new version) for new labels of
the recorded observations (`Labeler`) and recomputes each row's low-dim action from its executed chunk;
rows whose recording cannot be read are dropped. Mode ``drop`` drops rollout rows and relabels only the
demonstrations (their recordings are always at hand). Either way, rollout rows collected more than
`max_staleness` VLWA versions before the new one are dropped: their actions answered a policy that is
gone, and a residual that learns from them learns to correct a base that no longer acts. Demonstrations
and the operator's interventions are kept at any age (the VLWA did not choose their actions). The
learner then warms the critic up.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from services.edge_actor.labels import Labeler, ReferenceLabel
from services.edge_actor.replay import ReplayBuffer
from shared.recording import EpisodeReadError, read_episode

log = logging.getLogger(__name__)

RefreshMode = Literal["relabel", "drop"]


@dataclass(frozen=True)
class RefreshReport:
    version: int
    mode: RefreshMode
    relabelled: int
    dropped: int
    """rows dropped for any reason (stale ones included)"""
    stale: int
    """rollout rows dropped for their age (collected more than max_staleness versions back)"""
    seconds: float


class Refresher:
    def __init__(self, labeler: Labeler, mode: RefreshMode, max_staleness: int | None = None) -> None:
        if max_staleness is not None and max_staleness < 0:
            raise ValueError(f"max_staleness must be >= 0 or None, got {max_staleness}")
        self.labeler = labeler
        self.mode = mode
        self.max_staleness = max_staleness

    def refresh(self, buffers: list[ReplayBuffer], version: int) -> RefreshReport:
        """Bring every row of `buffers` to VLWA `version` (raises if the service never serves it)."""
        t0 = time.monotonic()
        cache: dict[str, dict[int, ReferenceLabel] | None] = {}
        relabelled = dropped = stale = 0
        for buf in buffers:
            r, d, s = self._refresh_buffer(buf, version, cache)
            relabelled, dropped, stale = relabelled + r, dropped + d, stale + s
        report = RefreshReport(version, self.mode, relabelled, dropped, stale, time.monotonic() - t0)
        log.info(
            "replay refreshed to VLWA v%d (%s): %d rows relabelled, %d dropped (%d stale), %.1f s",
            version, self.mode, relabelled, dropped, stale, report.seconds,
        )  # fmt: skip
        return report

    def _refresh_buffer(
        self, buf: ReplayBuffer, version: int, cache: dict[str, dict[int, ReferenceLabel] | None]
    ) -> tuple[int, int, int]:
        n = len(buf)
        if n == 0:
            return 0, 0, 0
        sources, recordings = buf.text("source"), buf.text("recording")
        obs, nxt, done = buf.column("obs_step"), buf.column("next_obs_step"), buf.column("done")
        stale = self.stale(np.asarray(sources), buf.column("collected_version"), version)
        keep = ~stale
        by_recording: dict[str, list[int]] = defaultdict(list)
        for i in range(n):
            if stale[i]:
                continue
            if self.mode == "drop" and sources[i] != "demo":
                keep[i] = False
            else:
                by_recording[recordings[i]].append(i)
        for recording, rows in by_recording.items():
            steps = {int(obs[i]) for i in rows} | {int(nxt[i]) for i in rows if not done[i]}
            labels = self._labels(recording, steps, version, cache)
            if labels is None:
                keep[rows] = False
                continue
            ok = [i for i in rows if int(obs[i]) in labels and (done[i] or int(nxt[i]) in labels)]
            keep[sorted(set(rows) - set(ok))] = False
            if not ok:
                continue
            here = [labels[int(obs[i])] for i in ok]
            after = [labels[int(obs[i])] if done[i] else labels[int(nxt[i])] for i in ok]
            dims = list(buf.config.dims)
            buf.relabel(
                np.asarray(ok),
                reference=np.stack([lab.reference[:, dims] for lab in here]),
                embedding=np.stack([lab.embedding for lab in here]),
                next_reference=np.stack([lab.reference[:, dims] for lab in after]),
                next_embedding=np.stack([lab.embedding for lab in after]),
                model_version=min(lab.model_version for lab in here),
            )
        relabelled = int(keep.sum())
        dropped = buf.keep(keep)
        return relabelled, dropped, int(stale.sum())

    def stale(self, sources: NDArray[np.str_], collected: NDArray[np.int64], version: int) -> NDArray[np.bool_]:
        """Rows too old to keep under `version`: rollout rows collected more than max_staleness versions back."""
        if self.max_staleness is None:
            return np.zeros(len(sources), bool)
        return (sources == "online") & (version - collected > self.max_staleness)

    def _labels(
        self, recording: str, steps: set[int], version: int, cache: dict[str, dict[int, ReferenceLabel] | None]
    ) -> dict[int, ReferenceLabel] | None:
        """Labels of `steps` of a recording (steps outside it are left out); None if it cannot be read."""
        cached = cache.get(recording)
        if recording in cache and (cached is None or steps <= set(cached)):
            return cached
        try:
            ep = read_episode(Path(recording), images=True)
        except EpisodeReadError as exc:
            log.warning("refresh: dropping rows of %s: %s", recording, exc.reason)
            cache[recording] = None
            return None
        known = dict(cached or {})
        wanted = {t for t in steps if 0 <= t < ep.num_steps} - set(known)
        known |= self.labeler.label(ep, wanted, version=version)
        cache[recording] = known
        return known
