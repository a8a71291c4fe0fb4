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
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    redis: RedisSettings = Field(default_factory=RedisSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)

    @property
    def artifact_root(self) -> Path:
        return self.artifact_dir or self.data_dir / "artifacts"
