"""Dynamic batching: concurrent requests gathered into one call of a batch function on a worker thread.

One collector task takes what is queued when the worker is free. How long it waits for more adapts to
the load: it waits (at most `max_wait_s`) only until as many requests are queued as were in play when the
previous batch finished (that batch's own requests, whose clients typically come straight back, plus the
ones queued behind it). So a lone client never waits, and a steady set of N closed-loop clients lands in
batches of N instead of settling into two alternating half batches (measured at 16 clients, 2 torch
threads: mean batch 9.5 and 164 req/s before, see benchmarks/act_latency.py; the policy runs a batch of
16 at 1.4x the rate of a batch of 8 on this machine). The batch function runs on a single worker thread,
never on the event loop.

`call(fn)` runs other work on that thread (the inference service builds new weights there): at most one
call between two batches, so work split into several calls holds up any one batch by one piece of it;
when no requests wait, queued calls run one after the other.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")
V = TypeVar("V")


@dataclass
class _Pending(Generic[T, R]):
    item: T
    future: asyncio.Future[tuple[R, float]]
    enqueued: float


_WAKE = object()
"""Put in the request queue by `call`, to wake an idle collector; never part of a batch."""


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
        self._queue: asyncio.Queue[_Pending[T, R] | object] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy")
        self._calls: deque[tuple[Callable[[], object], Future[object]]] = deque()
        self._calls_lock = threading.Lock()
        self._wakes = 0
        """wake-ups in the queue (touched on the event loop only): `queued` counts requests alone"""
        self._expected = 1
        """requests in play when the last batch finished: how many the next one waits for"""

    def start(self) -> None:
        self._queue = asyncio.Queue()
        self._loop = asyncio.get_running_loop()
        self._task = self._loop.create_task(self._collect(), name="batcher")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        with self._calls_lock:
            calls, self._calls = list(self._calls), deque()
        for _, future in calls:
            future.cancel()
        self._executor.shutdown(wait=True, cancel_futures=True)

    def call(self, fn: Callable[[], V]) -> Future[V]:
        """Run `fn` on the batch thread, between two batches (never alongside one); from any thread."""
        if self._loop is None or self._queue is None:
            raise RuntimeError("batcher not started")
        future: Future[V] = Future()
        with self._calls_lock:
            self._calls.append((fn, future))  # type: ignore[arg-type]
        self._loop.call_soon_threadsafe(self._wake)
        return future

    def _wake(self) -> None:
        assert self._queue is not None
        self._wakes += 1
        self._queue.put_nowait(_WAKE)

    def _is_request(self, item: object) -> bool:
        """Take `item` off the queue's books: True for a request, False for a wake-up."""
        if isinstance(item, _Pending):
            return True
        self._wakes -= 1
        return False

    async def _run_call(self) -> None:
        """One queued call on the batch thread."""
        with self._calls_lock:
            if not self._calls:
                return
            fn, future = self._calls.popleft()
        if future.set_running_or_notify_cancel():
            # The batch thread settles the future itself, so a caller waiting on it is answered even if
            # this coroutine is cancelled (stop) while the call runs.
            await asyncio.wrap_future(self._executor.submit(_settle, future, fn))

    @property
    def queued(self) -> int:
        """Requests waiting for a batch."""
        return 0 if self._queue is None else self._queue.qsize() - self._wakes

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
            if self._calls and queue.empty():
                await self._run_call()  # idle: queued calls run now, one at a time
                continue
            first = await queue.get()
            if not self._is_request(first):
                continue  # a wake-up: the loop head runs the call
            assert isinstance(first, _Pending)
            pending: list[_Pending[T, R]] = [first]
            target = min(self.max_batch, self._expected)
            deadline = loop.time() + self.max_wait_s
            while len(pending) < self.max_batch:
                if queue.empty() and len(pending) >= target:
                    break
                try:
                    if queue.empty():
                        got = await asyncio.wait_for(queue.get(), deadline - loop.time())
                    else:
                        got = queue.get_nowait()
                except TimeoutError:
                    break
                if self._is_request(got):
                    pending.append(got)  # type: ignore[arg-type]
            # Requests whose clients went away are not worth computing.
            batch = [p for p in pending if not p.future.done()]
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
            self._expected = len(batch) + self.queued
            if self._on_batch is not None:
                self._on_batch(len(batch), time.perf_counter() - started)
            for p, r in zip(batch, results, strict=True):
                if p.future.done():
                    continue
                if isinstance(r, Exception):
                    p.future.set_exception(r)
                else:
                    p.future.set_result((r, started - p.enqueued))
            await self._run_call()  # at most one call between two batches


def _settle(future: Future[V], fn: Callable[[], V]) -> None:
    try:
        result = fn()
    except BaseException as exc:  # the caller gets whatever fn raised
        future.set_exception(exc)
    else:
        future.set_result(result)
