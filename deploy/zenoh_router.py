"""An in-process Zenoh router: the embedded default of `make up`, and the router of the local compose
stand-ins (compose.yaml itself runs the eclipse/zenoh image). Its flags are zenohd's own, so the compose
files pass the same command to either.

python -m deploy.zenoh_router --listen tcp/127.0.0.1:7447
python -m deploy.zenoh_router -c deploy/zenoh/router.json5 --connect tcp/central-router:7447
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh

from shared.runtime.ports import wait_for_port
from shared.runtime.processes import ServiceProcess

ROUTER_CONFIG = Path(__file__).parent / "zenoh" / "router.json5"

log = logging.getLogger("tandem.zenoh_router")


def open_router(listen: list[str] | None, connect: Sequence[str] = (), config: Path = ROUTER_CONFIG) -> zenoh.Session:
    """A router with `config`, listening on `listen` (None: the config's endpoints) and connecting to the
    routers in `connect` (a mesh; Zenoh keeps retrying a link that drops)."""
    cfg = zenoh.Config.from_file(str(config))
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return zenoh.open(cfg)


def start_router(endpoint: str, log_dir: Path, cwd: Path | None = None) -> ServiceProcess:
    """This router as a child process listening on `endpoint` (tcp/127.0.0.1:PORT), once it accepts
    connections: for stacks that kill and restart it (an in-process router cannot be SIGKILLed)."""
    proc = ServiceProcess("deploy.zenoh_router", ["--listen", endpoint], log_path=log_dir / "router.log", cwd=cwd)
    proc.start()
    wait_for_port(int(endpoint.rsplit(":", 1)[1]), timeout_s=30)
    return proc


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-c", "--config", type=Path, default=ROUTER_CONFIG, help="router config (JSON5)")
    parser.add_argument("-l", "--listen", action="append", help="endpoint to listen on (repeatable; default: config's)")
    parser.add_argument("-e", "--connect", action="append", default=[], help="router to connect to (repeatable)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_router(args.listen, args.connect, args.config)
    log.info("zenoh router up (listen %s, connect %s)", args.listen or "from config", args.connect or "none")
    stop.wait()
    session.close()
    log.info("zenoh router stopped")


if __name__ == "__main__":
    main()
