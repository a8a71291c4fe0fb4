"""schemathesis against the service's own OpenAPI document, on a real server: no input gets a 5xx.

Both body encodings of POST /act are fuzzed, with schema-valid (positive) and schema-invalid (negative)
data, and the responses are checked against the document too. The request is a union by embodiment, so
the document states each embodiment's state length, required views and prefix width, and schema-valid
bodies must be accepted: `positive_data_acceptance` runs, excusing only the refusals no JSON schema can
state (`REFUSALS_THE_DOCUMENT_CANNOT_STATE`).
"""

from __future__ import annotations

from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st
from schemathesis.checks import CheckContext, positive_data_acceptance
from schemathesis.core.transport import Response
from schemathesis.generation import GenerationMode

from shared.wire import codec
from shared.wire.inference_client import MSGPACK
from tests.fuzzing import call_and_validate
from tests.inference.conftest import LiveServer


@schemathesis.serializer(MSGPACK)
def _to_msgpack(ctx: schemathesis.SerializationContext, value: Any) -> bytes:
    try:
        return codec.packb(value)
    except (TypeError, OverflowError):  # e.g. an integer beyond 64 bits: no msgpack client can send it
        reject()


@schemathesis.deserializer(MSGPACK)
def _from_msgpack(ctx: schemathesis.DeserializationContext, response: Any) -> Any:
    return codec.unpackb(response.content)


REFUSALS_THE_DOCUMENT_CANNOT_STATE = {
    (422, "bad_image"): "images.",  # the bytes must decode to an image of the served size
    (422, "invalid_request"): ("images.", "camera_world", "rtc.actions"),  # base64 / raw size; rigidity; > horizon
    (422, "unknown_adapter"): "residual_adapter",  # which adapters exist is state, not schema
    (409, "adapter_mismatch"): "residual_adapter",
    (409, "prefix_version"): "rtc.model_version",  # which version is served is state
    (422, "non_finite_output"): "state",  # finite but extreme states overflow the model
}


def _cannot_be_stated(response: Response) -> bool:
    try:
        err = response.json()
    except ValueError:
        return False
    prefixes = REFUSALS_THE_DOCUMENT_CANNOT_STATE.get((response.status_code, err.get("kind")))
    field = err.get("field") or ""
    if prefixes is not None and field.startswith(prefixes):
        return True
    # a delay beyond the prefix's length compares two fields, which JSON schema cannot do
    return response.status_code == 422 and field == "rtc" and "delay" in err.get("detail", "")


def positive_data_acceptance_where_statable(ctx: CheckContext, response: Response, case: schemathesis.Case) -> None:
    if not _cannot_be_stated(response):
        positive_data_acceptance(ctx, response, case)


def test_no_input_gets_a_server_error(server: LiveServer) -> None:
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    act = schema["/act"]["POST"]
    strategies = [
        act.as_strategy(generation_mode=mode, media_type=media)
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        for media in ("application/json", MSGPACK)
    ]
    strategies += [schema[path]["GET"].as_strategy() for path in ("/healthz", "/readyz", "/version", "/metrics")]
    statuses: list[int] = []

    @given(case=st.one_of(strategies))
    @settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def fuzz(case: schemathesis.Case) -> None:
        response = call_and_validate(
            case, excluded=[positive_data_acceptance], additional=[positive_data_acceptance_where_statable]
        )
        statuses.append(response.status_code)

    fuzz()
    assert statuses and max(statuses) < 500
    assert 200 in statuses  # positive bodies of the document are served, not only refused
    assert server.metric("tandem_inference_errors_total", 'kind="internal"') == 0
