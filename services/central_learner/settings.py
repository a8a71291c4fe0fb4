"""Settings of the central learner (``TANDEM_CENTRAL_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.settings import RedisSettings, SecretSettings, ZenohSettings, load_secrets


class CentralSettings(BaseSettings):
    """The outer loop, the versioned weight registry and the weight-sync dashboard."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_CENTRAL_", extra="ignore")

    node_id: str = Field("central-0", description="this node's id")
    host: str = Field("127.0.0.1", description="dashboard / admin API bind address")
    port: int = Field(8200, ge=1, le=65535, description="dashboard / admin API port")
    data_dir: Path = Field(Path("var/central"), description="datasets, checkpoints and the artifact store")
    log_level: str = Field("INFO", description="logging level")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    redis: RedisSettings = Field(default_factory=RedisSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)
