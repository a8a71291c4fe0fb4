"""Run Tandem services as real child processes in tests and benchmarks, with logs kept on disk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path


class ServiceProcess:
    """`python -m <module> <args>` with extra environment; output goes to `log_path`."""

    def __init__(
        self,
        module: str,
        args: Sequence[str] = (),
        *,
        env: Mapping[str, str] | None = None,
        log_path: Path,
        cwd: Path | None = None,
    ) -> None:
        self.module = module
        self.args = list(args)
        self.env = {**os.environ, **(env or {})}
        self.log_path = Path(log_path)
        self.cwd = cwd
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> ServiceProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", self.module, *self.args],
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=self.cwd,
        )
        log.close()
        return self

    @property
    def pid(self) -> int:
        assert self._proc is not None
        return self._proc.pid

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def wait_until(self, condition: Callable[[], bool], timeout_s: float = 30.0, what: str = "ready") -> None:
        """Poll `condition` until true; raise with the log tail if the process dies or time runs out."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if not self.alive():
                raise RuntimeError(f"{self.module} exited ({self.returncode}) before {what}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.module} not {what} after {timeout_s}s:\n{self.log_tail()}")
            time.sleep(0.05)

    @property
    def returncode(self) -> int | None:
        return None if self._proc is None else self._proc.poll()

    def log_tail(self, lines: int = 40) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except FileNotFoundError:
            return "(no log)"

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        self._send(signal.SIGKILL)

    def interrupt(self, timeout_s: float = 30.0) -> int | None:
        """SIGINT (Ctrl-C), then SIGKILL if it does not exit in time. Returns the exit code."""
        self._send(signal.SIGINT, timeout_s)
        return self.returncode

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGTERM, then SIGKILL if it does not exit in time. Returns the exit code."""
        self._send(signal.SIGTERM, timeout_s)
        return self.returncode

    def _send(self, sig: signal.Signals, timeout_s: float = 10.0) -> None:
        if self._proc is None or self._proc.poll() is not None:
            return
        self._proc.send_signal(sig)
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=10)

    def __enter__(self) -> ServiceProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
