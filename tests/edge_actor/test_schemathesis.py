"""schemathesis against the edge's own OpenAPI document, on a real edge app: no input gets a 5xx.

Every route is fuzzed with schema-valid and schema-invalid data, with the operator token (so bodies reach
the handlers) and, for the routes that change something, also without it (401). Two checks are left out:
`positive_data_acceptance` (the document cannot say which environments and episodes exist or how wide an
embodiment's actions are, so schema-valid commands are rightly refused with 404, 409 or 422) and
`negative_data_rejection` (unknown query parameters are ignored, as FastAPI does, and this test adds the
token back to the negative cases that dropped it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import schemathesis
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import negative_data_rejection, positive_data_acceptance
from schemathesis.generation import GenerationMode

from shared.wire import keys
from shared.wire.schemas.transition import Transition
from shared.wire.transport import publish
from tests.fuzzing import call_and_validate

if TYPE_CHECKING:
    from conftest import EdgeServer


def test_no_input_gets_a_server_error(
    make_edge: Callable[..., EdgeServer], zenoh_client: Callable[[], zenoh.Session],
    transition: Callable[..., Transition], until: Callable[..., Any],
) -> None:  # fmt: skip
    edge = make_edge()
    publish(zenoh_client(), keys.transitions("edge-0", "env-0"), transition())
    until(lambda: edge.http.get("/envs").json(), what="env-0 known")
    schema = schemathesis.openapi.from_url(f"{edge.url}/openapi.json")
    strategies = []
    for op in schema.get_all_operations():
        operation = op.ok()
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            strategies.append(operation.as_strategy(generation_mode=mode))
    statuses: list[int] = []

    @given(case=st.one_of(strategies), authorised=st.booleans())
    @settings(max_examples=250, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def fuzz(case: schemathesis.Case, authorised: bool) -> None:
        headers = edge.auth if authorised else {}
        response = call_and_validate(
            case, headers=headers, excluded=[positive_data_acceptance, negative_data_rejection]
        )
        statuses.append(response.status_code)

    fuzz()
    assert statuses and max(statuses) < 500
    assert {200, 401} <= set(statuses)
