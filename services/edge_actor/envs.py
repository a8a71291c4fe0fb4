"""What the edge knows about its environments and recent episodes (read by the operator API).

Rollout transitions say where each environment is (task, episode, step, progress, phase); accepted
operator commands say who holds it (takeover) and whether it is paused or stopped. Summaries of
finished episodes are kept in a bounded, newest-last list with their intervention segments and any
operator label. Everything is guarded by one lock: the Zenoh threads write, the API threads read.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from datetime import UTC, datetime

from pydantic import BaseModel, Field

from shared.wire.schemas.forwarding import InterventionSegment
from shared.wire.schemas.operator import EmergencyStop, Pause, Release, Resume, Takeover
from shared.wire.schemas.transition import EpisodeSummary, Transition

ALL_ENVS = "all"


@dataclass(frozen=True)
class Rates:
    success: float
    """succeeded, with or without the operator's help"""
    interventions: float
    """had at least one intervention"""
    autonomous: float
    """succeeded without any intervention: what the policy does alone"""
    episodes: int


class EnvInfo(BaseModel):
    env_id: str
    worker: str | None = Field(None, description="rollout worker process: workers name their envs <node_id>.<i>")
    task: str | None = None
    embodiment: str | None = None
    episode_id: str | None = None
    step: int = 0
    progress: float = 0.0
    subtask: int = 0
    phase: str | None = None
    intervention: bool = Field(False, description="the last transition was an intervention")
    takeover: str | None = Field(None, description="operator holding a takeover of this environment")
    paused: bool = False
    estopped: bool = False
    last_seen: datetime | None = None
    live: bool = Field(False, description="a transition arrived within the edge's env_stale_s")


class EpisodeRecord(BaseModel):
    summary: EpisodeSummary
    segments: list[InterventionSegment] = Field(default_factory=list)
    label: bool | None = Field(None, description="the operator's success label, if any")
    forwarded: bool = False

    @property
    def success(self) -> bool:
        return self.summary.success if self.label is None else self.label


class EnvTable:
    def __init__(self, *, stale_s: float = 30.0, max_episodes: int = 500) -> None:
        self._lock = threading.Lock()
        self._envs: dict[str, EnvInfo] = {}
        self._seen: dict[str, float] = {}
        self._episodes: OrderedDict[str, EpisodeRecord] = OrderedDict()
        self.stale_s = stale_s
        self.max_episodes = max_episodes

    # ----- writers -------------------------------------------------------------------------------

    def observe(self, t: Transition) -> None:
        with self._lock:
            env = self._envs.get(t.env_id) or EnvInfo(env_id=t.env_id)
            self._envs[t.env_id] = env.model_copy(
                update={
                    "worker": t.env_id.rsplit(".", 1)[0] if "." in t.env_id else None,
                    "task": t.task,
                    "embodiment": t.embodiment,
                    "episode_id": t.episode_id,
                    "step": t.step,
                    "progress": t.progress,
                    "subtask": t.subtask,
                    "phase": t.phase,
                    "intervention": t.intervention,
                    "last_seen": datetime.now(UTC),
                }
            )
            self._seen[t.env_id] = time.monotonic()

    def finish(self, record: EpisodeRecord) -> None:
        with self._lock:
            self._episodes[record.summary.episode_id] = record
            self._episodes.move_to_end(record.summary.episode_id)
            while len(self._episodes) > self.max_episodes:
                self._episodes.popitem(last=False)

    def update_episode(self, episode_id: str, **changes: object) -> EpisodeRecord | None:
        with self._lock:
            record = self._episodes.get(episode_id)
            if record is None:
                return None
            self._episodes[episode_id] = record.model_copy(update=changes)
            return self._episodes[episode_id]

    def apply(self, command: Takeover | Release | Pause | Resume | EmergencyStop) -> None:
        """Record the effect of an accepted command (env_id None: every known environment)."""
        with self._lock:
            targets = (
                list(self._envs) if getattr(command, "env_id", None) is None else [command.env_id]  # type: ignore[attr-defined]
            )
            for env_id in targets:
                env = self._envs.get(env_id) or EnvInfo(env_id=env_id)
                if isinstance(command, Takeover):
                    env = env.model_copy(update={"takeover": command.operator})
                elif isinstance(command, Release):
                    env = env.model_copy(update={"takeover": None})
                elif isinstance(command, Pause):
                    env = env.model_copy(update={"paused": True})
                elif isinstance(command, Resume):
                    env = env.model_copy(update={"paused": False, "estopped": False})
                else:
                    env = env.model_copy(update={"paused": True, "estopped": True})
                self._envs[env_id] = env

    # ----- readers -------------------------------------------------------------------------------

    def get(self, env_id: str) -> EnvInfo | None:
        with self._lock:
            env = self._envs.get(env_id)
            return None if env is None else self._with_live(env)

    def envs(self) -> list[EnvInfo]:
        with self._lock:
            return [self._with_live(e) for _, e in sorted(self._envs.items())]

    def episodes(self, limit: int = 100) -> list[EpisodeRecord]:
        with self._lock:
            return list(self._episodes.values())[-limit:]

    def episode(self, episode_id: str) -> EpisodeRecord | None:
        with self._lock:
            return self._episodes.get(episode_id)

    def rates(self, window: int, model_version: int | None = None) -> Rates:
        """Rates over the last `window` complete episodes (of `model_version` only, when given)."""
        with self._lock:
            recent = [
                r for r in self._episodes.values()
                if r.summary.complete and (model_version is None or r.summary.model_version == model_version)
            ][-window:]  # fmt: skip
        n = len(recent)
        if not n:
            return Rates(0.0, 0.0, 0.0, 0)
        return Rates(
            success=sum(r.success for r in recent) / n,
            interventions=sum(r.summary.interventions > 0 for r in recent) / n,
            autonomous=sum(r.success and r.summary.interventions == 0 for r in recent) / n,
            episodes=n,
        )

    def _with_live(self, env: EnvInfo) -> EnvInfo:
        seen = self._seen.get(env.env_id)
        return env.model_copy(update={"live": seen is not None and time.monotonic() - seen < self.stale_s})
