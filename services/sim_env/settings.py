"""Settings of the sim_env rollout workers (``TANDEM_SIM_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from shared.settings import ZenohSettings


class SimSettings(BaseSettings):
    """MuJoCo rollout workers: call POST /act, execute chunks, stream transitions to their edge actor."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_SIM_", extra="ignore")

    node_id: str = Field("sim-0", description="this worker process's id")
    edge_id: str = Field("edge-0", description="the edge actor this worker feeds")
    inference_url: str = Field("http://127.0.0.1:8000", description="base URL of the inference service")
    data_dir: Path = Field(Path("var/sim"), description="episode recordings (MCAP)")
    log_level: str = Field("INFO", description="logging level")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
