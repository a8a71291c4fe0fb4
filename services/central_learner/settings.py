"""Settings of the central learner (``TANDEM_CENTRAL_*``).

Nested blocks (``outer_loop``, ``finetune``, ``evaluation``, ``mixing``) are JSON in the environment
(``TANDEM_CENTRAL_OUTER_LOOP='{"every_successes": 5}'``) or dotted flags (``--outer-loop.every-successes 5``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.wire.settings import RedisSettings, SecretSettings, ZenohSettings, load_secrets


class MixingRatios(BaseModel):
    """Relative weights of the aggregated dataset's sources in each fine-tuning set (renormalised over the
    sources that hold data)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    post_training: float = Field(0.5, ge=0, description="the post-training (curated) demonstrations")
    rollouts: float = Field(0.3, ge=0, description="successful rollouts forwarded by the edges")
    interventions: float = Field(0.2, ge=0, description="the operators' intervention segments")

    @model_validator(mode="after")
    def _some_weight(self) -> MixingRatios:
        if self.post_training + self.rollouts + self.interventions <= 0:
            raise ValueError("mixing: at least one ratio must be positive")
        return self

    def as_dict(self) -> dict[str, float]:
        return {"post_training": self.post_training, "rollouts": self.rollouts, "interventions": self.interventions}


class OuterLoopConfig(BaseModel):
    """When a fine-tuning round runs, and when its candidate is published."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(True, description="run fine-tuning rounds (off: intake, node view and dashboard only)")
    every_successes: int = Field(20, ge=1, description="a round once this many new successful episodes arrived")
    every_minutes: float | None = Field(
        30.0, gt=0, description="... or once this long has passed since the last round (with any new episode)"
    )
    min_new_episodes: int = Field(1, ge=1, description="the time trigger needs at least this many new episodes")
    margin: float = Field(
        0.05,
        ge=-1.0,
        le=1.0,
        description="publish only if the candidate's success rate is >= the current one's minus this margin",
    )
    gate: Literal["margin", "tasks"] = Field(
        "margin",
        description="margin: success rate >= the current's minus `margin`; tasks: better on the target task and not "
        "worse beyond noise (one-sided Fisher p >= `alpha`) on every guard task (shared.evaluation.gate)",
    )
    alpha: float = Field(0.05, gt=0, lt=1, description="tasks gate: significance of 'worse' on a guard task")
    min_trials: int = Field(20, ge=1, description="tasks gate: seeds per task below which nothing is published")
    check_interval_s: float = Field(1.0, gt=0, description="how often the triggers are checked")


class FinetuneConfig(BaseModel):
    """One VLWA update (stage-3 formulation: flow matching + FAST + VQA losses of `VLWAPolicy.loss`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    samples: int = Field(256, ge=1, description="training samples drawn from the mix per round")
    steps: int = Field(50, ge=1, description="optimiser steps per round")
    batch_size: int = Field(16, ge=1, description="samples per step (all ranks together)")
    lr: float = Field(1e-4, gt=0, description="AdamW learning rate")
    weight_decay: float = Field(0.0, ge=0)
    grad_clip: float = Field(1.0, gt=0, description="max global gradient norm")
    warmup: int = Field(0, ge=0, description="linear warm-up steps of the learning rate (a fresh AdamW state)")
    min_lr_ratio: float = Field(1.0, ge=0, le=1, description="after warm-up, cosine decay to lr * this (1: constant)")
    anchor: float = Field(
        0.0,
        ge=0,
        description="weight of the distillation toward the base on the set's post-training samples, which then "
        "train on it instead of on their demonstrations (0: off)",
    )
    merge: float = Field(
        1.0, gt=0, le=1, description="candidate = base + merge * (updated - base): below 1 interpolates toward the base"
    )
    l2_base: float = Field(
        0.0,
        ge=0,
        description="weight of the squared distance of the trained weights to the base's, summed (L2-SP; 0: off)",
    )
    trainable: Literal["all", "expert"] = Field(
        "all", description="what the update trains: the VLM, expert and heads, or the action expert alone"
    )
    seed: int = Field(0, ge=0)
    nproc: int = Field(1, ge=1, le=64, description="torchrun processes (DDP ranks) on this machine")
    backend: Literal["auto", "gloo", "nccl"] = Field("auto", description="auto: NCCL with GPUs, else gloo")
    timeout_s: float = Field(3600.0, gt=0, description="an update running longer than this is stopped")


class EvaluationConfig(BaseModel):
    """Closed-loop trials of a policy in simulation on held-out seeds (never used for training data)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    embodiment: str = "arm7"
    task: str = Field("cube_in_bin", description="the target task of the outer loop")
    split: str = Field("seen", description="the target task's split")
    guard_tasks: list[str] = Field(
        default_factory=list, description="post-training tasks a candidate must not forget (the tasks gate)"
    )
    guard_split: str = Field("seen", description="the split the guard tasks are evaluated on (post-training's)")
    seeds: list[int] = Field(default_factory=lambda: [100_000, 100_001, 100_002, 100_003], min_length=1)
    max_steps: int | None = Field(None, ge=1, description="steps per trial (default: the task's limit)")
    chunk_steps: int = Field(4, ge=1, description="steps of each predicted chunk executed before replanning")


class CentralSettings(BaseSettings):
    """The outer loop, the versioned weight registry and the weight-sync dashboard."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_CENTRAL_", extra="ignore")

    node_id: str = Field("central-0", description="this node's id (also the stream consumer's name)")
    host: str = Field("127.0.0.1", description="dashboard / admin API bind address")
    port: int = Field(8200, ge=1, le=65535, description="dashboard / admin API port")
    data_dir: Path = Field(Path("var/central"), description="datasets, checkpoints and the artifact store")
    log_level: str = Field("INFO", description="logging level")
    artifact_dir: Path | None = Field(
        None, description="content-addressed weight blobs (may be a shared volume); default <data-dir>/artifacts"
    )
    weights_chunk_bytes: int = Field(
        1 << 20, ge=4096, le=64 << 20, description="bytes per chunk served by the weight-blob queryable"
    )
    weights_inline_max_bytes: int = Field(
        0, ge=0, le=16 << 20, description="announce blobs up to this size inline (0: always fetch in chunks)"
    )
    max_upload_bytes: int = Field(
        2 << 30, ge=1, description="largest weight blob the admin API accepts (bigger uploads get 413)"
    )
    initial_checkpoint: Path | None = Field(
        None, description="policy directory published as version 1 when the registry has no current version"
    )
    post_training_dir: Path | None = Field(None, description="post-training episodes (MCAP) for the mix")
    post_training_manifest: Path | None = Field(
        None, description="a curation manifest: its kept 'explicit' episodes and valid steps are the post-training data"
    )
    mixing: MixingRatios = Field(default_factory=MixingRatios)
    outer_loop: OuterLoopConfig = Field(default_factory=OuterLoopConfig)
    finetune: FinetuneConfig = Field(default_factory=FinetuneConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)
    intake_block_ms: int = Field(1000, ge=1, le=60_000, description="longest a stream read waits for entries")
    intake_claim_idle_ms: int = Field(
        60_000, ge=0, description="claim other consumers' pending entries idle this long (a consumer that died)"
    )
    node_stale_s: float = Field(10.0, gt=0, description="a node without a heartbeat this long is shown stale")
    heartbeat_interval_s: float = Field(2.0, gt=0, description="seconds between this node's heartbeats")
    dashboard_interval_s: float = Field(1.0, gt=0, description="how often the dashboard stream sends changes")
    torch_threads: int = Field(1, ge=1, le=256, description="intra-op threads for evaluation in this process")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    redis: RedisSettings = Field(default_factory=RedisSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)

    @property
    def artifact_root(self) -> Path:
        return self.artifact_dir or self.data_dir / "artifacts"

    @property
    def episodes_dir(self) -> Path:
        """Forwarded episodes, stored durably by the intake."""
        return self.data_dir / "episodes"

    @property
    def checkpoints_dir(self) -> Path:
        """Unpacked versions and fine-tuned candidates."""
        return self.data_dir / "checkpoints"
