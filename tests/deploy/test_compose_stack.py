"""`docker-compose up` for real: the stack of compose.yaml (on the local stand-ins of deploy/compose.local.yaml,
since no image registry is reachable here), then two sites meshed over Zenoh with a partition between them.

The tests build the images (`deploy.images`), bring the stack up and talk to it only through the ports it
publishes on 127.0.0.1: `/act`, the operator API, the dashboard in headless Chromium, the admin API. One
bootstrap (dataset and starter VLWA, the quick profile) is shared by both tests: they run as one compose
project, whose `tandem-data` volume both files name. Timings are printed (`pytest -s`).
"""

from __future__ import annotations

import os
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml

from deploy import images
from deploy.compose import COMPOSE_FILE, LOCAL_OVERRIDE, ROOT, SITES, SITES_FILE, SITES_LOCAL_OVERRIDE
from shared.sim import make_env
from shared.wire.inference_client import InferenceClient
from tests.browser import browser_page, find_chromium
from tests.deploy.compose_project import ComposeProject, require_docker, wait_for
from tests.deploy.fast_loop import FAST_ENV

pytestmark = pytest.mark.slow

CENTRAL = "http://127.0.0.1:8200"
INFERENCE = "http://127.0.0.1:8000"
EDGE = "http://127.0.0.1:8100"
# Quicker catch-up for the tests: weight followers re-ask every 3 s instead of 30 s.
RESYNC = {"TANDEM_INFERENCE_WEIGHTS_RESYNC_S": "3", "TANDEM_EDGE_WEIGHTS_RESYNC_S": "3"}


def _env_for(service: str) -> dict[str, str]:
    prefix = {"central-learner": "TANDEM_CENTRAL_", "edge-actor": "TANDEM_EDGE_", "inference": "TANDEM_INFERENCE_"}
    wanted = next(p for s, p in prefix.items() if service.startswith(s))
    return {k: v for k, v in {**FAST_ENV, **RESYNC}.items() if k.startswith(wanted)}


def _override(path: Path, services: list[str], secrets_file: Path) -> Path:
    """A compose override with the test's fast settings and secrets (absolute path: valid for any project dir)."""
    doc = {
        "services": {s: {"environment": _env_for(s)} for s in services},
        "secrets": {"tandem": {"file": str(secrets_file)}},
    }
    path.write_text(yaml.safe_dump(doc))
    return path


class Stack:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.name = f"tandemci{os.getpid()}"
        tokens = {k: secrets.token_urlsafe(32) for k in ("OPERATOR_TOKEN", "ADMIN_TOKEN", "MANIFEST_KEY")}
        self.secrets_file = tmp / "secrets.env"
        self.secrets_file.write_text("".join(f"TANDEM_{k}={v}\n" for k, v in tokens.items()))
        self.secrets_file.chmod(0o644)  # a bind mount: the containers' non-root user must read it
        self.operator = {"authorization": f"Bearer {tokens['OPERATOR_TOKEN']}"}
        self.admin = {"authorization": f"Bearer {tokens['ADMIN_TOKEN']}"}

    def single(self) -> ComposeProject:
        override = _override(
            self.tmp / "single.yaml", ["central-learner", "inference", "edge-actor"], self.secrets_file
        )
        return ComposeProject(self.name, [COMPOSE_FILE, LOCAL_OVERRIDE, override], ROOT)

    def sites(self) -> ComposeProject:
        names = ["central-learner", *(f"{s}-{site}" for site in SITES for s in ("inference", "edge-actor"))]
        override = _override(self.tmp / "sites.yaml", names, self.secrets_file)
        return ComposeProject(self.name, [SITES_FILE, SITES_LOCAL_OVERRIDE, override], ROOT / "deploy")


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    require_docker()
    t0 = time.monotonic()
    images.build()
    print(f"\nimages built in {time.monotonic() - t0:.0f} s")
    made = Stack(tmp_path_factory.mktemp("compose"))
    try:
        yield made
    finally:
        for project in (made.sites(), made.single()):
            project.down(volumes=True)
        assert made.single().containers(all_states=True) == [], "containers left after down -v"
        assert made.single().volumes() == [], "volumes left after down -v"


def _act(url: str) -> Any:
    env = make_env("arm7", "cube_in_bin", "stg")
    obs, _ = env.reset(seed=3)
    try:
        with InferenceClient(url, timeout_s=30.0, retry_for_s=60.0) as client:
            return client.act(
                embodiment="arm7", instruction=obs["instruction"], state=obs["state"],
                views={v: obs[v] for v in env.embodiment.views}, mode="eval",
            )  # fmt: skip
    finally:
        env.close()


def _current(central: str = CENTRAL) -> int:
    return httpx.get(f"{central}/api/state", timeout=10).json()["current"]["version"]


def _stored(edge_id: str) -> list[str]:
    got = httpx.get(f"{CENTRAL}/api/episodes", params={"edge_id": edge_id, "limit": 100_000}, timeout=30)
    return [e["episode_id"] for e in got.raise_for_status().json()]


def _queued(edge: str) -> set[str]:
    """The episodes an edge put in its forwarding outbox (its own record of what must reach the learner)."""
    records = httpx.get(f"{edge}/episodes", params={"limit": 500}, timeout=10).json()
    return {r["summary"]["episode_id"] for r in records if r["forwarded"]}


def _round(stack: Stack, timeout_s: float = 400) -> int:
    before = _current()
    r = httpx.post(f"{CENTRAL}/admin/outer-loop/round", headers=stack.admin, timeout=30)
    assert r.status_code == 202, r.text
    return wait_for(lambda: _current() if _current() > before else None, timeout_s, "the round's version published")


def _check_users(project: ComposeProject) -> None:
    for name in project.containers():
        uids = project.process_uids(name)
        assert uids and 0 not in uids, f"{name} runs a process as root: {uids}"


def test_the_compose_stack_serves_learns_recovers_and_keeps_its_state(stack: Stack) -> None:
    project = stack.single()
    services = ["central-learner", "inference", "edge-actor"]
    try:
        t0 = time.monotonic()
        project.up()  # waits on bootstrap (completed) and the health checks of the dependencies
        project.wait_healthy(services, 300)
        print(f"stack up and healthy in {time.monotonic() - t0:.0f} s (bootstrap included)")
        running = project.containers()
        assert {project.container("sim-env", i) for i in (1, 2)} <= set(running), running
        _check_users(project)

        resp = _act(INFERENCE)
        assert resp.model_version == 1 and np.isfinite(np.asarray(resp.canonical)).all()

        # The operator API: 401 without the token (nothing applied), acts with it.
        env_id = wait_for(lambda: httpx.get(f"{EDGE}/envs").json()[0]["env_id"], 120, "an env at the edge")
        assert httpx.post(f"{EDGE}/operator/pause", json={"env_id": env_id}).status_code == 401
        for command in ("pause", "resume"):
            r = httpx.post(f"{EDGE}/operator/{command}", json={"env_id": env_id}, headers=stack.operator)
            assert r.status_code == 200 and r.json()["accepted"], r.text

        # Forwarded episodes reach the learner; a round publishes v2, which inference serves.
        wait_for(lambda: _stored("edge-0"), 300, "an episode stored by the central learner")
        t0 = time.monotonic()
        assert _round(stack) == 2
        wait_for(lambda: httpx.get(f"{INFERENCE}/version").json()["model_version"] == 2, 120, "inference on v2")
        print(f"round to v2 served by inference: {time.monotonic() - t0:.0f} s")

        with browser_page(find_chromium()) as page:
            from playwright.sync_api import expect

            page.goto(CENTRAL)
            expect(page.locator("#current-version")).to_have_text("v2")
            expect(page.locator('#versions tr[data-version="2"]')).to_contain_text("published")

        # docker kill (Docker counts it as a manual stop: `up -d` brings the service back) and a crash (the
        # main process SIGKILLed: the restart policy brings it back). No episode the edge queued is lost.
        queued = _queued(EDGE)
        for kill in (project.kill, project.crash):
            for service in ("inference", "edge-actor"):
                name = project.container(service)
                t0, since = time.monotonic(), project.started_at(name)
                kill(name)
                if kill == project.kill:
                    project.up(service)
                project.wait_restarted(name, since, 180)
                print(f"{service} restarted and healthy {time.monotonic() - t0:.1f} s after {kill.__name__}")
        assert _act(INFERENCE).model_version == 2  # the restarted node fetched the current version first
        queued |= wait_for(lambda: _queued(EDGE), 300, "episodes queued by the restarted edge")
        wait_for(lambda: queued <= set(_stored("edge-0")), 300, "every queued episode stored")
        stored = _stored("edge-0")
        assert len(stored) == len(set(stored))

        # State lives on named volumes: down, up, and the registry, the episodes and the version are all there.
        project.down()
        assert project.containers(all_states=True) == [], "down left containers"
        project.up()
        project.wait_healthy(services, 300)
        assert _current() == 2 and set(stored) <= set(_stored("edge-0"))
        assert _act(INFERENCE).model_version == 2
    except Exception:
        print(project.logs())
        raise
    finally:
        project.down()
    assert project.containers(all_states=True) == [], "down left containers"


def _wait_version(url: str, version: int, timeout_s: float) -> None:
    wait_for(lambda: httpx.get(f"{url}/version", timeout=5).json()["model_version"] == version, timeout_s, url)


def test_two_sites_ride_out_a_partition_and_resync(stack: Stack) -> None:
    project = stack.sites()
    inference = {s: f"http://127.0.0.1:{8000 + k}" for k, s in enumerate(SITES, start=1)}
    edge = {s: f"http://127.0.0.1:{8100 + k}" for k, s in enumerate(SITES, start=1)}
    try:
        t0 = time.monotonic()
        project.up()
        project.wait_healthy(["central-learner", *(f"edge-actor-{s}" for s in SITES)], 300)
        print(f"two sites up and healthy in {time.monotonic() - t0:.0f} s")
        _check_users(project)
        start = _current()
        for site in SITES:
            assert _act(inference[site]).model_version == start
            wait_for(lambda s=site: _stored(f"edge-{s}"), 300, f"an episode of site {site} stored")

        # Cut site a off: its router and its edge leave the wide-area network. Episodes queued before the cut
        # may still be on their way; those queued after it cannot leave the site until it is back.
        site, other = SITES
        cut = [project.container(f"zenoh-{site}"), project.container(f"edge-actor-{site}")]
        for name in cut:
            project.disconnect("wan", name)
        before = _queued(edge[site])
        try:
            # A new version while it is cut off reaches the other site only.
            new = _round(stack)
            _wait_version(inference[other], new, 120)
            # The site keeps serving on its version and keeps collecting episodes it cannot forward.
            assert _act(inference[site]).model_version == start
            during = wait_for(lambda: _queued(edge[site]) - before, 300, f"site {site} collecting while cut off")
            assert not during & set(_stored(f"edge-{site}")), "an episode left the site while it was cut off"
            assert httpx.get(f"{edge[site]}/status").json()["forward_pending"] > 0
            assert httpx.get(f"{inference[site]}/version").json()["model_version"] == start
        finally:
            t_back = time.monotonic()
            for name in cut:
                project.connect("wan", name, aliases=[name.split("_")[1]])

        # Back on the mesh: it catches up to the new version and its episodes reach the learner exactly once;
        # both polled in one loop, so each time is its own.
        done: dict[str, float] = {}

        def recovered() -> bool:
            if "version" not in done and httpx.get(f"{inference[site]}/version").json()["model_version"] == new:
                done["version"] = time.monotonic() - t_back
            if "episodes" not in done and during <= set(_stored(f"edge-{site}")):
                done["episodes"] = time.monotonic() - t_back
            return len(done) == 2

        wait_for(recovered, 180, f"site {site} on v{new} with its episodes stored")
        wait_for(lambda: httpx.get(f"{edge[site]}/status").json()["forward_pending"] == 0, 120, "outbox drained")
        queued, stored = _queued(edge[site]), _stored(f"edge-{site}")
        lost, twice = queued - set(stored), len(stored) - len(set(stored))
        print(
            f"partition: {len(during)} episodes queued at site {site} while cut off; after the link returned, "
            f"inference on v{new} in {done['version']:.1f} s, those episodes stored in {done['episodes']:.1f} s; "
            f"of {len(queued)} queued by the edge: lost {len(lost)}, stored twice {twice} "
            f"(redelivered entries acknowledged again: {_intake_duplicates():.0f})"
        )
        assert not lost and twice == 0
    except Exception:
        print(project.logs())
        raise
    finally:
        project.down()


def _intake_duplicates() -> float:
    for line in httpx.get(f"{CENTRAL}/metrics", timeout=10).text.splitlines():
        if line.startswith("tandem_central_episodes_total{") and 'outcome="duplicate"' in line:
            return float(line.rsplit(" ", 1)[1])
    return 0.0
