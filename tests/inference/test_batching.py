"""Dynamic batching against a real server: concurrent requests share batches and each gets its own answer."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest
import torch

from shared.core.embodiments import get_embodiment
from shared.vlwa import VLWAPolicy
from shared.wire.inference_client import AsyncInferenceClient, InferenceClient, InferenceError, build_request
from shared.wire.schemas.act import ActResponse
from tests.inference.conftest import LiveServer, random_state, random_views

EMBODIMENTS = ("arm7", "biarm", "human")
INSTRUCTIONS = ("pick up the red cube", "open the drawer", "put the block on the mat")


def test_concurrent_requests_are_batched_and_each_gets_its_own_answer(
    server: LiveServer, reference_policy: VLWAPolicy
) -> None:
    n = 24
    rng = np.random.default_rng(1)
    cases = []
    for i in range(n):
        emb = EMBODIMENTS[i % 3]
        cases.append((emb, INSTRUCTIONS[i % 3], random_state(rng, emb), random_views(rng, emb)))
    start = threading.Barrier(n)
    batches_before = server.metric("tandem_inference_batch_size_count")

    def call(case: tuple) -> tuple[ActResponse, int, int]:
        emb, instruction, state, views = case
        req = build_request(embodiment=emb, instruction=instruction, state=state, views=views, return_embedding=True)
        with httpx.Client(base_url=server.url, timeout=60) as http:
            start.wait()
            r = http.post("/act", content=req.model_dump_json(), headers={"content-type": "application/json"})
        assert r.status_code == 200, r.text
        resp = ActResponse.model_validate_json(r.content)
        return resp, int(r.headers["x-tandem-batch"]), int(r.headers["x-tandem-batch-size"])

    with ThreadPoolExecutor(n) as pool:
        results = list(pool.map(call, cases))

    sizes = [size for _, _, size in results]
    batches = {batch for _, batch, _ in results}
    assert max(sizes) > 1 and len(batches) < n  # some requests really shared a batch
    assert server.metric("tandem_inference_batch_size_count") - batches_before == len(batches)
    for (emb_name, instruction, state, views), (resp, _, _) in zip(cases, results, strict=True):
        emb = get_embodiment(emb_name)
        native, canonical = np.array(resp.native), np.array(resp.canonical)
        assert native.shape == (16, emb.native_dim) and canonical.shape == (16, 130)
        assert np.all(canonical[:, emb.mask == 0] == 0)
        # The embedding depends only on this request's views and instruction, the native chunk on its state:
        # a response handed to the wrong request would fail both.
        expected = reference_policy.embedding(views, instruction, state, emb_name)
        np.testing.assert_allclose(resp.embedding, expected, atol=1e-4)
        np.testing.assert_allclose(native, reference_policy.action_space.native(emb, canonical, state), atol=1e-5)


def test_a_seeded_request_is_reproducible_and_matches_the_policy(
    server: LiveServer, reference_policy: VLWAPolicy
) -> None:
    rng = np.random.default_rng(2)
    state, views = random_state(rng, "arm7"), random_views(rng, "arm7")
    with InferenceClient(server.url) as client:
        a, b = (client.act(embodiment="arm7", instruction="stack", state=state, views=views, seed=11) for _ in range(2))
        c = client.act(embodiment="arm7", instruction="stack", state=state, views=views, seed=12)
    assert a.canonical == b.canonical and a.canonical != c.canonical
    expected = reference_policy.act(views, "stack", state, "arm7", generator=torch.Generator().manual_seed(11))
    np.testing.assert_allclose(a.canonical, expected.canonical, atol=1e-5)
    np.testing.assert_allclose(a.native, expected.native, atol=1e-5)


def test_noise_scale_reaches_the_policy_per_request(server: LiveServer, reference_policy: VLWAPolicy) -> None:
    rng = np.random.default_rng(4)
    state, views = random_state(rng, "arm7"), random_views(rng, "arm7")
    ask = {"embodiment": "arm7", "instruction": "stack", "state": state, "views": views}
    # Unseeded requests at 0 and 1 may share a batch: each must still get its own scale.
    asks = [{"noise_scale": 0.0}, {"noise_scale": 1.0}, {"noise_scale": 0.0}, {"noise_scale": 0.5, "seed": 3}]
    with InferenceClient(server.url) as client, ThreadPoolExecutor(len(asks)) as pool:
        zero_a, one, zero_b, half = pool.map(lambda extra: client.act(**ask, **extra), asks)
    expected = reference_policy.act(views, "stack", state, "arm7", noise_scale=0.0)
    np.testing.assert_allclose(zero_a.canonical, expected.canonical, atol=1e-5)
    np.testing.assert_allclose(zero_b.canonical, expected.canonical, atol=1e-5)
    assert not np.allclose(one.canonical, expected.canonical, atol=1e-3)
    seeded = reference_policy.act(
        views, "stack", state, "arm7", generator=torch.Generator().manual_seed(3), noise_scale=0.5
    )
    np.testing.assert_allclose(half.canonical, seeded.canonical, atol=1e-5)


def test_the_async_client_gets_each_concurrent_request_its_own_answer_and_raises_server_errors(
    server: LiveServer, reference_policy: VLWAPolicy
) -> None:
    rng = np.random.default_rng(3)
    cases = [(emb, random_state(rng, emb), random_views(rng, emb)) for emb in EMBODIMENTS * 4]

    async def run() -> tuple[list[ActResponse], InferenceError]:
        client = AsyncInferenceClient(server.url)
        try:
            requests = [
                build_request(embodiment=emb, instruction="stack", state=state, views=views, seed=5)
                for emb, state, views in cases
            ]
            answers = await asyncio.gather(*(client.act_request(r) for r in requests))
            emb, state, views = cases[0]
            bad = build_request(embodiment=emb, instruction="stack", state=state, views=views, residual_adapter="none")
            with pytest.raises(InferenceError) as failure:
                await client.act_request(bad)
            return list(answers), failure.value
        finally:
            await client.aclose()

    answers, error = asyncio.run(run())
    for (emb, state, views), resp in zip(cases, answers, strict=True):
        expected = reference_policy.act(views, "stack", state, emb, generator=torch.Generator().manual_seed(5))
        np.testing.assert_allclose(resp.canonical, expected.canonical, atol=1e-5)
    assert error.status == 422 and "residual_adapter" in str(error)
