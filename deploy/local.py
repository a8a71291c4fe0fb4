"""`make up`: the whole of Tandem on one machine as plain processes (no Docker).

It starts a private redis-server (data in `<data>/redis`) and the Zenoh router, makes the bootstrap
dataset and a starter VLWA if they are missing (`deploy.bootstrap`), then the services of
`deploy.topology` with the same commands compose.yaml runs, each logging to `<data>/logs/`.
Ctrl-C stops everything, last started first. A second run reuses data and checkpoints.
"""

from __future__ import annotations

import argparse
import logging
import secrets
import signal
import socket
import threading
from pathlib import Path

import httpx

from deploy import bootstrap
from deploy.topology import Network, Ports, Service, local_network, services
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.runtime.service import configure_logging

log = logging.getLogger("tandem.up")


def ensure_secrets(path: Path) -> Path:
    """A secrets file with fresh random credentials, made once and kept (mode 600)."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        lines = [
            f"{name}={secrets.token_urlsafe(32)}"
            for name in ("TANDEM_OPERATOR_TOKEN", "TANDEM_ADMIN_TOKEN", "TANDEM_MANIFEST_KEY")
        ]
        path.touch(mode=0o600)
        path.write_text("\n".join(lines) + "\n")
    return path


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def _wait_healthy(proc: ServiceProcess, url: str, timeout_s: float) -> None:
    def ok() -> bool:
        try:
            return httpx.get(url, timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    proc.wait_until(ok, timeout_s=timeout_s, what=f"healthy at {url}")


class Stack:
    """Everything `make up` started, to stop in reverse order."""

    def __init__(self) -> None:
        self.procs: list[ServiceProcess] = []
        self.redis: RedisServer | None = None

    def stop(self) -> None:
        for proc in reversed(self.procs):
            log.info("stopping %s", proc.log_path.stem)
            proc.stop()
        if self.redis is not None:
            self.redis.stop()


def start_services(stack: Stack, net: Network, base_env: dict[str, str], timeout_s: float) -> list[Service]:
    started = []
    data = net.data
    for svc in services(net):
        for i in range(svc.replicas):
            name = svc.name if svc.replicas == 1 else f"{svc.name}-{i}"
            env = {**base_env, **svc.env, **(svc.replica_env[i] if svc.replica_env else {})}
            proc = ServiceProcess(svc.module, env=env, log_path=data / "logs" / f"{name}.log").start()
            stack.procs.append(proc)
            log.info("started %s (python -m %s, log %s)", name, svc.module, proc.log_path)
            if svc.health is not None and svc.port is not None:
                _wait_healthy(proc, f"http://127.0.0.1:{svc.port}{svc.health}", timeout_s)
        started.append(svc)
    return started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("var"), help="data, checkpoints, logs (default ./var)")
    parser.add_argument("--profile", choices=bootstrap.PROFILES, default="quick", help="starter VLWA training recipe")
    parser.add_argument("--timeout-s", type=float, default=300.0, help="how long a service may take to get healthy")
    parser.add_argument("--port-offset", type=int, default=0, help="add this to every port (two stacks on one host)")
    args = parser.parse_args(argv)
    configure_logging()
    data: Path = args.data.resolve()
    ports = Ports().shifted(args.port_offset)
    net = local_network(data, ports)
    busy = [p for p in ports.all() if not _port_free(p)]
    if busy:
        raise SystemExit(f"ports {busy} are in use (another `make up`?); stop it first or pass --port-offset")

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    base_env = {"TANDEM_SECRETS_FILE": str(ensure_secrets(data / "secrets.env")), "MUJOCO_GL": "egl"}
    stack = Stack()
    try:
        stack.redis = RedisServer(data / "redis", port=ports.redis).start()
        log.info("redis-server on %s (AOF in %s)", stack.redis.url, stack.redis.data_dir)
        router = ServiceProcess(
            "deploy.zenoh_router", ["--listen", f"tcp/127.0.0.1:{ports.zenoh}"], log_path=data / "logs" / "zenoh.log"
        )
        stack.procs.append(router.start())
        log.info("zenoh router on tcp/127.0.0.1:%d", ports.zenoh)
        bootstrap.run(data, args.profile)
        start_services(stack, net, base_env, args.timeout_s)
        print(
            f"\nTandem is up (data in {data}, logs in {data / 'logs'}):\n"
            f"  dashboard      http://127.0.0.1:{ports.central}/\n"
            f"  inference      http://127.0.0.1:{ports.inference}/docs  (POST /act)\n"
            f"  operator API   http://127.0.0.1:{ports.edge}/docs  (token in {base_env['TANDEM_SECRETS_FILE']})\n"
            "Ctrl-C stops everything.\n",
            flush=True,
        )
        while not stop.wait(1.0):
            dead = [p for p in stack.procs if not p.alive()]
            if dead:
                for p in dead:
                    log.error("%s exited (%s); last log lines:\n%s", p.log_path.stem, p.returncode, p.log_tail())
                break
    finally:
        stack.stop()
        log.info("stopped")


if __name__ == "__main__":
    main()
