"""The worker's side of `POST /act`: ask until answered, through inference restarts and missing adapters.

`shared.wire.inference_client.InferenceClient` already retries connection losses and 503s for a window; this
wraps it so that a rollout never gives up on a restarting service (the env simply waits, which a
simulator can do for free) and never stops because its edge has not published a residual adapter yet:
a request naming an adapter the service does not have (422) or cannot apply (409) is repeated without
it, and the adapter is tried again after `adapter_retry_s`. A real-time-chunking prefix from a version the
service no longer serves (409 after a hot swap) is dropped and the request repeated without it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shared.wire.inference_client import InferenceClient, InferenceError
from shared.wire.schemas.act import ActResponse

log = logging.getLogger(__name__)

_ADAPTER_STATUS = {409, 422}


class PolicyLink:
    """One env's connection to the inference service (one per thread: httpx clients are not shared)."""

    def __init__(
        self,
        url: str,
        *,
        client_id: str,
        adapter: str | None,
        stop: threading.Event,
        timeout_s: float = 10.0,
        retry_for_s: float = 5.0,
        adapter_retry_s: float = 10.0,
        noise_scale: float = 1.0,
    ) -> None:
        self.client_id = client_id
        self.noise_scale = noise_scale
        self.adapter = adapter
        self._stop = stop
        self._client = InferenceClient(url, timeout_s=timeout_s, retry_for_s=retry_for_s)
        self._adapter_retry_s = adapter_retry_s
        self._adapter_off_until = 0.0
        self.down_since: float | None = None
        self.last_outage_s: float | None = None
        self.counts: Counter[str] = Counter()

    def act(
        self, *, embodiment: str, instruction: str, state: NDArray[np.floating], views: Mapping[str, Any], **ids: Any
    ) -> ActResponse | None:
        """The policy's chunk for this observation (mode explore, embedding requested); None once stopped.
        `ids` are further request fields (ids, ``camera_world``, ``rtc``)."""
        while not self._stop.is_set():
            adapter = self.adapter if time.monotonic() >= self._adapter_off_until else None
            try:
                response = self._client.act(
                    embodiment=embodiment, instruction=instruction, state=state, views=views, mode="explore",
                    client_id=self.client_id, residual_adapter=adapter, return_embedding=True,
                    noise_scale=self.noise_scale, **ids,
                )  # fmt: skip
            except InferenceError as exc:
                if adapter is not None and exc.status in _ADAPTER_STATUS and "residual_adapter" in str(exc):
                    self._adapter_off_until = time.monotonic() + self._adapter_retry_s
                    self.counts["adapter_unavailable"] += 1
                    log.info("%s: adapter %r not usable (%s); asking without it", self.client_id, adapter, exc)
                    continue
                if exc.status == 409 and ids.get("rtc") is not None and "prefix_version" in str(exc):
                    ids = {**ids, "rtc": None}
                    self.counts["prefix_refused"] += 1
                    continue
                if exc.status is not None:
                    raise  # a refused request is a bug on this side: retrying would not help
                self._outage(exc)
                continue
            self._recovered()
            return response
        return None

    def _outage(self, exc: InferenceError) -> None:
        self.counts["unavailable"] += 1
        if self.down_since is None:
            self.down_since = time.monotonic()
            self.counts["outages"] += 1
            log.warning("%s: inference unavailable, holding the env and retrying: %s", self.client_id, exc)

    def _recovered(self) -> None:
        if self.down_since is not None:
            self.last_outage_s = time.monotonic() - self.down_since
            log.warning("%s: inference back after %.1f s", self.client_id, self.last_outage_s)
            self.down_since = None

    def close(self) -> None:
        self._client.close()
