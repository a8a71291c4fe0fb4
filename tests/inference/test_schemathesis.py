"""schemathesis against the service's own OpenAPI document, on a real server: no input gets a 5xx.

Both body encodings of POST /act are fuzzed, with schema-valid (positive) and schema-invalid (negative)
data, and the responses are checked against the document too. `positive_data_acceptance` is left out:
the document cannot say that `state` must have the embodiment's length or that images must decode,
so schema-valid bodies are rightly refused with 422.
"""

from __future__ import annotations

from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st
from schemathesis.checks import positive_data_acceptance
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
        response = call_and_validate(case, excluded=[positive_data_acceptance])
        statuses.append(response.status_code)

    fuzz()
    assert statuses and max(statuses) < 500
    assert server.metric("tandem_inference_errors_total", 'kind="internal"') == 0
