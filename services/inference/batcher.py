"""Dynamic batching: concurrent requests gathered into one call of a batch function on a worker thread.

One collector task takes what is queued when the worker is free. How long it waits for more adapts to
the load: it waits (at most `max_wait_s`) only until as many requests are queued as were in play when the
previous batch finished (that batch's own requests, whose clients typically come straight back, plus the
ones queued behind it). So a lone client never waits, and a steady set of N closed-loop clients lands in
batches of N instead of settling into two alternating half batches (measured at 16 clients, 2 torch
threads: mean batch 9.5 and 164 req/s before, see benchmarks/act_latency.py; the policy runs a batch of
16 at 1.4x the rate of a batch of 8 on this machine). The batch function runs on a single worker thread,
never on the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class _Pending(Generic[T, R]):
    item: T
    future: asyncio.Future[tuple[R, float]]
    enqueued: float


class Batcher(Generic[T, R]):
    """`await submit(item)` -> (result, queue seconds); `run(items) -> results` (a result may be an Exception)."""

    def __init__(
        self,
        run: Callable[[Sequence[T]], Sequence[R | Exception]],
        *,
        max_batch: int,
        max_wait_s: float,
        on_batch: Callable[[int, float], None] | None = None,
    ) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be at least 1, got {max_batch}")
        self.max_batch = max_batch
        self.max_wait_s = max_wait_s
        self._run = run
        self._on_batch = on_batch
        self._queue: asyncio.Queue[_Pending[T, R]] | None = None
        self._task: asyncio.Task[None] | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy")
        self._expected = 1
        """requests in play when the last batch finished: how many the next one waits for"""

    def start(self) -> None:
        self._queue = asyncio.Queue()
        self._task = asyncio.get_running_loop().create_task(self._collect(), name="batcher")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._executor.shutdown(wait=True, cancel_futures=True)

    @property
    def queued(self) -> int:
        return 0 if self._queue is None else self._queue.qsize()

    async def submit(self, item: T) -> tuple[R, float]:
        if self._queue is None:
            raise RuntimeError("batcher not started")
        future: asyncio.Future[tuple[R, float]] = asyncio.get_running_loop().create_future()
        self._queue.put_nowait(_Pending(item, future, time.perf_counter()))
        return await future

    async def _collect(self) -> None:
        assert self._queue is not None
        queue = self._queue
        loop = asyncio.get_running_loop()
        while True:
            batch = [await queue.get()]
            target = min(self.max_batch, self._expected)
            deadline = loop.time() + self.max_wait_s
            while len(batch) < self.max_batch:
                if queue.empty() and len(batch) >= target:
                    break
                try:
                    if queue.empty():
                        batch.append(await asyncio.wait_for(queue.get(), deadline - loop.time()))
                    else:
                        batch.append(queue.get_nowait())
                except TimeoutError:
                    break
            # Requests whose clients went away are not worth computing.
            batch = [p for p in batch if not p.future.done()]
            if not batch:
                continue
            started = time.perf_counter()
            try:
                results = list(await loop.run_in_executor(self._executor, self._run, [p.item for p in batch]))
                if len(results) != len(batch):
                    raise RuntimeError(f"batch function returned {len(results)} results for {len(batch)} items")
            except Exception as exc:
                log.exception("batch of %d failed", len(batch))
                results = [exc] * len(batch)
            self._expected = len(batch) + queue.qsize()
            if self._on_batch is not None:
                self._on_batch(len(batch), time.perf_counter() - started)
            for p, r in zip(batch, results, strict=True):
                if p.future.done():
                    continue
                if isinstance(r, Exception):
                    p.future.set_exception(r)
                else:
                    p.future.set_result((r, started - p.enqueued))
