"""The admin weight routes under a real uvicorn server on loopback: bearer auth, and what each route does."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import httpx
import pytest
import uvicorn
from pydantic import SecretStr

from services.central_learner.admin_api import create_app
from shared.runtime.ports import free_port

if TYPE_CHECKING:
    from conftest import SyncWorld  # the `world` fixture's type

TOKEN = "s3cret-admin"
Serve = Callable[..., httpx.Client]


@pytest.fixture
def serve(world: SyncWorld) -> Iterator[Serve]:
    """Start the admin app for `world.publisher` under uvicorn in a thread; returns an unauthenticated client."""
    servers: list[tuple[uvicorn.Server, threading.Thread, httpx.Client]] = []

    def start(token: str | None = TOKEN, max_upload_bytes: int = 1 << 20) -> httpx.Client:
        app = create_app(
            world.publisher, None if token is None else SecretStr(token), max_upload_bytes=max_upload_bytes
        )
        port = free_port()
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        world.wait_until(lambda: server.started, what="uvicorn started")
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0)
        servers.append((server, thread, client))
        return client

    yield start
    for server, thread, client in servers:
        client.close()
        server.should_exit = True
        thread.join(timeout=10)


AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _state(world: SyncWorld) -> tuple[object, ...]:
    reg = world.registry
    return (reg.versions("vlwa"), reg.current("vlwa"), reg.rejections("vlwa"), list(world.store.shas()))


def test_without_the_token_every_route_is_401_and_nothing_changes(world: SyncWorld, serve: Serve) -> None:
    world.publisher.publish_blob(world.blob(1000, seed=1))
    world.publisher.publish_blob(world.blob(1000, seed=2))
    world.publisher.add_candidate(world.blob(1000, seed=3))
    http = serve()
    before, announced = _state(world), world.publisher.current
    calls = [
        ("GET", "/admin/weights", {}),
        ("POST", "/admin/weights/candidates", {"content": world.blob(1000, seed=4)}),
        ("POST", "/admin/weights/3/publish", {}),
        ("POST", "/admin/weights/3/reject", {"params": {"reason": "bad"}}),
        ("POST", "/admin/weights/1/rollback", {}),
        ("POST", "/admin/weights/0/rollback", {}),  # invalid too: still 401, not 422
        ("POST", "/admin/weights/3/reject", {}),
    ]
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
        for method, url, kw in calls:
            r = http.request(method, url, headers=headers, **kw)
            assert r.status_code == 401, (method, url, headers, r.text)
            assert r.headers["www-authenticate"] == "Bearer"
    assert _state(world) == before and world.publisher.current == announced


def test_without_a_configured_token_the_routes_are_disabled(world: SyncWorld, serve: Serve) -> None:
    http = serve(token=None)
    r = http.get("/admin/weights", headers={"Authorization": "Bearer anything"})
    assert r.status_code == 503 and "TANDEM_ADMIN_TOKEN" in r.json()["detail"]
    assert http.get("/healthz").status_code == 200


def test_upload_publish_reject_rollback_and_list(world: SyncWorld, serve: Serve) -> None:
    http = serve()
    r = http.post("/admin/weights/candidates", content=world.blob(2000, seed=1), headers=AUTH, params={"notes": "a"})
    assert r.status_code == 201 and r.json()["status"] == "candidate" and r.json()["data"]["notes"] == "a"
    assert http.post("/admin/weights/1/publish", headers=AUTH).json()["sequence"] == 1
    http.post("/admin/weights/candidates", content=world.blob(2000, seed=2), headers=AUTH)
    assert http.post("/admin/weights/2/publish", headers=AUTH).json()["version"] == 2
    http.post("/admin/weights/candidates", content=world.blob(2000, seed=3), headers=AUTH)
    r = http.post("/admin/weights/3/reject", params={"reason": "worse on held-out seeds"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["status"] == "rejected"
    r = http.post("/admin/weights/1/rollback", headers=AUTH)
    assert r.status_code == 200 and r.json() | {"at": None} == {
        "name": "vlwa", "version": 1, "sequence": 3, "reason": "rollback", "at": None,
    }  # fmt: skip
    assert world.publisher.current is not None and world.publisher.current.sequence == 3
    listing = http.get("/admin/weights", headers=AUTH).json()
    assert [(v["version"], v["status"]) for v in listing["versions"]] == [
        (1, "published"), (2, "superseded"), (3, "rejected"),
    ]  # fmt: skip
    assert listing["rejections"]["3"]["reason"] == "worse on held-out seeds"
    # Refusals name the problem and change nothing.
    before = _state(world)
    assert http.post("/admin/weights/3/publish", headers=AUTH).status_code == 409
    assert http.post("/admin/weights/9/publish", headers=AUTH).status_code == 404
    assert http.post("/admin/weights/3/rollback", headers=AUTH).status_code == 409
    assert http.post("/admin/weights/0/rollback", headers=AUTH).status_code == 422
    assert http.post("/admin/weights/2/reject", headers=AUTH).status_code == 422  # no reason
    assert http.post("/admin/weights/candidates", content=b"", headers=AUTH).status_code == 422
    assert _state(world) == before


def test_oversized_uploads_get_413_and_store_nothing(world: SyncWorld, serve: Serve) -> None:
    http = serve(max_upload_bytes=10_000)
    r = http.post("/admin/weights/candidates", content=b"x" * 10_001, headers=AUTH)
    assert r.status_code == 413

    def chunked() -> Iterator[bytes]:  # no Content-Length: the limit is enforced while streaming
        for _ in range(20):
            yield b"y" * 1000

    r = http.post("/admin/weights/candidates", content=chunked(), headers=AUTH)
    assert r.status_code == 413
    assert list(world.store.shas()) == [] and world.registry.versions("vlwa") == []
