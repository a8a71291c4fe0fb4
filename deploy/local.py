"""`make up`: run Tandem on one machine as plain processes (no Docker).

Work in progress (deploy issue): today it starts a private redis-server and the Zenoh router, and
says plainly which services are not runnable yet.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from pathlib import Path

from shared.service import configure_logging
from shared.testing.processes import ServiceProcess
from shared.testing.redis_server import RedisServer

log = logging.getLogger("tandem.up")
STATE = Path("var")


def main() -> None:
    configure_logging()
    STATE.mkdir(exist_ok=True)
    redis_server = RedisServer(STATE / "redis", port=6390).start()
    log.info("redis-server on %s (data in %s)", redis_server.url, redis_server.data_dir)
    router = ServiceProcess(
        "deploy.zenoh_router",
        ["--listen", "tcp/127.0.0.1:7447"],
        log_path=STATE / "logs" / "zenoh_router.log",
    ).start()
    log.info("zenoh router on tcp/127.0.0.1:7447 (log %s)", router.log_path)
    log.warning("inference, edge_actor, central_learner and sim_env are not runnable yet; nothing else starts")
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    router.stop()
    redis_server.stop()
    log.info("stopped")


if __name__ == "__main__":
    sys.exit(main())
