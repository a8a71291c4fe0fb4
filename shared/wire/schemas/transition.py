"""What a rollout worker streams to its edge actor: one transition per executed chunk, and episode summaries."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field

from shared.wire.schemas.arrays import NDArray
from shared.wire.schemas.common import Id


class ObsRef(BaseModel):
    """Where the full observation lives: a step of the episode's MCAP recording."""

    recording: str = Field(description="file name of the episode's MCAP recording")
    step: int = Field(ge=0)


class Transition(BaseModel):
    """One decision of the chunked policy: state, what the VLWA proposed, what was executed, what followed.

    Arrays: `state`/`next_state` native (d_e,); `reference_action` the VLWA's canonical chunk (H, 130);
    `executed_action` the canonical chunk actually executed (K, 130), K = executed prefix length;
    `residual` the residual policy's low-dimensional action (zeros when it did not act).
    """

    edge_id: Id
    env_id: Id
    episode_id: Id
    step: int = Field(ge=0, description="decision index within the episode")
    task: str
    embodiment: str
    obs_ref: ObsRef
    state: NDArray
    embedding: NDArray
    reference_action: NDArray
    executed_action: NDArray
    residual: NDArray
    intervention: bool
    reward: float
    done: bool
    truncated: bool = Field(False, description="done because the step limit ended the episode, not success")
    progress: float = Field(ge=0.0, le=1.0)
    subtask: int = Field(ge=0)
    phase: str = Field(description="task phase, for gating the residual policy")
    next_state: NDArray | None = None
    next_embedding: NDArray | None = None
    next_reference_action: NDArray | None = None
    next_phase: str | None = None
    model_version: int
    residual_version: int | None = None


class EpisodeSummary(BaseModel):
    """Sent by a rollout worker when an episode ends (or is cut short)."""

    edge_id: Id
    env_id: Id
    episode_id: Id
    task: str
    embodiment: str
    split: str
    seed: int
    steps: int = Field(ge=0)
    task_score: float = Field(ge=0.0, le=100.0)
    success: bool
    complete: bool = Field(description="False if the episode was cut short (crash, stop); never a success")
    interventions: int = Field(ge=0, description="number of intervention segments")
    intervention_steps: int = Field(ge=0)
    recording: str
    model_version: int
    residual_version: int | None = None
    started_at: datetime
    ended_at: datetime
