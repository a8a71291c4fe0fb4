"""HTTP routes of the edge actor: the operator API, status, health and metrics (thin: work is in `Operator`).

Reads (``GET /envs``, ``/episodes``, ``/status``, ``/gating``) are open; everything that changes
something, and the audit log, needs ``Authorization: Bearer <TANDEM_OPERATOR_TOKEN>``. The check is an
ASGI middleware (`BearerAuth`) that runs before any body is read, so a request without the token gets
401 whatever its body, and nothing changes. The token is compared in constant time and never logged.
"""

from __future__ import annotations

import hmac
import json
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import JSONResponse
from fastapi.security import HTTPBearer
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel
from starlette.types import ASGIApp, Receive, Scope, Send

from services.edge_actor.audit import audit_key, events_key
from services.edge_actor.envs import EnvInfo, EpisodeRecord
from services.edge_actor.operator import Command, CommandRefusedError, CommandResult
from services.edge_actor.runtime import EdgeRuntime
from shared.wire.schemas.operator import Correction, EmergencyStop, Label, Pause, Release, Resume, Takeover

PROTECTED_READS = ("/audit",)
_OPEN_METHODS = {"GET", "HEAD", "OPTIONS"}


class BearerAuth:
    """401 for a non-read request (or a protected read) without the right bearer token."""

    def __init__(self, app: ASGIApp, token: bytes, on_denied: Any = None) -> None:
        self.app = app
        self._token = token
        self._on_denied = on_denied

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self._protected(scope) and not self._authorized(scope):
            if self._on_denied is not None:
                self._on_denied(scope["path"])
            body = json.dumps({"detail": "missing or invalid bearer token"}).encode()
            await send(
                {
                    "type": "http.response.start",
                    "status": 401,
                    "headers": [
                        (b"content-type", b"application/json"),
                        (b"content-length", str(len(body)).encode()),
                        (b"www-authenticate", b"Bearer"),
                    ],
                }
            )
            await send({"type": "http.response.body", "body": body})
            return
        await self.app(scope, receive, send)

    @staticmethod
    def _protected(scope: Scope) -> bool:
        return scope["method"] not in _OPEN_METHODS or scope["path"] in PROTECTED_READS

    def _authorized(self, scope: Scope) -> bool:
        for name, value in scope["headers"]:
            if name == b"authorization":
                scheme, _, credentials = value.partition(b" ")
                return scheme.lower() == b"bearer" and hmac.compare_digest(credentials.strip(), self._token)
        return False


async def get_runtime(request: Request) -> EdgeRuntime:
    return request.app.state.runtime


RuntimeDep = Annotated[EdgeRuntime, Depends(get_runtime)]
# Documents the scheme in OpenAPI; `BearerAuth` enforces it.
_bearer = HTTPBearer(auto_error=False, description="TANDEM_OPERATOR_TOKEN")

router = APIRouter()
operator_router = APIRouter(prefix="/operator", tags=["operator"], dependencies=[Depends(_bearer)])

_REFUSALS: dict[int | str, dict[str, Any]] = {
    400: {"description": "the body is not readable JSON"},
    401: {"description": "no or wrong bearer token"},
    404: {"description": "unknown environment or episode"},
    409: {"description": "conflicts with the environment's state (takeover)"},
    422: {"description": "invalid command"},
    503: {"description": "the audit log is unavailable; nothing was applied"},
}


def _execute(runtime: EdgeRuntime, cmd: Command, request: Request) -> CommandResult | JSONResponse:
    assert runtime.operator is not None
    client = None if request.client is None else request.client.host
    try:
        return runtime.operator.execute(cmd, client)
    except CommandRefusedError as exc:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status)


@operator_router.post("/takeover", response_model=CommandResult, responses=_REFUSALS, summary="Take over an env")
def takeover(cmd: Takeover, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/correction", response_model=CommandResult, responses=_REFUSALS, summary="Corrective actions")
def correction(cmd: Correction, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/release", response_model=CommandResult, responses=_REFUSALS, summary="Hand control back")
def release(cmd: Release, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/label", response_model=CommandResult, responses=_REFUSALS, summary="Label an episode")
def label(cmd: Label, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/pause", response_model=CommandResult, responses=_REFUSALS, summary="Pause (all if no env)")
def pause(cmd: Pause, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/resume", response_model=CommandResult, responses=_REFUSALS, summary="Resume")
def resume(cmd: Resume, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@operator_router.post("/estop", response_model=CommandResult, responses=_REFUSALS, summary="Emergency stop")
def estop(cmd: EmergencyStop, runtime: RuntimeDep, request: Request) -> CommandResult | JSONResponse:
    return _execute(runtime, cmd, request)


@router.get("/envs", response_model=list[EnvInfo], summary="Environments seen by this edge")
def envs(runtime: RuntimeDep) -> list[EnvInfo]:
    return runtime.envs.envs()


@router.get("/episodes", response_model=list[EpisodeRecord], summary="Recent episode summaries, newest last")
def episodes(runtime: RuntimeDep, limit: Annotated[int, Query(ge=1, le=500)] = 100) -> list[EpisodeRecord]:
    return runtime.envs.episodes(limit)


class Gating(BaseModel):
    adapter: str
    phases: list[str]
    everywhere: bool


@router.get("/gating", response_model=Gating, summary="Phases in which the residual acts")
def gating(runtime: RuntimeDep) -> Gating:
    gate = runtime.gate
    return Gating(adapter=runtime.settings.node_id, phases=sorted(gate.phases), everywhere=gate.everywhere)


@router.get("/status", summary="Learner, buffers, versions, forwarding")
def status(runtime: RuntimeDep) -> dict[str, Any]:
    loop, fwd = runtime.loop, runtime.forwarder
    if loop is None or fwd is None:
        return {"ready": False}
    return {
        "ready": runtime.ready,
        "node_id": runtime.settings.node_id,
        **loop.status(),
        "forward_pending": fwd.pending,
        "forwarded": fwd.sent,
        "forward_failed": fwd.failed,
        "dropped_messages": 0 if runtime.intake is None else runtime.intake.dropped,
    }


@router.get(
    "/audit",
    summary="The audit log (operator commands) and learner events; needs the token",
    dependencies=[Depends(_bearer)],
    responses={401: _REFUSALS[401]},
)
def audit(runtime: RuntimeDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> dict[str, list[dict[str, str]]]:
    log = runtime.audit
    assert log is not None
    edge = runtime.settings.node_id
    return {"operator": log.recent(audit_key(edge), limit), "events": log.recent(events_key(edge), limit)}


@router.get("/healthz", summary="Alive")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get(
    "/readyz", summary="Restored, adapter published, intake running", responses={503: {"description": "not yet"}}
)
def readyz(runtime: RuntimeDep) -> JSONResponse:
    return JSONResponse({"ready": runtime.ready}, status_code=200 if runtime.ready else 503)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(runtime: RuntimeDep) -> Response:
    return Response(runtime.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)
