"""Start the inference service as a real child process, for tests that kill and restart it
(the router's counterpart is `deploy.zenoh_router.start_router`)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import httpx

from shared.runtime.processes import ServiceProcess

MANIFEST_KEY = "test-manifest-key"


def start_inference(
    endpoint: str,
    port: int,
    log_dir: Path,
    cwd: Path | None = None,
    *,
    timeout_s: float = 90.0,
    env: Mapping[str, str] | None = None,
) -> ServiceProcess:
    """`python -m services.inference` on `port` (random init, version 0, unless `env` names a
    ``TANDEM_INFERENCE_CHECKPOINT``), once /readyz answers 200."""
    proc = ServiceProcess(
        "services.inference",
        ["--port", str(port), "--startup-wait-s", "0", "--heartbeat-interval-s", "1", "--weights-resync-s", "null"],
        env={"TANDEM_MANIFEST_KEY": MANIFEST_KEY, "TANDEM_ZENOH_CONNECT": json.dumps([endpoint]), **(env or {})},
        log_path=log_dir / f"inference-{port}.log",
        cwd=cwd,
    ).start()
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=2.0) as http:

        def ready() -> bool:
            try:
                return http.get("/readyz").status_code == 200
            except httpx.HTTPError:
                return False

        proc.wait_until(ready, timeout_s, what="ready (GET /readyz)")
    return proc
