"""The fuzz tests' status-code check: the server's answer to an unparsable request passes, an
undocumented status from the application still fails."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
import schemathesis
import uvicorn
from fastapi import FastAPI, HTTPException
from schemathesis.core.failures import FailureGroup

from shared.runtime.ports import free_port
from shared.runtime.waiting import wait_until
from tests.fuzzing import call_and_validate


@pytest.fixture
def server() -> Iterator[str]:
    app = FastAPI()

    @app.post("/echo", responses={200: {"description": "ok"}})
    def echo(fail: bool = False) -> dict[str, bool]:
        if fail:
            raise HTTPException(418, "undocumented")
        return {"ok": True}

    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=free_port(), log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    wait_until(lambda: srv.started, 15.0, "uvicorn started")
    yield f"http://127.0.0.1:{srv.config.port}"
    srv.should_exit = True
    thread.join(10)


def _case(url: str, **kwargs: object) -> schemathesis.Case:
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    return schema["/echo"]["POST"].Case(**kwargs)


def test_unparsable_request_passes_and_undocumented_status_fails(server: str) -> None:
    response = call_and_validate(_case(server), headers={"content-length": "klidZ.n.b"})
    assert response.status_code == 400  # answered by uvicorn's parser, not by the app
    assert call_and_validate(_case(server)).status_code == 200
    with pytest.raises(FailureGroup) as failed:
        call_and_validate(_case(server, query={"fail": "true"}))
    assert [type(e).__name__ for e in failed.value.exceptions] == ["UndefinedStatusCode"]
