"""JSON and msgpack carry the same request and the same answer; the response follows Accept."""

from __future__ import annotations

import numpy as np

from shared.wire import codec
from shared.wire.inference_client import MSGPACK, InferenceClient, build_request
from shared.wire.schemas.act import ActResponse
from tests.inference.conftest import LiveServer, random_state, random_views


def test_json_and_msgpack_give_the_same_chunk(server: LiveServer) -> None:
    rng = np.random.default_rng(3)
    state, views = random_state(rng, "biarm"), random_views(rng, "biarm")
    cam = np.eye(4)
    cam[:3, 3] = [0.1, -0.2, 1.0]
    fields = {"embodiment": "biarm", "instruction": "fold", "state": state, "views": views, "seed": 5}
    answers = {}
    for encoding in ("json", "msgpack"):
        for image_format in ("raw", "png"):
            with InferenceClient(server.url, encoding=encoding, image_format=image_format) as client:
                answers[encoding, image_format] = client.act(**fields, camera_world=cam, return_embedding=True)
    first = answers["json", "raw"]
    assert first.native_world is not None and first.native_world != first.native
    for key, a in answers.items():
        assert (a.native, a.canonical, a.native_world, a.embedding) == (
            first.native,
            first.canonical,
            first.native_world,
            first.embedding,
        ), key
        assert a.model_version == 0


def test_the_response_encoding_follows_accept(server: LiveServer) -> None:
    rng = np.random.default_rng(4)
    req = build_request(
        embodiment="human", instruction="wave", state=random_state(rng, "human"), views=random_views(rng, "human")
    )
    as_json = req.model_dump_json(exclude_none=True)
    as_msgpack = codec.packb(req.model_dump(mode="python", exclude_none=True))
    cases = [
        (as_json, "application/json", None, "application/json"),
        (as_json, "application/json", MSGPACK, MSGPACK),
        (as_msgpack, MSGPACK, None, MSGPACK),
        (as_msgpack, MSGPACK, "application/json", "application/json"),
        (as_msgpack, MSGPACK, "application/json;q=0.5, application/msgpack", MSGPACK),
        (as_json, "application/json", "*/*", "application/json"),
    ]
    for body, ctype, accept, expected in cases:
        headers = {"content-type": ctype} | ({"accept": accept} if accept else {})
        r = server.http.post("/act", content=body, headers=headers)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"].startswith(expected), (ctype, accept, r.headers["content-type"])
        data = codec.unpackb(r.content) if expected == MSGPACK else r.json()
        resp = ActResponse.model_validate(data)
        assert np.shape(resp.native) == (16, 42)
