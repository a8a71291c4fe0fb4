"""The batcher alone (asyncio, no model): batch sizes, limits, errors, and a collector that never dies."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Sequence

import pytest

from services.inference.batcher import Batcher


class Recorder:
    def __init__(self, fail_on: int | None = None) -> None:
        self.batches: list[list[int]] = []
        self.fail_on = fail_on
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()

    def __call__(self, items: Sequence[int]) -> list[int | Exception]:
        self.entered.set()
        self.gate.wait()
        self.batches.append(list(items))
        if self.fail_on is not None and self.fail_on in items:
            raise RuntimeError("model crashed")
        return [x * 10 if x >= 0 else ValueError(f"bad item {x}") for x in items]


async def _run(batcher: Batcher, items: list[int]) -> list[object]:
    batcher.start()
    try:
        return await asyncio.gather(*(batcher.submit(x) for x in items), return_exceptions=True)
    finally:
        await batcher.stop()


def test_requests_queued_while_the_model_is_busy_form_one_batch() -> None:
    rec = Recorder()
    rec.gate.clear()  # the first batch blocks until everything else is queued

    async def scenario() -> list[object]:
        batcher = Batcher(rec, max_batch=8, max_wait_s=0.0)
        batcher.start()
        first = asyncio.ensure_future(batcher.submit(0))
        while not rec.entered.is_set():  # the collector has taken item 0 and runs it
            await asyncio.sleep(0.001)
        rest = [asyncio.ensure_future(batcher.submit(x)) for x in range(1, 11)]
        while batcher.queued < 10:
            await asyncio.sleep(0.001)
        rec.gate.set()
        out = await asyncio.gather(first, *rest)
        await batcher.stop()
        return out

    out = asyncio.run(scenario())
    assert [r for r, _ in out] == [x * 10 for x in range(11)]
    assert [len(b) for b in rec.batches] == [1, 8, 2]  # max_batch caps the second batch


def test_a_lone_request_runs_at_once_and_results_keep_their_order() -> None:
    rec = Recorder()
    out = asyncio.run(_run(Batcher(rec, max_batch=4, max_wait_s=10.0), [7]))
    assert out[0][0] == 70  # type: ignore[index]
    assert rec.batches == [[7]]  # a lone client never waits for max_wait_s (10 s here)


def test_per_item_errors_reach_only_their_request() -> None:
    out = asyncio.run(_run(Batcher(Recorder(), max_batch=4, max_wait_s=0.01), [1, -2, 3]))
    assert out[0][0] == 10 and out[2][0] == 30  # type: ignore[index]
    assert isinstance(out[1], ValueError)


def test_a_failing_batch_fails_its_requests_and_the_batcher_keeps_going() -> None:
    rec = Recorder(fail_on=5)

    async def scenario() -> tuple[list[object], object]:
        batcher = Batcher(rec, max_batch=4, max_wait_s=0.01)
        batcher.start()
        failed = await asyncio.gather(batcher.submit(5), return_exceptions=True)
        later = await batcher.submit(6)
        await batcher.stop()
        return failed, later

    failed, later = asyncio.run(scenario())
    assert isinstance(failed[0], RuntimeError) and later[0] == 60  # type: ignore[index]


def test_max_batch_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_batch"):
        Batcher(Recorder(), max_batch=0, max_wait_s=0.0)


def test_closed_loop_clients_converge_to_full_batches_instead_of_alternating_halves() -> None:
    """8 clients that each send again as soon as answered, started as two groups of 4 (the first
    group's batch runs while the second queues): batches grow to all 8 instead of 4, 4, 4, ..."""
    rec = Recorder()
    rec.gate.clear()

    async def client(batcher: Batcher, x: int, rounds: int) -> None:
        for _ in range(rounds):
            await batcher.submit(x)

    async def scenario() -> None:
        batcher = Batcher(rec, max_batch=8, max_wait_s=1.0)
        batcher.start()
        first = [asyncio.ensure_future(client(batcher, x, 6)) for x in range(4)]
        while not rec.entered.is_set():  # the first group's batch is running
            await asyncio.sleep(0.001)
        second = [asyncio.ensure_future(client(batcher, x, 6)) for x in range(4, 8)]
        while batcher.queued < 4:
            await asyncio.sleep(0.001)
        rec.gate.set()
        await asyncio.gather(*first, *second)
        await batcher.stop()

    asyncio.run(scenario())
    sizes = [len(b) for b in rec.batches]
    assert sum(sizes) == 48
    assert sizes[2:-1] == [8] * (len(sizes) - 3), sizes  # after the two start-up batches, full ones


class Log:
    """What ran on the batch thread, in order: ("batch", items) and ("call", name)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, object]] = []
        self.threads: set[int] = set()
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()

    def run(self, items: Sequence[int]) -> list[int]:
        self.entered.set()
        self.gate.wait()
        self.threads.add(threading.get_ident())
        self.events.append(("batch", list(items)))
        return [x * 10 for x in items]

    def call(self, name: str, fail: bool = False) -> str:
        self.threads.add(threading.get_ident())
        self.events.append(("call", name))
        if fail:
            raise RuntimeError(f"{name} failed")
        return name.upper()


def test_calls_run_on_the_batch_thread_one_between_two_batches() -> None:
    log = Log()
    log.gate.clear()

    async def client(batcher: Batcher, x: int) -> None:
        for _ in range(5):
            await batcher.submit(x)

    async def scenario() -> list[object]:
        batcher = Batcher(log.run, max_batch=8, max_wait_s=1.0)
        batcher.start()
        clients = [asyncio.ensure_future(client(batcher, x)) for x in range(4)]
        while not log.entered.is_set():  # the first batch is running (and held)
            await asyncio.sleep(0.001)
        calls = [batcher.call(lambda n=n: log.call(n)) for n in ("a", "b", "c")]
        await asyncio.sleep(0.01)  # the wake-ups are in the queue now
        assert batcher.queued == 0  # they are not requests
        log.gate.set()
        await asyncio.gather(*clients)
        results = [await asyncio.wrap_future(c) for c in calls]
        await batcher.stop()
        return results

    assert asyncio.run(scenario()) == ["A", "B", "C"]
    kinds = [kind for kind, _ in log.events]
    assert kinds.count("call") == 3 and kinds.count("batch") >= 4
    first_calls = [i for i, k in enumerate(kinds) if k == "call"]
    # Requests kept coming, so each call waited for a batch of its own: never two calls in a row.
    assert all(kinds[i + 1] == "batch" for i in first_calls[:-1]), kinds
    assert len(log.threads) == 1  # batches and calls share the one batch thread


def test_calls_run_while_idle_and_their_errors_reach_the_caller() -> None:
    log = Log()

    async def scenario() -> tuple[str, BaseException | None]:
        batcher = Batcher(log.run, max_batch=4, max_wait_s=0.01)
        batcher.start()
        # From another thread, as the weight followers call it; no request is ever submitted.
        ok = await asyncio.to_thread(lambda: batcher.call(lambda: log.call("idle")).result(timeout=10))
        bad = batcher.call(lambda: log.call("broken", fail=True))
        error = None
        try:
            await asyncio.wrap_future(bad)
        except RuntimeError as exc:
            error = exc
        await batcher.stop()
        return ok, error

    ok, error = asyncio.run(scenario())
    assert ok == "IDLE"
    assert isinstance(error, RuntimeError) and "broken failed" in str(error)
    assert [kind for kind, _ in log.events] == ["call", "call"]


def test_stop_cancels_calls_that_have_not_run() -> None:
    log = Log()
    log.gate.clear()

    async def scenario() -> bool:
        batcher = Batcher(log.run, max_batch=4, max_wait_s=0.0)
        batcher.start()
        request = asyncio.ensure_future(batcher.submit(1))
        while not log.entered.is_set():
            await asyncio.sleep(0.001)
        pending = batcher.call(lambda: log.call("never"))
        # stop() waits for the batch thread, so the held batch is let go from another thread.
        release = threading.Timer(0.05, log.gate.set)
        release.start()
        await batcher.stop()
        release.join()
        request.cancel()
        return pending.cancelled()

    assert asyncio.run(scenario())
    assert ("call", "never") not in log.events


def test_a_call_running_when_the_batcher_stops_still_answers_its_caller() -> None:
    running, release = threading.Event(), threading.Event()

    def slow() -> str:
        running.set()
        release.wait(10)
        return "done"

    async def scenario() -> str:
        batcher = Batcher(Log().run, max_batch=4, max_wait_s=0.0)
        batcher.start()
        future = batcher.call(slow)
        await asyncio.to_thread(running.wait, 10)
        threading.Timer(0.05, release.set).start()  # stop() waits for the batch thread
        await batcher.stop()
        return future.result(timeout=5)

    assert asyncio.run(scenario()) == "done"
