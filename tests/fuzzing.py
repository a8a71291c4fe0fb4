"""schemathesis calls shared by the services' fuzz tests.

The built-in status-code check fails on one answer no route can document: uvicorn's own 400 to a
request its HTTP parser rejects (negative generation makes headers such as `content-length:
klidZ.n.b`), sent before the application sees the request. Seen once in `make test` on the central
learner's admin API. Every other answer is still checked against the OpenAPI document.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import schemathesis
from schemathesis.checks import CheckContext, status_code_conformance
from schemathesis.core.transport import Response

UNPARSED = b"Invalid HTTP request received."
"""The body of uvicorn's answer to a request it cannot parse (seen with its httptools parser, the one installed)."""


def status_code_conformance_of_parsed_requests(
    ctx: CheckContext, response: Response, case: schemathesis.Case
) -> bool | None:
    """`status_code_conformance`, except for the server's 400 to a request it could not parse."""
    if response.status_code == 400 and response.content == UNPARSED:
        return None
    return status_code_conformance(ctx, response, case)


def call_and_validate(
    case: schemathesis.Case,
    *,
    headers: dict[str, Any] | None = None,
    excluded: Sequence[Any] = (),
    additional: Sequence[Any] = (),
) -> Response:
    """`case.call_and_validate` with `status_code_conformance_of_parsed_requests` in place of the built-in."""
    return case.call_and_validate(
        headers=headers,
        excluded_checks=[*excluded, status_code_conformance],
        additional_checks=[status_code_conformance_of_parsed_requests, *additional],
    )
