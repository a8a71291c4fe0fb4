"""What one episode of an env slot accumulates while it runs."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

from services.sim_env.rollout.recorder import EpisodeRecorder
from services.sim_env.rollout.transitions import TransitionQueue


@dataclass
class EpisodeRun:
    """What one episode accumulates while it runs."""

    episode_id: str
    seed: int
    recorder: EpisodeRecorder
    started_at: datetime
    recording: str
    """the recording's path relative to the workers' data_dir (``<node_id>/<episode_id>.mcap``): the name
    transitions and summaries carry, resolved by an edge whose recordings_dir is that data_dir"""
    queue: TransitionQueue = field(default_factory=TransitionQueue)
    decisions: int = 0
    interventions: int = 0
    intervention_steps: int = 0
    last_intervention: bool = False
    model_version: int = 0
    residual_version: int | None = None
