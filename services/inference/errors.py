"""Client-facing errors of POST /act: a status, a kind (the metrics label) and a message naming the field."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fastapi import Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from pydantic_core import ErrorDetails


class ErrorBody(BaseModel):
    """What every error answer of the service holds (always JSON)."""

    detail: str
    kind: str
    field: str | None = None
    errors: list[dict[str, Any]] = []


class ActError(Exception):
    def __init__(
        self,
        status: int,
        kind: str,
        message: str,
        *,
        field: str | None = None,
        errors: Sequence[dict[str, Any]] = (),
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.kind = kind
        self.message = message
        self.field = field
        self.errors = list(errors)
        self.headers = headers

    def body(self) -> ErrorBody:
        return ErrorBody(detail=self.message, kind=self.kind, field=self.field, errors=self.errors)


def field_path(loc: Sequence[int | str | bytes]) -> str:
    """('images', 'head', 'data') -> 'images.head.data'."""
    return ".".join(str(part) for part in loc) or "body"


def validation_error(details: Sequence[ErrorDetails]) -> ActError:
    """pydantic's errors (located as in the body) -> 422 whose message names every offending field."""
    errors = [
        {"field": field_path(e["loc"]), "message": e["msg"].removeprefix("Value error, "), "type": e["type"]}
        for e in details
    ]
    summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors[:5])
    more = f" (and {len(errors) - 5} more)" if len(errors) > 5 else ""
    return ActError(422, "invalid_request", summary + more, field=errors[0]["field"] if errors else None, errors=errors)


def error_response(exc: ActError) -> JSONResponse:
    return JSONResponse(exc.body().model_dump(mode="json"), status_code=exc.status, headers=exc.headers)


async def handle_act_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ActError)
    metrics = getattr(request.app.state, "metrics", None)
    if metrics is not None:
        metrics.errors.labels(exc.kind).inc()
    return error_response(exc)
