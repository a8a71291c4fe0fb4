"""Settings of the edge actor (``TANDEM_EDGE_*``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from services.edge_actor.td3 import TD3Config
from shared.vlwa.residual import ResidualConfig
from shared.wire.settings import RedisSettings, SecretSettings, ZenohSettings, load_secrets


class EdgeSettings(BaseSettings):
    """The inner loop: receives rollouts, trains the residual actor-critic, hosts the operator API."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_EDGE_", extra="ignore")

    node_id: str = Field("edge-0", description="this edge's id (also the residual adapter's name)")
    host: str = Field("127.0.0.1", description="operator API bind address")
    port: int = Field(8100, ge=1, le=65535, description="operator API port")
    data_dir: Path = Field(Path("var/edge"), description="checkpoints, the forwarding outbox, adapter blobs")
    log_level: str = Field("INFO", description="logging level")
    public_url: str | None = Field(None, description="URL announced in heartbeats (default http://host:port)")
    inference_url: str = Field("http://127.0.0.1:8000", description="inference service (labels demos, relabels)")
    recordings_dir: Path | None = Field(
        None,
        description="the rollout workers' data_dir (a shared volume): a transition's or summary's recording "
        "(<worker>/<episode>.mcap) is found under it; relabelling after a VLWA sync and forwarding need it",
    )
    demos_dir: Path | None = Field(None, description="post-training demonstrations (MCAP) loaded into the prior buffer")
    demo_stride: int = Field(4, ge=1, le=256, description="demonstration steps per transition (the executed prefix)")
    max_demo_episodes: int | None = Field(None, ge=1, description="load at most this many demonstrations")
    gate_phases: list[str] = Field(
        default_factory=lambda: ["*"],
        description="task phases in which the residual acts and its actor learns (JSON list; '*' = every phase)",
    )
    refresh_mode: Literal["relabel", "drop"] = Field(
        "relabel", description="after a VLWA sync: relabel stored rows through the inference service, or drop them"
    )
    refresh_max_staleness: int | None = Field(
        1,
        ge=0,
        description="after a VLWA sync, rollout rows collected more than this many versions before the new one "
        "are dropped (demonstrations and interventions are kept; null: keep every age)",
    )
    label_noise_scale: float = Field(
        1.0, ge=0.0, le=1.0, description="VLWA flow-noise scale of relabels and demonstration labels (the workers')"
    )
    # Defaults: the inner loop's measured best (explore 0.1 of the bound, a pull of 10 toward the operator).
    residual: ResidualConfig = Field(
        default_factory=lambda: ResidualConfig(explore_std=0.1),
        description="the residual actor (JSON: knots, bound, hidden, explore_std, ...)",
    )
    td3: TD3Config = Field(default_factory=lambda: TD3Config(intervention_bc=10.0))
    online_capacity: int = Field(100_000, ge=1, description="rows of the rollout replay buffer")
    prior_capacity: int = Field(100_000, ge=1, description="rows of the demonstration + intervention buffer")
    publish_every: int = Field(100, ge=1, description="actor updates between adapter publications")
    checkpoint_interval_s: float = Field(30.0, gt=0, description="seconds between checkpoints (and one at shutdown)")
    forward_mode: Literal["bytes", "path"] = Field(
        "bytes", description="forward MCAP files as bytes, or as paths on a volume shared with the central learner"
    )
    forward_redis_url: str | None = Field(
        None,
        description="the central learner's Redis, where forwarded episodes go (default: TANDEM_REDIS_URL); a "
        "site with a Redis of its own (audit log, adapter registry) sets it, so the site keeps working when the "
        "link to the central one drops",
    )
    forward_recording_wait_s: float = Field(
        120.0, gt=0, description="how long a forwarded episode waits for its recording before it is set aside"
    )
    heartbeat_interval_s: float = Field(2.0, gt=0, description="seconds between heartbeats")
    stats_window: int = Field(20, ge=1, description="episodes over which success and intervention rates are taken")
    env_stale_s: float = Field(30.0, gt=0, description="an environment without transitions this long is not live")
    weights_resync_s: float | None = Field(
        30.0, gt=0, description="re-ask for the current VLWA announcement this often (catch-up after a miss)"
    )
    seed: int = Field(0, ge=0, description="seed of the networks and the replay sampling")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    redis: RedisSettings = Field(default_factory=RedisSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)

    @property
    def url(self) -> str:
        return self.public_url or f"http://{self.host}:{self.port}"
