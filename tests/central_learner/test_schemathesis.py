"""schemathesis against the central learner's OpenAPI document on a real process: no input gets a 5xx.

Every operation is fuzzed with schema-valid and schema-invalid data, with the admin token and without
it (where every admin route must answer 401). Two checks are left out: `positive_data_acceptance`
(schema-valid version numbers of versions that do not exist are rightly answered 404 / 409) and
`negative_data_rejection` (an upload's body is any bytes, so a "wrong-typed" body is still a blob; and
the token header is set by this test, not generated).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import negative_data_rejection, positive_data_acceptance
from schemathesis.generation import GenerationMode

from tests.central_learner.conftest import ADMIN_TOKEN, CentralProcess
from tests.fuzzing import call_and_validate

EXCLUDED = [positive_data_acceptance, negative_data_rejection]


def test_no_input_gets_a_server_error(
    central: Callable[..., CentralProcess], base_policy: Path, policy_blob: Callable[[int], bytes]
) -> None:
    svc = central(
        TANDEM_CENTRAL_INITIAL_CHECKPOINT=str(base_policy), TANDEM_CENTRAL_OUTER_LOOP='{"enabled": false}'
    ).start()
    svc.upload(policy_blob(3))  # a candidate for the routes that take a version
    schema = schemathesis.openapi.from_url(f"{svc.url}/openapi.json")
    operations = [op.ok() for op in schema.get_all_operations()]
    paths = {(op.method.upper(), op.path) for op in operations}
    assert ("POST", "/admin/weights/candidates") in paths and ("GET", "/api/state") in paths
    assert ("POST", "/admin/outer-loop/round") in paths and ("GET", "/readyz") in paths
    strategies = [op.as_strategy(generation_mode=mode) for op in operations for mode in GenerationMode]
    seen: list[tuple[str, str, bool, int]] = []

    @given(case=st.one_of(strategies), authorised=st.booleans())
    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def fuzz(case: schemathesis.Case, authorised: bool) -> None:
        headers: dict[str, Any] = {"Authorization": f"Bearer {ADMIN_TOKEN}"} if authorised else {}
        response = call_and_validate(case, headers=headers, excluded=EXCLUDED)
        seen.append((case.method, case.path, authorised, response.status_code))
        if case.path.startswith("/admin") and not authorised:
            assert response.status_code == 401

    before = svc.state()["current"]
    fuzz()
    assert seen and max(s for *_, s in seen) < 500, [x for x in seen if x[3] >= 500]
    assert any(a and p.startswith("/admin") and s < 400 for _, p, a, s in seen)  # the fuzzer got past the auth
    assert svc.anonymous.get("/readyz").status_code == 200
    assert "Traceback" not in svc.process.log_path.read_text(), svc.process.log_tail()
    assert before is not None  # (publishes and rollbacks by the fuzzer are allowed: it holds the token)
