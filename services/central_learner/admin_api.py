"""Authenticated admin routes for versioned weights: list, upload a candidate, publish, reject, roll back.

Every route needs ``Authorization: Bearer <TANDEM_ADMIN_TOKEN>``. Without it (or with a wrong one) the answer
is 401 before the body is read, and nothing changes; with no token configured the routes answer 503. The
central learner's app includes `router` and sets ``app.state.weight_publisher`` and ``app.state.admin_token``
(`create_app` does exactly that, for the weights service and tests).
"""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Path, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, SecretStr

from shared.weights.artifacts import BlobNotFoundError, CorruptBlobError
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import CurrentPointer, RegistryError, Rejection, UnknownVersionError
from shared.wire.schemas.manifest import DataSummary, WeightManifest

_bearer = HTTPBearer(auto_error=False, description="TANDEM_ADMIN_TOKEN")


async def require_admin(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    token: SecretStr | None = request.app.state.admin_token
    if token is None or not token.get_secret_value():
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "admin API disabled: TANDEM_ADMIN_TOKEN is not set")
    if credentials is None or not hmac.compare_digest(
        credentials.credentials.encode(), token.get_secret_value().encode()
    ):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "a valid admin bearer token is required", {"WWW-Authenticate": "Bearer"}
        )


async def get_publisher(request: Request) -> WeightPublisher:
    return request.app.state.weight_publisher


PublisherDep = Annotated[WeightPublisher, Depends(get_publisher)]


class Versions(BaseModel):
    current: CurrentPointer | None
    versions: list[WeightManifest]
    rejections: dict[int, Rejection]


AUTH_RESPONSES: dict[int | str, dict[str, str]] = {
    401: {"description": "no or a wrong bearer token (nothing changes)"},
    503: {"description": "admin API disabled: TANDEM_ADMIN_TOKEN is not set"},
}
_REFUSED: dict[int | str, dict[str, str]] = {
    404: {"description": "no such version"},
    409: {"description": "the registry refuses the change (status, order) or the blob is not servable"},
}

router = APIRouter(
    prefix="/admin/weights", tags=["weights"], dependencies=[Depends(require_admin)], responses=AUTH_RESPONSES
)


@contextmanager
def _http_errors() -> Iterator[None]:
    """Registry refusals as 404 / 409 with the registry's message."""
    try:
        yield
    except UnknownVersionError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from None
    except RegistryError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except (BlobNotFoundError, CorruptBlobError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"blob not servable: {exc}") from None


@router.get("")
def list_versions(publisher: PublisherDep) -> Versions:
    reg, name = publisher.registry, publisher.name
    return Versions(current=reg.current(name), versions=reg.versions(name), rejections=reg.rejections(name))


@router.post(
    "/candidates",
    status_code=status.HTTP_201_CREATED,
    responses={413: {"description": "blob over max_upload_bytes"}, 422: {"description": "an empty blob"}},
    openapi_extra={"requestBody": {"content": {"application/octet-stream": {"schema": {"type": "string"}}}}},
)
async def upload_candidate(
    request: Request, publisher: PublisherDep, notes: Annotated[str, Query(max_length=2000)] = ""
) -> WeightManifest:
    """The request body is the weight blob (e.g. a `shared.weights.artifacts.bundle`); it becomes a candidate."""
    limit: int = request.app.state.max_upload_bytes
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"blob over the {limit}-byte limit")
    body = bytearray()
    async for part in request.stream():
        body += part
        if len(body) > limit:
            raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"blob over the {limit}-byte limit")
    if not body:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "body: an empty weight blob")
    with _http_errors():
        return await run_in_threadpool(publisher.add_candidate, memoryview(body), data=DataSummary(notes=notes))


# Routes take path and query parameters only: FastAPI reads a declared body before it runs dependencies, so
# a body would be parsed (and a bad one answered with 422) before the token is checked.
Version = Annotated[int, Path(ge=1)]


@router.post("/{version}/publish", responses=_REFUSED)
def publish_version(version: Version, publisher: PublisherDep) -> CurrentPointer:
    with _http_errors():
        publisher.publish(version)
    return _current(publisher)


@router.post("/{version}/reject", responses=_REFUSED)
def reject_version(
    version: Version, publisher: PublisherDep, reason: Annotated[str, Query(min_length=1, max_length=2000)]
) -> WeightManifest:
    with _http_errors():
        return publisher.reject(version, reason)


@router.post("/{version}/rollback", responses=_REFUSED)
def rollback(version: Version, publisher: PublisherDep) -> CurrentPointer:
    """Make an older (superseded) version current again, announced with a new, higher sequence number."""
    with _http_errors():
        publisher.rollback(version)
    return _current(publisher)


def _current(publisher: WeightPublisher) -> CurrentPointer:
    pointer = publisher.registry.current(publisher.name)
    assert pointer is not None  # a publish or rollback just set it
    return pointer


def create_app(publisher: WeightPublisher, admin_token: SecretStr | None, *, max_upload_bytes: int) -> FastAPI:
    """A minimal app around `router` (the weights service and tests; the full central learner adds more)."""
    app = FastAPI(title="Tandem central learner: weights")
    app.state.weight_publisher = publisher
    app.state.admin_token = admin_token
    app.state.max_upload_bytes = max_upload_bytes
    app.include_router(router)

    @app.get("/healthz")
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    return app
