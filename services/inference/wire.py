"""POST /act bodies on the wire: bounded reads, JSON or msgpack in, the client's choice out.

The body size is checked twice before anything is parsed: the declared Content-Length, then the bytes
actually streamed (a client may lie or send chunked). Both encodings validate against the same
`ActRequest` union, so a field error reads the same whichever encoding carried it.
"""

from __future__ import annotations

from typing import Any, Literal

from fastapi import Request, Response
from pydantic import ValidationError

from services.inference.errors import ActError, validation_error
from shared.wire import codec
from shared.wire.inference_client import MSGPACK
from shared.wire.schemas.act import ACT_REQUEST, ActRequestBase, ActResponse, request_errors

Encoding = Literal["json", "msgpack"]
JSON = "application/json"
_MSGPACK_TYPES = {MSGPACK, "application/x-msgpack", "application/vnd.msgpack"}


async def read_body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise ActError(413, "too_large", f"body of {declared} bytes exceeds the {limit}-byte limit", field="body")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise ActError(413, "too_large", f"body exceeds the {limit}-byte limit", field="body")
        chunks.append(chunk)
    return b"".join(chunks)


def request_encoding(content_type: str | None) -> Encoding:
    """Content-Type -> encoding; none given means JSON (what curl and most clients send)."""
    media = (content_type or JSON).split(";", 1)[0].strip().lower()
    if media in _MSGPACK_TYPES:
        return "msgpack"
    if media == JSON or media.endswith("+json"):
        return "json"
    raise ActError(
        415, "unsupported_media_type", f"content-type {media!r} not supported; send {JSON} or {MSGPACK}",
        field="content-type",
    )  # fmt: skip


def response_encoding(accept: str | None, requested: Encoding) -> Encoding:
    """The encoding the client accepts first (by q), else the request's own."""
    best: tuple[float, Encoding] | None = None
    for part in (accept or "").split(","):
        media, *params = (p.strip().lower() for p in part.split(";"))
        q = 1.0
        for p in params:
            if p.startswith("q="):
                try:
                    q = float(p[2:])
                except ValueError:
                    q = 0.0
        enc: Encoding | None = "msgpack" if media in _MSGPACK_TYPES else "json" if media == JSON else None
        if enc is not None and q > 0 and (best is None or q > best[0]):
            best = (q, enc)
    return requested if best is None else best[1]


def parse_act_request(body: bytes, encoding: Encoding) -> ActRequestBase:
    """Bytes -> a validated `ActRequest`; malformed bodies -> 400, field errors -> 422 naming the fields."""
    if not body:
        raise ActError(400, "malformed_body", "empty body; expected an ActRequest object", field="body")
    try:
        if encoding == "json":
            return ACT_REQUEST.validate_json(body)
        obj: Any = codec.unpackb(body)
    except codec.DecodeError as exc:
        raise ActError(400, "malformed_body", f"body is not valid msgpack: {exc}", field="body") from None
    except ValidationError as exc:
        if any(e["type"] == "json_invalid" for e in exc.errors()):
            message = f"body is not valid JSON: {exc.errors()[0]['msg']}"
            raise ActError(400, "malformed_body", message, field="body") from None
        raise validation_error(request_errors(exc)) from None
    if not isinstance(obj, dict):
        raise ActError(422, "invalid_request", f"body must be an object, got {type(obj).__name__}", field="body")
    try:
        return ACT_REQUEST.validate_python(obj)
    except ValidationError as exc:
        raise validation_error(request_errors(exc)) from None


def encode_response(response: ActResponse, encoding: Encoding, headers: dict[str, str]) -> Response:
    if encoding == "msgpack":
        return Response(codec.packb(response.model_dump(mode="python")), media_type=MSGPACK, headers=headers)
    return Response(response.model_dump_json(), media_type=JSON, headers=headers)


def _schema_ref(name: str) -> dict[str, str]:
    return {"$ref": f"#/components/schemas/{name}"}


ACT_OPENAPI: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": f"An ActRequest as JSON (image bytes base64) or as msgpack ({MSGPACK}, image bytes raw). "
        "Same schema either way.",
        "content": {JSON: {"schema": _schema_ref("ActRequest")}, MSGPACK: {"schema": _schema_ref("ActRequest")}},
    },
    "responses": {
        "200": {
            "description": "The chunk, in the request's encoding unless Accept asks for the other one.",
            "content": {JSON: {"schema": _schema_ref("ActResponse")}, MSGPACK: {"schema": _schema_ref("ActResponse")}},
        },
        **{
            str(code): {"description": why, "content": {JSON: {"schema": _schema_ref("ErrorBody")}}}
            for code, why in (
                (400, "malformed body (not JSON / msgpack)"),
                (413, "body too large"),
                (415, "unsupported content type"),
                (409, "the named residual adapter does not fit the served VLWA"),
                (422, "a field is invalid (the message names it)"),
                (503, "no model loaded yet; retry"),
            )
        },
    },
}
