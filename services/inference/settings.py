"""Settings of the inference service (``TANDEM_INFERENCE_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.settings import SecretSettings, ZenohSettings, load_secrets


class InferenceSettings(BaseSettings):
    """Serves VLWA action chunks on POST /act and hot-swaps versioned weights announced on Zenoh."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_INFERENCE_", extra="ignore")

    node_id: str = Field("inference-0", description="this node's id (liveliness, heartbeats, metrics)")
    host: str = Field("127.0.0.1", description="HTTP bind address")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port")
    checkpoint: Path | None = Field(None, description="policy directory to serve at start (else random init)")
    log_level: str = Field("INFO", description="logging level")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)
