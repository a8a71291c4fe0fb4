"""Pacing env steps to a robot's control rate, so that a simulated env spends real time on every step.

Unpaced (rate 0), a simulator steps as fast as it can, and a chunk's steps take a few milliseconds: any
network round trip is then longer than the rest of a chunk. Paced, the env behaves like the robot it stands
for: each step starts one control period after the previous one (a late step starts at once, and the
schedule restarts from it instead of rushing to catch up).
"""

from __future__ import annotations

import threading
import time


class Pace:
    def __init__(self, hz: float, stop: threading.Event) -> None:
        if hz < 0:
            raise ValueError(f"control rate must be >= 0 (0: unpaced), got {hz}")
        self.period = 1.0 / hz if hz else 0.0
        self._stop = stop
        self._next: float | None = None

    def tick(self) -> None:
        """Wait for the next step's start (returns at once unpaced, or when stopping)."""
        if not self.period:
            return
        now = time.monotonic()
        if self._next is not None and self._next > now:
            self._stop.wait(self._next - now)
            now = time.monotonic()
        self._next = now + self.period
