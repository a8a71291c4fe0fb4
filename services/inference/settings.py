"""Settings of the inference service (``TANDEM_INFERENCE_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.wire.images import DEFAULT_MAX_PIXELS
from shared.wire.settings import SecretSettings, ZenohSettings, load_secrets


class InferenceSettings(BaseSettings):
    """Serves VLWA action chunks on POST /act and hot-swaps versioned weights announced on Zenoh."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_INFERENCE_", extra="ignore")

    node_id: str = Field("inference-0", description="this node's id (liveliness, heartbeats, metrics)")
    host: str = Field("127.0.0.1", description="HTTP bind address")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port")
    checkpoint: Path | None = Field(None, description="policy directory to serve at start (else random init)")
    log_level: str = Field("INFO", description="logging level")
    access_log: bool = Field(False, description="log every HTTP request (costs CPU at high request rates)")
    max_batch: int = Field(32, ge=1, le=1024, description="most requests run as one policy batch")
    # 10 ms: 16 closed-loop clients need 5-10 ms on this 2-core machine to get their answers and send again;
    # with 4 ms batches split (mean 12.6 of 16 in one run). A lone client never waits (see the batcher).
    max_wait_ms: float = Field(
        10.0, ge=0.0, le=1000.0, description="longest a batch waits for the clients seen in the previous one"
    )
    max_body_bytes: int = Field(8 << 20, ge=1024, description="largest POST /act body (bigger ones get 413)")
    max_image_pixels: int = Field(
        DEFAULT_MAX_PIXELS, ge=1, description="images claiming more pixels are refused before decoding"
    )
    decode_threads: int = Field(2, ge=1, le=64, description="threads that decode PNG/JPEG images")
    torch_threads: int | None = Field(
        1,
        ge=1,
        le=256,
        description="intra-op threads of the policy (null: one per core); 1 keeps latency steady when the cores "
        "are shared with the HTTP loop or other work, where more threads can be many times slower",
    )
    loader_nice: int = Field(
        10,
        ge=0,
        le=19,
        description="niceness of the thread that fetches and unpacks new weights (serving keeps the cores)",
    )
    random_seed: int = Field(0, ge=0, description="seed of the random-init policy served as version 0")
    startup_wait_s: float = Field(
        60.0,
        ge=0.0,
        description="at start, how long to wait for the currently announced version before serving the start-up "
        "policy (a restarted node never serves stale weights while the current ones are on their way)",
    )
    heartbeat_interval_s: float = Field(2.0, gt=0, description="seconds between heartbeats")
    weights_resync_s: float | None = Field(
        30.0, gt=0, description="re-ask for the current weight announcement this often (catch-up after a miss)"
    )
    chunk_timeout_s: float = Field(10.0, gt=0, description="how long one weight-blob chunk request may take")
    weights_fetch_mb_s: float | None = Field(
        50.0,
        gt=0,
        description="fetch new weights no faster than this many MB/s, so that the transfer's CPU is spread over "
        "many batches instead of stalling one (None: as fast as the network gives them)",
    )
    artifact_dir: Path | None = Field(
        None, description="shared artifact store to read weight blobs from first (else fetched over Zenoh)"
    )
    public_url: str | None = Field(None, description="URL announced in heartbeats (default http://host:port)")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)

    @property
    def url(self) -> str:
        return self.public_url or f"http://{self.host}:{self.port}"
