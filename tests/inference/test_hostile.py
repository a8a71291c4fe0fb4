"""Hostile input: any bytes, any msgpack/JSON structure, and valid requests with absurd values never reach a 5xx."""

from __future__ import annotations

from typing import Any

import httpx
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.inference.errors import ActError
from services.inference.inputs import decode_views, make_job
from services.inference.serving import Served
from services.inference.wire import parse_act_request
from shared.core.geometry import axis_angle_to_matrix, make_pose
from shared.vlwa import VLWAPolicy
from shared.wire import codec
from shared.wire.inference_client import MSGPACK, build_request
from tests.inference.conftest import LiveServer, random_views

VALID = build_request(
    embodiment="arm7",
    instruction="pick",
    state=np.zeros(14),
    views=random_views(np.random.default_rng(0), "arm7"),
).model_dump(mode="python", exclude_none=True)

leaves = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=64)
)
values = st.recursive(
    leaves, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)  # fmt: skip


@pytest.fixture(scope="module")
def served() -> Served:
    return Served(VLWAPolicy.random_init(seed=0), 0, "random_init", 0.0)


def _prepare(body: bytes, encoding: str, served: Served) -> None:
    """The whole input path of POST /act up to the batcher; only ActError may come out."""
    wire = parse_act_request(body, encoding)  # type: ignore[arg-type]
    make_job(wire, decode_views(wire, served.image_size, 1 << 20), served, {})


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048), st.sampled_from(["json", "msgpack"]))
def test_any_bytes_are_refused_cleanly(body: bytes, encoding: str) -> None:
    with pytest.raises(ActError) as err:
        parse_act_request(body, encoding)  # type: ignore[arg-type]
    assert err.value.status in (400, 422) and err.value.message


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_a_valid_body_with_any_field_replaced_is_accepted_or_refused_cleanly(
    served: Served, data: st.DataObject
) -> None:
    body = dict(VALID)
    path = data.draw(st.sampled_from([*body, "images.head", "images.head.shape", "images.head.data", "extra"]))
    value = data.draw(values)
    if path.startswith("images."):
        images = {k: dict(v) for k, v in body["images"].items()}
        parts = path.split(".")
        if len(parts) == 2:
            images["head"] = value
        else:
            images["head"][parts[2]] = value
        body["images"] = images
    else:
        body[path] = value
    encoding = data.draw(st.sampled_from(["json", "msgpack"]))
    try:
        raw = codec.packb(body) if encoding == "msgpack" else httpx_json(body)
    except (TypeError, ValueError, OverflowError):
        return  # not representable in this encoding: no client can send it
    try:
        _prepare(raw, encoding, served)
    except ActError as exc:
        assert 400 <= exc.status < 500 and exc.message


def httpx_json(body: dict[str, Any]) -> bytes:
    import json

    def default(o: object) -> object:
        if isinstance(o, bytes):
            import base64

            return base64.b64encode(o).decode()
        raise TypeError(type(o).__name__)

    return json.dumps(body, default=default, allow_nan=False).encode()


def test_deeply_nested_msgpack_is_a_clean_400() -> None:
    deep = b"\x91" * 100_000 + b"\xc0"  # 100k nested one-element arrays
    with pytest.raises(ActError) as err:
        parse_act_request(deep, "msgpack")
    assert err.value.status in (400, 422)
    with pytest.raises(ActError) as err:
        parse_act_request(b"[" * 100_000, "json")
    assert err.value.status == 400


finite = st.floats(allow_nan=False, allow_infinity=False)


absurd = st.fixed_dictionaries(
    {
        "instruction": st.text(st.characters(exclude_categories=("Cs",)), min_size=1, max_size=512),
        "state": st.lists(finite, min_size=14, max_size=14),
        "rotvec": st.lists(st.floats(-10, 10), min_size=3, max_size=3),
        "seed": st.none() | st.integers(0, 2**31 - 1),
        "mode": st.sampled_from(["eval", "explore"]),
        "msgpack": st.booleans(),
    }
)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy overflows on absurd states are the point here
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(absurd)
def test_valid_requests_with_absurd_values_get_a_chunk_or_a_4xx(server: LiveServer, case: dict[str, Any]) -> None:
    req = build_request(
        embodiment="arm7", instruction=case["instruction"], state=case["state"],
        views=random_views(np.random.default_rng(1), "arm7"),
        camera_world=make_pose(axis_angle_to_matrix(case["rotvec"]), [1e3, -1e3, 0.0]), seed=case["seed"],
        mode=case["mode"], episode_id="ep:1.2-3_x", step=2**40,
    )  # fmt: skip
    if case["msgpack"]:
        content, ctype = codec.packb(req.model_dump(mode="python")), MSGPACK
    else:
        content, ctype = req.model_dump_json().encode(), "application/json"
    r = server.http.post("/act", content=content, headers={"content-type": ctype})
    assert r.status_code in (200, 422), r.content[:300]
    if r.status_code == 422:
        assert r.json()["field"] == "state" and r.json()["kind"] == "non_finite_output"
        return
    data = codec.unpackb(r.content) if case["msgpack"] else r.json()
    assert np.isfinite(np.array(data["native"])).all() and np.isfinite(np.array(data["native_world"])).all()


def test_msgpack_with_invalid_utf8_and_ext_types_is_refused(server: LiveServer) -> None:
    bad_utf8 = msgpack.packb({"embodiment": b"arm7"})[:-5] + b"\xa4\xed\xa0\x80\x80"
    wrong_shape = codec.packb({**VALID, "state": np.zeros((2, 7))})  # an ndarray ext of the wrong shape
    for content in (bad_utf8, wrong_shape):
        r = httpx.post(f"{server.url}/act", content=content, headers={"content-type": MSGPACK})
        assert r.status_code in (400, 422), r.content[:300]
    assert server.metric("tandem_inference_errors_total", 'kind="internal"') == 0
