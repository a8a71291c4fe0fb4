"""VLWA labels for recorded observations: the reference chunk and embedding, through the inference service.

Demonstrations arrive without them, and after a VLWA sync the stored ones are stale; both are fixed by
sending the recorded images, state and instruction to ``POST /act`` (mode ``eval``, no residual, a seed
derived from the recording and step so a relabel is reproducible) and keeping what comes back.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.core.embodiments import get_embodiment
from shared.recording.reader import Episode
from shared.wire.inference_client import InferenceClient


class StaleModelError(RuntimeError):
    """The inference service kept serving another VLWA than the one asked for."""


@dataclass(frozen=True)
class ReferenceLabel:
    reference: NDArray[np.float32]
    """(H, 130) the VLWA's canonical chunk"""
    embedding: NDArray[np.float32]
    model_version: int


def instruction_at(ep: Episode, t: int) -> str:
    """The instruction in force at step t (the last one written at or before it)."""
    text = ep.language
    for step, changed in ep.language_changes:
        if step <= t:
            text = changed
    return text


def label_seed(recording: str, step: int) -> int:
    return zlib.crc32(f"{recording}:{step}".encode()) & 0x7FFFFFFF


class Labeler:
    """Labels recorded steps with the VLWA the inference service serves."""

    def __init__(
        self,
        client: InferenceClient,
        client_id: str,
        *,
        wait_for_version_s: float = 120.0,
        concurrency: int = 8,
        noise_scale: float = 1.0,
    ) -> None:
        self.client = client
        self.client_id = client_id
        # The workers' noise scale: a relabelled reference must come from the distribution they act with.
        self.noise_scale = noise_scale
        self.wait_for_version_s = wait_for_version_s
        # Requests in flight at once: the service batches concurrent requests, so relabelling a buffer
        # after a VLWA sync runs at batch throughput instead of one round trip per step.
        self.concurrency = concurrency

    def label(self, ep: Episode, steps: Iterable[int], *, version: int | None = None) -> dict[int, ReferenceLabel]:
        """Labels for `steps` of `ep` (read with images) by VLWA `version` (None: whatever serves); raises
        `StaleModelError` when the service does not serve exactly `version` within `wait_for_version_s` (a
        rollback goes back to an older one), `InferenceError` when it is down."""
        emb = get_embodiment(ep.meta.embodiment)
        missing = [v for v in emb.views if v not in ep.images]
        if missing:
            raise ValueError(f"{ep.path}: recording lacks the images of views {missing} (read it with images=True)")
        wanted = sorted(set(steps))
        for t in wanted:
            if not 0 <= t < ep.num_steps:
                raise ValueError(f"{ep.path}: step {t} outside [0, {ep.num_steps})")
        if self.concurrency <= 1 or len(wanted) <= 1:
            return {t: self._label_step(ep, t, version) for t in wanted}
        with ThreadPoolExecutor(min(self.concurrency, len(wanted)), thread_name_prefix="label") as pool:
            return dict(zip(wanted, pool.map(lambda t: self._label_step(ep, t, version), wanted), strict=True))

    def _label_step(self, ep: Episode, t: int, version: int | None) -> ReferenceLabel:
        emb = get_embodiment(ep.meta.embodiment)
        deadline = time.monotonic() + self.wait_for_version_s
        delay = 0.1
        while True:
            resp = self.client.act(
                embodiment=emb.name,
                instruction=instruction_at(ep, t),
                state=ep.state[t],
                views={v: ep.images[v][t] for v in emb.views},
                mode="eval",
                client_id=self.client_id,
                step=t,
                return_embedding=True,
                seed=label_seed(ep.path.name, t),
                noise_scale=self.noise_scale,
            )
            if version is None or resp.model_version == version:
                break
            if time.monotonic() + delay > deadline:
                raise StaleModelError(
                    f"inference serves VLWA v{resp.model_version}, not v{version}, after {self.wait_for_version_s}s"
                )
            time.sleep(delay)
            delay = min(delay * 2, 2.0)
        if resp.embedding is None:
            raise ValueError("inference answered without the embedding it was asked for")
        return ReferenceLabel(
            np.asarray(resp.canonical, dtype=np.float32),
            np.asarray(resp.embedding, dtype=np.float32),
            resp.model_version,
        )
