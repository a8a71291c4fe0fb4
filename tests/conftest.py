"""Fixtures that start real servers: a private redis-server and an in-process Zenoh router."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from deploy.zenoh_router import open_router
from shared.runtime.ports import free_port
from shared.runtime.redis_server import RedisServer
from shared.wire.settings import RedisSettings, ZenohSettings
from shared.wire.transport import open_session


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    """A redis-server of our own (AOF on) on a free port, data in a temporary directory."""
    server = RedisServer(tmp_path / "redis").start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def redis_settings(redis_server: RedisServer) -> RedisSettings:
    return RedisSettings(url=redis_server.url)


@pytest.fixture
def zenoh_router() -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def zenoh_settings(zenoh_router: str) -> ZenohSettings:
    return ZenohSettings(mode="client", connect=[zenoh_router])


@pytest.fixture
def zenoh_client(zenoh_settings: ZenohSettings) -> Iterator[Callable[[], zenoh.Session]]:
    """Factory of client sessions connected to `zenoh_router`; all are closed at teardown."""
    sessions: list[zenoh.Session] = []

    def make() -> zenoh.Session:
        sessions.append(open_session(zenoh_settings))
        return sessions[-1]

    try:
        yield make
    finally:
        for s in sessions:
            s.close()
