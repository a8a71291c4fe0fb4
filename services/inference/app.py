"""The inference service's FastAPI app: the runtime starts in the lifespan and lives on ``app.state``."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse

from services.inference.api import router
from services.inference.errors import ActError, ErrorBody, handle_act_error
from services.inference.runtime import Runtime
from services.inference.settings import InferenceSettings
from shared.wire.schemas.act import ACT_REQUEST, ActResponse

log = logging.getLogger(__name__)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    runtime = Runtime(app.state.settings)
    app.state.runtime = runtime
    app.state.metrics = runtime.metrics
    await runtime.start()
    try:
        yield
    finally:
        await runtime.close()


async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
    # Reaching this is a bug (bad input must get a 4xx): count it, log it, keep the message generic.
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    metrics = getattr(request.app.state, "metrics", None)
    if metrics is not None:
        metrics.errors.labels("internal").inc()
    return JSONResponse(ErrorBody(detail="internal error", kind="internal").model_dump(), status_code=500)


def create_app(settings: InferenceSettings) -> FastAPI:
    app = FastAPI(
        title="Tandem inference",
        summary="VLWA action chunks over HTTP, batched, with hot-swapped versioned weights",
        version="1",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.include_router(router)
    app.add_exception_handler(ActError, handle_act_error)
    app.add_exception_handler(Exception, _internal_error)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's document plus the POST /act models (the route reads its body itself, in two encodings)."""
    if app.openapi_schema is None:
        doc = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
        components = doc.setdefault("components", {}).setdefault("schemas", {})
        ref = "#/components/schemas/{model}"
        schemas = {
            "ActRequest": ACT_REQUEST.json_schema(ref_template=ref, mode="validation"),
            **{
                model.__name__: model.model_json_schema(ref_template=ref, mode="serialization")
                for model in (ActResponse, ErrorBody)
            },
        }
        for name, schema in schemas.items():
            components.update(schema.pop("$defs", {}))
            components[name] = schema
        app.openapi_schema = doc
    return app.openapi_schema
