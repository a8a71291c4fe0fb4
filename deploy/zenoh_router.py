"""An in-process Zenoh router (the embedded default of `make up`; compose uses the eclipse/zenoh image).

python -m deploy.zenoh_router --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from pathlib import Path

import zenoh

from shared.runtime.ports import wait_for_port
from shared.runtime.processes import ServiceProcess

ROUTER_CONFIG = Path(__file__).parent / "zenoh" / "router.json5"

log = logging.getLogger("tandem.zenoh_router")


def open_router(listen: list[str]) -> zenoh.Session:
    cfg = zenoh.Config.from_file(str(ROUTER_CONFIG))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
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
    parser.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_router(listen)
    log.info("zenoh router listening on %s", ", ".join(listen))
    stop.wait()
    session.close()
    log.info("zenoh router stopped")


if __name__ == "__main__":
    main()
