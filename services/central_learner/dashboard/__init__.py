"""The weight-sync dashboard: a static page that renders `GET /api/state` and follows `GET /api/events`.

The page (``static/``) opens an EventSource on ``/api/events``: the server sends the whole state as
one event whenever it differs from the last one sent (checked every ``dashboard_interval_s``), and a
comment every 15 s so proxies keep the connection. Without EventSource (or after errors) the page polls
``/api/state``. Read-only: nothing here changes anything, so it needs no token (see docs/security.md).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles

from services.central_learner.dashboard.state import DashboardState, collect
from services.central_learner.intake import StoredEpisode
from services.central_learner.runtime import CentralRuntime

STATIC = Path(__file__).parent / "static"
KEEPALIVE_S = 15.0

router = APIRouter(tags=["dashboard"])


def static_files() -> StaticFiles:
    return StaticFiles(directory=STATIC)


@router.get("/", include_in_schema=False)
def page() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html")


async def _started(request: Request) -> CentralRuntime:
    runtime: CentralRuntime = request.app.state.runtime
    if not runtime.started:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the central learner is starting")
    return runtime


RuntimeDep = Annotated[CentralRuntime, Depends(_started)]


@router.get("/api/state", summary="Everything the dashboard shows", responses={503: {"description": "starting"}})
async def state(runtime: RuntimeDep) -> DashboardState:
    return await run_in_threadpool(collect, runtime)


@router.get("/api/episodes", summary="Stored episodes, oldest first", responses={503: {"description": "starting"}})
def episodes(
    runtime: RuntimeDep,
    edge_id: Annotated[str | None, Query(max_length=128, description="only this edge's episodes")] = None,
    limit: Annotated[int, Query(ge=1, le=100_000, description="the newest this many")] = 1000,
) -> list[StoredEpisode]:
    """Each episode the intake stored, once (the store is keyed by episode id): what reached the learner."""
    assert runtime.episodes is not None, "a started runtime has its episode store"
    records = [r for r in runtime.episodes.records() if edge_id is None or r.edge_id == edge_id]
    return records[-limit:]


@router.get("/api/events", include_in_schema=False)
async def events(request: Request, runtime: RuntimeDep) -> StreamingResponse:
    interval = runtime.settings.dashboard_interval_s

    async def stream() -> AsyncIterator[str]:
        last, last_sent = "", time.monotonic()
        yield "retry: 2000\n\n"
        while not await request.is_disconnected():
            body = (await run_in_threadpool(collect, runtime)).model_dump_json()
            if body != last:
                last, last_sent = body, time.monotonic()
                yield f"event: state\ndata: {body}\n\n"
            elif time.monotonic() - last_sent > KEEPALIVE_S:
                last_sent = time.monotonic()
                yield ": keepalive\n\n"
            await asyncio.sleep(interval)

    headers = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    return StreamingResponse(stream(), media_type="text/event-stream", headers=headers)
