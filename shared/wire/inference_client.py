"""A small client for the inference service's `POST /act` (used by rollout workers and benchmarks).

Requests go as msgpack by default (images as raw bytes, no base64). Connection failures and 503s
(no model loaded yet, or the service restarting) are retried with backoff for up to `retry_for_s`;
other errors raise at once with the server's message.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping, Sequence
from typing import Any

import aiohttp
import httpx
import numpy as np
from numpy.typing import NDArray

from shared.wire import codec
from shared.wire.images import encode_image
from shared.wire.schemas.act import ActRequestBase, ActResponse, act_request

MSGPACK = "application/msgpack"
_RETRYABLE_STATUS = {502, 503, 504}


class InferenceError(RuntimeError):
    """The service answered with an error, or stayed unreachable for the whole retry window."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


def build_request(
    *,
    embodiment: str,
    instruction: str,
    state: Sequence[float] | NDArray,
    views: Mapping[str, NDArray[np.uint8] | None],
    image_format: str = "raw",
    camera_world: NDArray | None = None,
    **fields: Any,
) -> ActRequestBase:
    """An `ActRequest` from numpy observations (views that are None are left out)."""
    return act_request(
        embodiment=embodiment,
        instruction=instruction,
        state=[float(x) for x in np.asarray(state, dtype=np.float64).ravel()],
        images={name: encode_image(img, image_format) for name, img in views.items() if img is not None},
        camera_world=None if camera_world is None else np.asarray(camera_world, dtype=float).tolist(),
        **fields,
    )


def _body(request: ActRequestBase, encoding: str) -> tuple[bytes, dict[str, str]]:
    if encoding == "msgpack":
        return codec.packb(request.model_dump(mode="python", exclude_none=True)), {
            "content-type": MSGPACK,
            "accept": MSGPACK,
        }
    return request.model_dump_json(exclude_none=True).encode(), {"content-type": "application/json"}


def _parse(resp: httpx.Response) -> ActResponse:
    return _parse_body(resp.status_code, resp.headers.get("content-type", ""), resp.content)


def _parse_body(status: int, content_type: str, content: bytes) -> ActResponse:
    if status != 200:
        text = content[:500].decode("utf-8", "replace")
        raise InferenceError(f"POST /act -> {status}: {text}", status)
    if content_type.startswith(MSGPACK):
        return ActResponse.model_validate(codec.unpackb(content))
    return ActResponse.model_validate_json(content)


class InferenceClient:
    """Blocking client; one per thread (httpx.Client keeps connections alive)."""

    def __init__(
        self,
        base_url: str,
        *,
        timeout_s: float = 10.0,
        retry_for_s: float = 30.0,
        encoding: str = "msgpack",
        image_format: str = "raw",
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.retry_for_s = retry_for_s
        self.encoding = encoding
        self.image_format = image_format
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s)

    def act_request(self, request: ActRequestBase) -> ActResponse:
        body, headers = _body(request, self.encoding)
        deadline = time.monotonic() + self.retry_for_s
        delay = 0.05
        while True:
            try:
                resp = self._http.post("/act", content=body, headers=headers)
                if resp.status_code not in _RETRYABLE_STATUS:
                    return _parse(resp)
                failure = f"{resp.status_code}: {resp.text[:200]}"
            except httpx.TransportError as exc:
                failure = f"{type(exc).__name__}: {exc}"
            if time.monotonic() + delay > deadline:
                raise InferenceError(f"{self.base_url} unavailable for {self.retry_for_s}s (last: {failure})")
            time.sleep(delay)
            delay = min(delay * 2, 1.0)

    def act(self, **fields: Any) -> ActResponse:
        """`build_request(**fields)` and send it; see `ActRequest` for the fields."""
        fields.setdefault("image_format", self.image_format)
        return self.act_request(build_request(**fields))

    def get_json(self, path: str) -> Any:
        resp = self._http.get(path)
        resp.raise_for_status()
        return resp.json()

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> InferenceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncInferenceClient:
    """asyncio client, for many concurrent requests from one process (benchmarks, load tests).

    aiohttp rather than httpx here: a loopback round trip of a 25 KB body measured 0.4-0.6 ms with
    aiohttp against 1.4-1.5 ms with httpx.AsyncClient on this project's 2-core machine, and at 64
    concurrent clients the client's own CPU time competes with the server it measures."""

    def __init__(self, base_url: str, *, timeout_s: float = 30.0, encoding: str = "msgpack", limits: int = 128) -> None:
        self.base_url = base_url.rstrip("/")
        self.encoding = encoding
        self._timeout = aiohttp.ClientTimeout(total=timeout_s)
        self._limits = limits
        self._http: aiohttp.ClientSession | None = None

    def _session(self) -> aiohttp.ClientSession:
        # Created on first use: a ClientSession belongs to the event loop that is running when it is made.
        if self._http is None:
            connector = aiohttp.TCPConnector(limit=self._limits, limit_per_host=self._limits)
            self._http = aiohttp.ClientSession(self.base_url, connector=connector, timeout=self._timeout)
        return self._http

    async def act_request(self, request: ActRequestBase, *, retry_for_s: float = 0.0) -> ActResponse:
        body, headers = _body(request, self.encoding)
        deadline = time.monotonic() + retry_for_s
        while True:
            try:
                async with self._session().post("/act", data=body, headers=headers) as resp:
                    content = await resp.read()
                    if resp.status not in _RETRYABLE_STATUS or time.monotonic() > deadline:
                        return _parse_body(resp.status, resp.headers.get("content-type", ""), content)
            except (aiohttp.ClientConnectionError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
            await asyncio.sleep(0.05)

    async def aclose(self) -> None:
        if self._http is not None:
            await self._http.close()
