"""HTTP routes of the inference service (thin: the work is in `wire`, `inputs`, the batcher and `serving`)."""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field

from services.inference.errors import ActError
from services.inference.inputs import decode_views, make_job, needs_decoding
from services.inference.runtime import Runtime
from services.inference.serving import AdapterMismatchError, NonFiniteOutputError
from services.inference.wire import (
    ACT_OPENAPI,
    encode_response,
    parse_act_request,
    read_body,
    request_encoding,
    response_encoding,
)
from shared.wire.schemas.act import ActResponse, Timing
from shared.wire.schemas.manifest import WeightManifest


async def get_runtime(request: Request) -> Runtime:
    # async: a plain def dependency would cost every request a thread-pool hop (~0.5 ms measured here)
    return request.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
_RETRY_SOON = {"Retry-After": "1"}

router = APIRouter()


@router.post(
    "/act",
    summary="One action chunk",
    description="Batched with concurrent requests; the response names the VLWA (and residual) version that made it.",
    openapi_extra=ACT_OPENAPI,
    response_class=Response,
)
async def act(request: Request, runtime: RuntimeDep) -> Response:
    t0 = time.perf_counter()
    settings = runtime.settings
    encoding = request_encoding(request.headers.get("content-type"))
    body = await read_body(request, settings.max_body_bytes)
    served = runtime.slot.served
    if served is None:
        raise ActError(503, "no_model", "no model loaded yet (waiting for weights); retry", headers=_RETRY_SOON)
    wire = parse_act_request(body, encoding)
    if needs_decoding(wire):
        loop = asyncio.get_running_loop()
        views = await loop.run_in_executor(
            runtime.decode_pool, decode_views, wire, served.image_size, settings.max_image_pixels
        )
    else:
        views = decode_views(wire, served.image_size, settings.max_image_pixels)
    job = make_job(wire, views, served, runtime.slot.adapters)
    t_decoded = time.perf_counter()
    try:
        outcome, queue_s = await runtime.batcher.submit(job)
    except AdapterMismatchError as exc:
        raise ActError(409, "adapter_mismatch", f"residual_adapter: {exc}", field="residual_adapter") from None
    except NonFiniteOutputError as exc:
        raise ActError(422, "non_finite_output", f"state: {exc}", field="state") from None
    except Exception as exc:
        raise ActError(500, "model_error", f"the policy failed on this request: {type(exc).__name__}: {exc}") from None
    total_ms = (time.perf_counter() - t0) * 1000
    response = ActResponse(
        native=outcome.native.tolist(),
        native_world=None if outcome.native_world is None else outcome.native_world.tolist(),
        canonical=outcome.canonical.tolist(),
        base_canonical=None if outcome.base_canonical is None else outcome.base_canonical.tolist(),
        embedding=outcome.embedding.tolist() if wire.return_embedding else None,
        model_version=outcome.version,
        residual_version=outcome.residual_version,
        timing=Timing(
            decode_ms=(t_decoded - t0) * 1000, queue_ms=queue_s * 1000, model_ms=outcome.model_ms, total_ms=total_ms
        ),
    )
    runtime.requests += 1
    runtime.metrics.requests.labels(wire.mode).inc()
    runtime.metrics.latency.observe(total_ms / 1000)
    headers = {
        "x-tandem-batch": str(outcome.batch_id),
        "x-tandem-batch-size": str(outcome.batch_size),
        "x-tandem-model-version": str(outcome.version),
    }
    return encode_response(response, response_encoding(request.headers.get("accept"), encoding), headers)


@router.get("/healthz", summary="Alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


class Readiness(BaseModel):
    ready: bool
    model_version: int | None


@router.get("/readyz", summary="A model is loaded", responses={503: {"model": Readiness}})
async def readyz(runtime: RuntimeDep) -> JSONResponse:
    served = runtime.slot.served
    body = Readiness(ready=served is not None, model_version=None if served is None else served.version)
    return JSONResponse(body.model_dump(), status_code=200 if served is not None else 503)


class AdapterInfo(BaseModel):
    version: int
    trained_against: int | None
    loaded_at: datetime


class VersionInfo(BaseModel):
    node_id: str
    model_version: int | None = Field(description="the VLWA version served now (None: none loaded yet)")
    source: str | None = Field(description="random_init (untrained), checkpoint, or announced")
    note: str
    policy_label: str | None = Field(description="the version name stored in the policy's own checkpoint")
    loaded_at: datetime | None
    manifest: WeightManifest | None
    residual_adapters: dict[str, AdapterInfo]
    weight_failures: list[str] = Field(description="the last announcements that could not be served, and why")


_NOTES = {
    None: "no model loaded yet: POST /act answers 503",
    "random_init": "an untrained, randomly initialised VLWA serves as version 0 until a version is announced",
    "checkpoint": "serving the start-up checkpoint until a version is announced",
    "announced": "serving an announced, verified version",
}


@router.get("/version", summary="What is served", response_model=VersionInfo)
async def version(runtime: RuntimeDep) -> VersionInfo:
    served = runtime.slot.served
    return VersionInfo(
        node_id=runtime.settings.node_id,
        model_version=None if served is None else served.version,
        source=None if served is None else served.source,
        note=_NOTES[None if served is None else served.source],
        policy_label=None if served is None else served.policy.info.version,
        loaded_at=None if served is None else datetime.fromtimestamp(served.loaded_at, UTC),
        manifest=None if served is None else served.manifest,
        residual_adapters={
            name: AdapterInfo(
                version=a.version, trained_against=a.trained_against, loaded_at=datetime.fromtimestamp(a.loaded_at, UTC)
            )
            for name, a in runtime.slot.adapters.items()
        },
        weight_failures=runtime.intake.failures,
    )


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(runtime: RuntimeDep) -> Response:
    return Response(runtime.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)
