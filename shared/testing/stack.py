"""Start the network's fixed parts as real child processes: a Zenoh router and the inference service.

For tests and benchmarks that kill and restart them (an in-process router cannot be SIGKILLed).
"""

from __future__ import annotations

import json
from pathlib import Path

import httpx

from shared.testing.ports import wait_for_port
from shared.testing.processes import ServiceProcess

MANIFEST_KEY = "test-manifest-key"


def start_router(endpoint: str, log_dir: Path, cwd: Path | None = None) -> ServiceProcess:
    """`python -m deploy.zenoh_router` listening on `endpoint` (tcp/127.0.0.1:PORT), once it accepts connections."""
    proc = ServiceProcess("deploy.zenoh_router", ["--listen", endpoint], log_path=log_dir / "router.log", cwd=cwd)
    proc.start()
    wait_for_port(int(endpoint.rsplit(":", 1)[1]), timeout_s=30)
    return proc


def start_inference(
    endpoint: str, port: int, log_dir: Path, cwd: Path | None = None, timeout_s: float = 90.0
) -> ServiceProcess:
    """`python -m services.inference` (random init, version 0) on `port`, once /readyz answers 200."""
    proc = ServiceProcess(
        "services.inference",
        ["--port", str(port), "--startup-wait-s", "0", "--heartbeat-interval-s", "1", "--weights-resync-s", "null"],
        env={"TANDEM_MANIFEST_KEY": MANIFEST_KEY, "TANDEM_ZENOH_CONNECT": json.dumps([endpoint])},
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
