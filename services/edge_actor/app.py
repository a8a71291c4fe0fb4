"""The edge actor's FastAPI app: the runtime starts in the lifespan and lives on ``app.state``."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services.edge_actor.operator_api import BearerAuth, operator_router, router
from services.edge_actor.runtime import EdgeRuntime
from services.edge_actor.settings import EdgeSettings


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    runtime: EdgeRuntime = app.state.runtime
    await asyncio.to_thread(runtime.start)
    try:
        yield
    finally:
        await asyncio.to_thread(runtime.close)


def create_app(settings: EdgeSettings) -> FastAPI:
    runtime = EdgeRuntime(settings)  # refuses to build without the operator token and manifest key
    app = FastAPI(
        title="Tandem edge actor",
        summary="Inner-loop residual RL, human-in-the-loop operator API, forwarding to the central learner",
        version="1",
        lifespan=lifespan,
    )
    app.state.runtime = runtime
    app.include_router(router)
    app.include_router(operator_router)
    token = settings.secrets.operator_token
    assert token is not None  # checked by EdgeRuntime
    app.add_middleware(
        BearerAuth,
        token=token.get_secret_value().encode(),
        on_denied=lambda path: runtime.metrics.operator.labels(path, "unauthorized").inc(),
    )
    return app
