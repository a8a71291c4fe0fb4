"""End to end: `python -m deploy.local` (what `make up` runs) on a fresh data directory, the quick profile.

The launcher trains the starter VLWA (stages 1-3), starts redis-server, the Zenoh router and every
service as processes, and this test then checks the loop through their public interfaces only:
`/act` serves, transitions reach the edge, a trained residual reaches inference, an outer-loop round
(asked for through the admin API) publishes VLWA v2 that every node then serves, the dashboard shows
it, and Ctrl-C (SIGINT) stops everything.
"""

from __future__ import annotations

import socket
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from deploy.topology import Ports
from shared.runtime.processes import ServiceProcess
from shared.sim import make_env
from shared.wire.inference_client import InferenceClient
from tests.browser import WHY, browser_page, find_chromium
from tests.deploy.fast_loop import FAST_ENV

pytestmark = pytest.mark.slow


def _free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def _offset() -> int:
    for offset in range(1000, 20_000, 137):
        if all(_free(p) for p in Ports().shifted(offset).all()):
            return offset
    raise RuntimeError("no free set of ports")


def _until(launcher: ServiceProcess, cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
    box: list[Any] = []

    def check() -> bool:
        try:
            value = cond()
        except (httpx.HTTPError, KeyError, TypeError):
            return False
        if value:
            box.append(value)
        return bool(value)

    launcher.wait_until(check, timeout_s, what)
    return box[0]


def test_make_up_runs_the_whole_loop(tmp_path: Path) -> None:
    data = tmp_path / "var"
    ports = Ports().shifted(_offset())
    launcher = ServiceProcess(
        "deploy.local", ["--data", str(data), "--port-offset", str(ports.zenoh - Ports().zenoh)],
        env={**FAST_ENV, "MUJOCO_GL": "egl"}, log_path=tmp_path / "up.log", cwd=Path(__file__).resolve().parents[2],
    ).start()  # fmt: skip
    inference = f"http://127.0.0.1:{ports.inference}"
    edge = f"http://127.0.0.1:{ports.edge}"
    central = f"http://127.0.0.1:{ports.central}"
    try:
        # Bootstrap (data + stages 1-3 of the quick profile), then every service healthy.
        launcher.wait_until(lambda: "Tandem is up" in launcher.log_path.read_text(), 540, "up")
        assert (data / "checkpoints" / "starter" / "manifest.json").is_file()
        assert {p.name for p in (data / "logs").glob("*.log")} >= {
            "zenoh.log", "central-learner.log", "inference.log", "edge-actor.log", "sim-env-0.log", "sim-env-1.log",
        }  # fmt: skip

        # POST /act serves a chunk of the starter (v1).
        env = make_env("arm7", "cube_in_bin", "stg")
        obs, _ = env.reset(seed=3)
        with InferenceClient(inference, timeout_s=30.0, retry_for_s=60.0) as client:
            resp = client.act(
                embodiment="arm7", instruction=obs["instruction"], state=obs["state"],
                views={v: obs[v] for v in env.embodiment.views}, mode="eval",
            )  # fmt: skip
        env.close()
        assert resp.model_version == 1 and np.isfinite(np.asarray(resp.canonical)).all()

        # The sim workers' transitions reach the edge, forwarded episodes the central learner.
        _until(launcher, lambda: httpx.get(f"{edge}/status").json()["online_rows"] > 0, 120, "rows at the edge")

        # Forwarded episodes (interventions at least) reach the central learner's dataset.
        _until(launcher, lambda: httpx.get(f"{central}/api/state").json()["dataset"]["episodes"] > 0, 120, "intake")

        # Ask for an outer-loop round now (the edge's relabel refresh after it grows with the buffer); it
        # publishes v2, which every node then serves or acts with.
        secrets = dict(line.split("=", 1) for line in (data / "secrets.env").read_text().split())
        token = secrets["TANDEM_ADMIN_TOKEN"]
        r = httpx.post(f"{central}/admin/outer-loop/round", headers={"authorization": f"Bearer {token}"})
        assert r.status_code == 202, r.text

        def trained_residual() -> dict[str, Any] | None:
            served = httpx.get(f"{inference}/version").json()["residual_adapters"]["edge-0"]
            return served if served["version"] >= 2 else None

        adapter = _until(launcher, trained_residual, 300, "a trained residual served")
        assert adapter["trained_against"] in (1, 2)  # v2 may land first: the edge refreshes, then trains on
        # The round publishes v2 first and records itself (rounds, history) once it has finished: wait for both.
        _until(
            launcher,
            lambda: (
                (s := httpx.get(f"{central}/api/state").json())["current"]["version"] == 2
                and s["outer_loop"]["rounds"] >= 1
            ),
            300,
            "v2 published and its round recorded",
        )
        roles = {"central_learner", "inference", "edge_actor", "sim_env"}

        def all_on_v2() -> list[dict[str, Any]] | None:
            nodes = [n for n in httpx.get(f"{central}/api/state").json()["nodes"]["nodes"] if n["alive"]]
            ok = {n["role"] for n in nodes} >= roles and all(n["vlwa_version"] == 2 for n in nodes)
            return nodes if ok else None

        nodes = _until(launcher, all_on_v2, 240, "every node on v2")
        assert sum(n["role"] == "sim_env" for n in nodes) == 2
        assert httpx.get(f"{inference}/version").json()["model_version"] == 2
        _until(launcher, lambda: httpx.get(f"{edge}/status").json()["trained_against"] == 2, 120, "edge refreshed")

        chromium = find_chromium()
        if chromium is None:  # outside CI: a weaker check, said out loud
            warnings.warn(f"dashboard checked as text only: the browser check {WHY}", stacklevel=1)
            assert "current-version" in httpx.get(central).text
        else:
            from playwright.sync_api import expect

            with browser_page(chromium) as page:  # the dashboard, as a person sees it
                page.goto(central)
                expect(page.locator("#current-version")).to_have_text("v2")
                expect(page.locator('#nodes tr[data-node="inference/inference-0"] td.served')).to_have_text("v2")
                expect(page.locator('#versions tr[data-version="2"]')).to_contain_text("published")
    finally:
        launcher.interrupt(timeout_s=60)  # Ctrl-C
    log = launcher.log_path.read_text()
    assert launcher.returncode == 0, log[-3000:]
    assert log.rstrip().endswith("stopped")
    assert all(_free(p) for p in ports.all()), "a service outlived Ctrl-C"
