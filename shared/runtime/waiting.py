"""Waiting on a condition in tests and benchmarks, instead of sleeping a fixed time."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from shared.runtime.processes import ServiceProcess


def wait_until(
    cond: Callable[[], Any],
    timeout_s: float = 30.0,
    what: str = "condition",
    *procs: ServiceProcess,
    interval_s: float = 0.02,
) -> Any:
    """Poll `cond` every `interval_s` until it returns something truthy, and return that; fail naming `what`
    (with the log tails of `procs`) when time runs out or one of `procs` exits first."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        for p in procs:
            if not p.alive():
                raise AssertionError(f"{p.module} exited ({p.returncode}) waiting for {what}:\n{p.log_tail()}")
        if time.monotonic() > deadline:
            tails = "".join(f"\n--- {p.module}:\n{p.log_tail(25)}" for p in procs)
            raise AssertionError(f"{what} not met after {timeout_s}s{tails}")
        time.sleep(interval_s)
