"""Settings of the edge actor (``TANDEM_EDGE_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.settings import RedisSettings, SecretSettings, ZenohSettings, load_secrets


class EdgeSettings(BaseSettings):
    """The inner loop: receives rollouts, trains the residual actor-critic, hosts the operator API."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_EDGE_", extra="ignore")

    node_id: str = Field("edge-0", description="this edge's id (also the residual adapter's name)")
    host: str = Field("127.0.0.1", description="operator API bind address")
    port: int = Field(8100, ge=1, le=65535, description="operator API port")
    data_dir: Path = Field(Path("var/edge"), description="replay buffer checkpoints and recordings")
    log_level: str = Field("INFO", description="logging level")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    redis: RedisSettings = Field(default_factory=RedisSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)
