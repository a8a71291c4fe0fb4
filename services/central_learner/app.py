"""The central learner's FastAPI app: admin routes, the dashboard, health and metrics.

- ``/admin/weights/...`` (`admin_api.router`) and ``POST /admin/outer-loop/round``: bearer token
  (``TANDEM_ADMIN_TOKEN``), 401 without it, before any body is read;
- ``/`` (the dashboard page), ``/static/...``, ``GET /api/state``, ``GET /api/events`` (server-sent events):
  read-only;
- ``/healthz`` (the process answers), ``/readyz`` (Redis answers and the intake is not stuck),
  ``/metrics`` (Prometheus).

The runtime starts in the lifespan and lives on ``app.state.runtime``.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel

from services.central_learner import dashboard
from services.central_learner.admin_api import AUTH_RESPONSES, require_admin
from services.central_learner.admin_api import router as weights_router
from services.central_learner.outer_loop import Evaluate, Finetune, LoopStatus
from services.central_learner.runtime import CentralRuntime
from services.central_learner.settings import CentralSettings


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    runtime: CentralRuntime = app.state.runtime
    await asyncio.to_thread(runtime.start)
    app.state.weight_publisher = runtime.publisher
    try:
        yield
    finally:
        await asyncio.to_thread(runtime.close)


outer_loop_router = APIRouter(
    prefix="/admin/outer-loop", tags=["outer loop"], dependencies=[Depends(require_admin)], responses=AUTH_RESPONSES
)


@outer_loop_router.post(
    "/round",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Run a round now",
    responses={409: {"description": "the outer loop is disabled"}},
)
def request_round(request: Request) -> LoopStatus:
    """Starts a fine-tuning round as soon as the current one (if any) ends; the answer is the status now."""
    loop = request.app.state.runtime.outer_loop
    if loop is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the central learner is starting")
    if not loop.config.enabled:
        raise HTTPException(status.HTTP_409_CONFLICT, "the outer loop is disabled (outer_loop.enabled)")
    loop.request_round()
    return loop.status()


class Readiness(BaseModel):
    ready: bool
    detail: str


health_router = APIRouter(tags=["health"])


@health_router.get("/healthz", summary="The process answers")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@health_router.get("/readyz", summary="Redis answers, the intake runs", responses={503: {"model": Readiness}})
async def readyz(request: Request) -> JSONResponse:
    ready, detail = await run_in_threadpool(request.app.state.runtime.ready)
    body = Readiness(ready=ready, detail=detail)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


@health_router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(request: Request) -> Response:
    return Response(request.app.state.runtime.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)


def create_app(
    settings: CentralSettings, *, finetune: Finetune | None = None, evaluate: Evaluate | None = None
) -> FastAPI:
    runtime = CentralRuntime(settings, finetune=finetune, evaluate=evaluate)  # refuses to build without the key
    app = FastAPI(
        title="Tandem central learner",
        summary="Outer loop (intake, aggregated dataset, fine-tune, evaluate, publish), weight registry, dashboard",
        version="1",
        lifespan=lifespan,
    )
    app.state.runtime = runtime
    app.state.admin_token = settings.secrets.admin_token
    app.state.max_upload_bytes = settings.max_upload_bytes
    app.include_router(weights_router)
    app.include_router(outer_loop_router)
    app.include_router(health_router)
    app.include_router(dashboard.router)
    app.mount("/static", dashboard.static_files(), name="static")
    return app
