"""A docker-compose project driven from a test: the real engine and CLI, reached only through 127.0.0.1.

Without a Docker engine (or docker-compose) the test is skipped outside CI and fails under CI (`CI=true`):
`.ci/run` installs and starts both, so their absence there is a broken setup, not a reason to pass.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from shared.runtime.waiting import wait_until

WHY = "needs a running Docker engine and docker-compose (apt-get install docker.io docker-compose; dockerd)"


def require_docker() -> None:
    """Skip (fail under CI) unless `docker info` answers and docker-compose is on PATH."""
    ok = shutil.which("docker-compose") is not None and shutil.which("docker") is not None
    if ok:
        ok = subprocess.run(["docker", "info"], check=False, capture_output=True, timeout=60).returncode == 0
    if not ok:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true: {WHY}")
        pytest.skip(WHY)


def wait_for(cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """`wait_until` every 0.5 s (each poll is an HTTP call or a `docker inspect`), counting an HTTP error or a
    not-yet-complete answer as not yet."""

    def tolerant() -> Any:
        try:
            return cond()
        except (httpx.HTTPError, LookupError, TypeError, ValueError):
            return None

    return wait_until(tolerant, timeout_s, what, interval_s=0.5)


@dataclass
class ComposeProject:
    """`docker-compose -p <name> -f <files...>` with the output of every command kept for failure reports."""

    name: str
    files: Sequence[Path]
    cwd: Path
    log: list[str] = field(default_factory=list)

    def run(self, *args: str, timeout_s: float = 600, check: bool = True) -> str:
        cmd = [
            "docker-compose",
            "--ansi",
            "never",
            "-p",
            self.name,
            *(a for f in self.files for a in ("-f", str(f))),
            *args,
        ]
        proc = subprocess.run(cmd, cwd=self.cwd, capture_output=True, text=True, timeout=timeout_s, check=False)
        self.log.append(f"$ {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
        if check and proc.returncode != 0:
            raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
        return proc.stdout

    def up(self, *services: str, timeout_s: float = 900) -> None:
        self.run("up", "-d", *services, timeout_s=timeout_s)

    def down(self, *, volumes: bool = False) -> None:
        self.run("down", "-t", "20", *(["-v"] if volumes else []), "--remove-orphans", timeout_s=300)

    def container(self, service: str, index: int = 1) -> str:
        return f"{self.name}_{service}_{index}"

    def containers(self, *, all_states: bool = False) -> list[str]:
        """Names of this project's containers (running only, unless `all_states`)."""
        args = ["docker", "ps", "--filter", f"label=com.docker.compose.project={self.name}", "--format", "{{.Names}}"]
        if all_states:
            args.insert(2, "-a")
        return subprocess.run(args, check=True, capture_output=True, text=True).stdout.split()

    def volumes(self) -> list[str]:
        args = ["docker", "volume", "ls", "-q", "--filter", f"label=com.docker.compose.project={self.name}"]
        return subprocess.run(args, check=True, capture_output=True, text=True).stdout.split()

    def inspect(self, container: str) -> dict[str, Any]:
        out = subprocess.run(["docker", "inspect", container], check=True, capture_output=True, text=True).stdout
        return json.loads(out)[0]

    def health(self, container: str) -> str | None:
        state = self.inspect(container)["State"]
        return state.get("Health", {}).get("Status")

    def wait_healthy(self, services: Sequence[str], timeout_s: float) -> None:
        names = [self.container(s) for s in services]
        wait_for(lambda: all(self.health(n) == "healthy" for n in names), timeout_s, f"{', '.join(services)} healthy")

    def started_at(self, container: str) -> str:
        return self.inspect(container)["State"]["StartedAt"]

    def wait_restarted(self, container: str, since: str, timeout_s: float) -> None:
        """Until `container` has started again after `since` (its previous StartedAt) and is healthy."""
        wait_for(
            lambda: self.started_at(container) != since and self.health(container) == "healthy",
            timeout_s,
            f"{container} restarted and healthy",
        )

    def process_uids(self, container: str) -> list[int]:
        """The user ids of every process in `container` (as the host's `ps` sees them)."""
        cmd = ["docker", "top", container, "-eo", "pid,uid"]  # docker top needs the pid column
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        return [int(line.split()[1]) for line in out.splitlines()[1:] if line.strip()]

    def kill(self, container: str) -> None:
        subprocess.run(["docker", "kill", container], check=True, capture_output=True)

    def crash(self, container: str) -> None:
        """SIGKILL the container's main process from the host: a crash, as opposed to `docker kill` (which
        Docker counts as a manual stop and does not restart)."""
        pid = self.inspect(container)["State"]["Pid"]
        os.kill(pid, 9)

    def network(self, name: str) -> str:
        return f"{self.name}_{name}"

    def disconnect(self, network: str, container: str) -> None:
        subprocess.run(["docker", "network", "disconnect", self.network(network), container], check=True)

    def connect(self, network: str, container: str, aliases: Sequence[str] = ()) -> None:
        alias_args = [a for alias in aliases for a in ("--alias", alias)]
        cmd = ["docker", "network", "connect", *alias_args, self.network(network), container]
        subprocess.run(cmd, check=True)

    def logs(self, tail: int = 60) -> str:
        return self.run("logs", "--no-color", "--tail", str(tail), check=False, timeout_s=120)
