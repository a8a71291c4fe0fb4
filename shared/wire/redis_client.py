"""A Redis client from settings, retrying briefly across a server restart."""

from __future__ import annotations

import redis
from redis.backoff import ExponentialBackoff
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError
from redis.retry import Retry

from shared.wire.settings import RedisSettings


def connect(settings: RedisSettings, *, retries: int = 6) -> redis.Redis:
    """A client for `settings.url` (decoded responses off: streams carry msgpack bytes)."""
    return redis.Redis.from_url(
        settings.url,
        socket_timeout=10.0,
        socket_connect_timeout=5.0,
        health_check_interval=15,
        retry=Retry(ExponentialBackoff(cap=2.0, base=0.05), retries),
        retry_on_error=[RedisConnectionError, RedisTimeoutError],
    )
