"""Settings blocks shared by the services, read from ``TANDEM_*`` environment variables.

Each service has one settings class (``services/<name>/settings.py``) that nests these blocks, so a
variable such as ``TANDEM_ZENOH_CONNECT`` means the same thing to every service. Secrets are
`SecretStr` (never printed) and may also come from a dotenv-style file named by ``TANDEM_SECRETS_FILE``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_ZENOH_PORT = 7447


class ZenohSettings(BaseSettings):
    """How a node joins the Zenoh network (``TANDEM_ZENOH_*``)."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_ZENOH_", extra="ignore")

    mode: Literal["client", "peer", "router"] = Field("client", description="Zenoh session mode")
    connect: list[str] = Field(
        default_factory=lambda: [f"tcp/127.0.0.1:{DEFAULT_ZENOH_PORT}"],
        description="endpoints to connect to (JSON list), e.g. the router",
    )
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on (JSON list)")
    multicast_scouting: bool = Field(False, description="discover peers by UDP multicast (off: explicit endpoints)")
    timeout_s: float = Field(10.0, gt=0, description="how long to wait for a router at start-up")


class RedisSettings(BaseSettings):
    """Where the Redis server is (``TANDEM_REDIS_*``)."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_REDIS_", extra="ignore")

    url: str = Field("redis://127.0.0.1:6379/0", description="redis:// URL")


class SecretSettings(BaseSettings):
    """Credentials (``TANDEM_OPERATOR_TOKEN``, ...), from the environment or ``TANDEM_SECRETS_FILE``."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_", extra="ignore")

    operator_token: SecretStr | None = Field(None, description="bearer token for operator actions on the edge")
    admin_token: SecretStr | None = Field(
        None, description="bearer token for weight publishing and rollback on the central learner"
    )
    manifest_key: SecretStr | None = Field(None, description="HMAC key that signs and verifies weight manifests")


def load_secrets() -> SecretSettings:
    """Secrets from the environment, then (lower priority) the file named by TANDEM_SECRETS_FILE."""
    secrets_file = os.environ.get("TANDEM_SECRETS_FILE")
    if secrets_file and not Path(secrets_file).is_file():
        raise FileNotFoundError(f"TANDEM_SECRETS_FILE={secrets_file} does not exist")
    return SecretSettings(_env_file=secrets_file)  # type: ignore[call-arg]
