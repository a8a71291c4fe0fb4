"""The private redis-server fixture: real server, killed and restarted with AOF on."""

import contextlib

import redis

from shared.runtime.redis_server import RedisServer
from shared.wire.redis_client import connect
from shared.wire.settings import RedisSettings


def test_acknowledged_writes_survive_sigkill(redis_server: RedisServer, redis_settings: RedisSettings) -> None:
    client = connect(redis_settings)
    entry_id = client.xadd("tandem:test", {"payload": b"\x00\x01"})
    client.set("manifest:1", b"{}")
    redis_server.kill()
    with contextlib.suppress(redis.exceptions.ConnectionError):
        client.ping()  # down now: the client's retries give up
    redis_server.start()
    # The same client reconnects by itself after the restart.
    assert client.get("manifest:1") == b"{}"
    assert [eid for eid, _ in client.xrange("tandem:test")] == [entry_id]
    assert redis_server.url.startswith("redis://127.0.0.1:")
