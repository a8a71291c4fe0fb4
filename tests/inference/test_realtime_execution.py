"""Real-time chunk execution against a real inference service, with latency added on the wire."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from shared.evaluation.realtime import RealTimeConfig, run_realtime_trial
from shared.sim import TandemEnv, make_env
from shared.testing.wire_delay import WireDelay
from shared.wire.inference_client import InferenceClient
from tests.inference.conftest import LiveServer

DELAY_S = 0.2


@pytest.fixture
def wire(server: LiveServer) -> Iterator[WireDelay]:
    with WireDelay(server.settings.port, delay_s=DELAY_S) as proxy:
        yield proxy


@pytest.fixture
def env() -> Iterator[TandemEnv]:
    e = make_env("arm7", "cube_in_bin", max_steps=40)
    yield e
    e.close()


def test_the_wire_adds_the_delay_to_every_response(server: LiveServer, wire: WireDelay) -> None:
    with httpx.Client(base_url=wire.url) as http:
        direct = server.http.get("/version").json()
        for delay in (0.0, DELAY_S):
            wire.delay_s = delay
            t0 = time.perf_counter()
            assert http.get("/version").json() == direct  # the bytes pass unchanged
            assert time.perf_counter() - t0 >= delay


def test_sync_waits_the_delay_at_every_boundary_and_rtc_never(wire: WireDelay, env: TandemEnv) -> None:
    with InferenceClient(wire.url) as client:
        sync = run_realtime_trial(env, client, 7, RealTimeConfig("sync", execute_steps=8))
        rtc = run_realtime_trial(env, client, 7, RealTimeConfig("rtc", execute_steps=8))
    boundaries = len(sync.in_flight)
    assert boundaries >= 3 and sync.result.steps == rtc.result.steps == 40
    assert sync.wait_s >= boundaries * DELAY_S  # the whole delay, every time
    assert min(sync.in_flight) >= 2  # 200 ms and the round trip: into the third 100 ms step
    assert rtc.wait_s == 0.0  # 16 - 8 steps left of every chunk when its successor is asked for
    assert rtc.first_wait_s >= DELAY_S  # only the first chunk is waited for
    # every RTC request carried a prefix, with the delay measured from the flights before it
    assert len(rtc.sent_delays) == len(rtc.in_flight)
    assert rtc.sent_delays[0] == 0 and rtc.sent_delays[1:] == [
        max(rtc.in_flight[max(0, i - 4) : i + 1]) for i in range(len(rtc.in_flight) - 1)
    ]
    assert np.all(np.isfinite(rtc.jumps)) and len(rtc.jumps) == len(rtc.in_flight)
