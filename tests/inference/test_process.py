"""The service as a real process (`python -m services.inference`), killed with SIGKILL under load."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import pytest

from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.weights.publisher import WeightPublisher
from shared.wire.inference_client import InferenceClient, InferenceError
from tests.inference.conftest import KEY, random_state, random_views, wait_until


def _ready(url: str) -> bool:
    try:
        return httpx.get(f"{url}/readyz", timeout=2).status_code == 200
    except httpx.TransportError:
        return False


@pytest.mark.slow
def test_killed_under_load_clients_retry_and_the_restart_serves_the_current_version(
    tmp_path: Path, zenoh_router: str, publisher: WeightPublisher, policy_blob: Callable[[int], bytes]
) -> None:
    publisher.publish_blob(policy_blob(1))  # v1 is current before the service (re)starts
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {
        "TANDEM_MANIFEST_KEY": KEY.decode(),
        "TANDEM_ZENOH_CONNECT": json.dumps([zenoh_router]),
        "TANDEM_INFERENCE_PORT": str(port),
    }

    def launch(n: int) -> ServiceProcess:
        proc = ServiceProcess("services.inference", env=env, log_path=tmp_path / f"inference-{n}.log").start()
        proc.wait_until(lambda: _ready(url), timeout_s=120, what="ready")
        return proc

    proc = launch(0)
    versions: list[int] = []
    errors: list[str] = []
    lock = threading.Lock()
    stop = threading.Event()

    def client(i: int) -> None:
        rng = np.random.default_rng(i)
        state, views = random_state(rng, "arm7"), random_views(rng, "arm7")
        with InferenceClient(url, retry_for_s=120) as c:
            while not stop.is_set():
                try:
                    v = c.act(embodiment="arm7", instruction="pick", state=state, views=views).model_version
                except InferenceError as exc:
                    with lock:
                        errors.append(str(exc))
                    return
                with lock:
                    versions.append(v)

    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(4)]
    for t in threads:
        t.start()
    wait_until(lambda: len(versions) >= 20, timeout_s=120, what="load before the kill")
    proc.kill()
    before_restart = len(versions)
    proc = launch(1)
    wait_until(lambda: len(versions) >= before_restart + 20, timeout_s=120, what="load after the restart")
    stop.set()
    for t in threads:
        t.join(timeout=60)
    proc.stop()
    assert errors == []  # every request that met the dead service was retried until it got an answer
    assert set(versions) == {1}  # the restarted node served the current version, never its random init
