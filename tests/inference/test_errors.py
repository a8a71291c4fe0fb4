"""Every refusal of POST /act against a real server: a 4xx (or 503) whose message names the field."""

from __future__ import annotations

import base64
import io
import zlib
from collections.abc import Callable, Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
from PIL import Image

from shared.wire.inference_client import MSGPACK, build_request
from tests.inference.conftest import LiveServer, random_state, random_views


def body(embodiment: str = "arm7", seed: int = 0, **fields: Any) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    req = build_request(
        embodiment=embodiment,
        instruction="pick up the red cube",
        state=random_state(rng, embodiment),
        views=random_views(rng, embodiment),
    )
    return {**req.model_dump(mode="json", exclude_none=True), **fields}


def png(image: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def bomb_png(width: int, height: int) -> str:
    """A valid PNG header claiming width x height, with almost no data behind it."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    idat = chunk(b"IDAT", zlib.compress(b"\x00" * 64))
    raw = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + idat + chunk(b"IEND", b"")
    return base64.b64encode(raw).decode()


def refused(server: LiveServer, payload: dict[str, Any], status: int, field: str, *words: str) -> dict[str, Any]:
    r = server.http.post("/act", json=payload)
    assert r.status_code == status, r.text
    err = r.json()
    assert err["field"] == field, err
    for w in words:
        assert w in err["detail"], err
    return err


@pytest.fixture
def live(server: LiveServer) -> Iterator[LiveServer]:
    assert server.http.post("/act", json=body()).status_code == 200  # the baseline request is fine
    yield server


def test_unknown_embodiment(live: LiveServer) -> None:
    refused(live, body(embodiment="arm7") | {"embodiment": "octopus"}, 422, "embodiment", "unknown embodiment", "arm7")


def test_state_of_the_wrong_length(live: LiveServer) -> None:
    refused(live, body() | {"state": [0.0] * 13}, 422, "state", "13 values", "arm7 needs 14")


def test_missing_and_unknown_views(live: LiveServer) -> None:
    b = body()
    del b["images"]["right"]
    refused(live, b, 422, "images", "missing views ['right']")
    refused(live, body() | {"images": {**body()["images"], "tail": body()["images"]["head"]}}, 422, "images", "tail")
    no_images = body()
    del no_images["images"]
    refused(live, no_images, 422, "images", "Field required")


def test_undecodable_image(live: LiveServer) -> None:
    b = body()
    b["images"]["head"] = {"format": "png", "data": base64.b64encode(b"not a png at all").decode()}
    refused(live, b, 422, "images.head", "cannot decode png")
    b["images"]["head"] = {"format": "png", "data": "%%% not base64 %%%"}
    refused(live, b, 422, "images.head.data", "base64")
    b["images"]["head"] = {"format": "raw", "data": base64.b64encode(b"\x00" * 100).decode(), "shape": [64, 64, 3]}
    refused(live, b, 422, "images.head", "needs 12288 bytes, got 100")


def test_image_of_the_wrong_size(live: LiveServer) -> None:
    b = body()
    b["images"]["head"] = {"format": "png", "data": png(np.zeros((48, 64, 3), np.uint8))}
    refused(live, b, 422, "images.head", "48x64", "expected 64x64")
    raw = np.zeros((32, 32, 3), np.uint8)
    b["images"]["right"] = {"format": "raw", "data": base64.b64encode(raw.tobytes()).decode(), "shape": [32, 32, 3]}
    b["images"]["head"] = body()["images"]["head"]
    refused(live, b, 422, "images.right", "32x32")


def test_image_too_large_to_decode_safely(live: LiveServer) -> None:
    b = body()
    b["images"]["head"] = {"format": "png", "data": bomb_png(2_000, 2_000)}
    refused(live, b, 422, "images.head", "2000x2000 exceeds the 1048576-pixel limit")
    b["images"]["head"] = {"format": "png", "data": bomb_png(60_000, 60_000)}  # PIL's own bomb guard fires first
    refused(live, b, 422, "images.head", "decompression bomb")


def test_oversized_body_is_413_before_parsing(live: LiveServer) -> None:
    limit = live.settings.max_body_bytes
    r = live.http.post("/act", content=b"x" * (limit + 1), headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["field"] == "body", r.text

    def stream() -> Iterator[bytes]:  # chunked: no Content-Length to check, the streamed size counts
        for _ in range(limit // 65536 + 2):
            yield b" " * 65536

    r = live.http.post("/act", content=stream(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "exceeds" in r.json()["detail"], r.text


def test_malformed_bodies(live: LiveServer) -> None:
    for content, ctype, status in [
        (b"{not json", "application/json", 400),
        (b"", "application/json", 400),
        (b"\xc1\xc1\xc1", MSGPACK, 400),  # 0xc1 is never valid msgpack
        (msgpack.packb([1, 2, 3]), MSGPACK, 422),
        (msgpack.packb({"embodiment": 7}), MSGPACK, 422),
        (b"[1, 2]", "application/json", 422),
    ]:
        r = live.http.post("/act", content=content, headers={"content-type": ctype})
        assert r.status_code == status, (content, r.text)
        assert r.json()["detail"], r.text
    r = live.http.post("/act", content=b"embodiment=arm7", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and r.json()["field"] == "content-type", r.text


def test_msgpack_errors_name_the_field_too(live: LiveServer) -> None:
    b = body()
    b["state"] = [0.0, 1.0]
    r = live.http.post("/act", content=msgpack.packb(b), headers={"content-type": MSGPACK})
    assert r.status_code == 422 and r.json()["field"] == "state" and "arm7 needs 14" in r.json()["detail"], r.text


def test_unknown_residual_adapter(live: LiveServer) -> None:
    refused(live, body() | {"residual_adapter": "edge-nobody"}, 422, "residual_adapter", "edge-nobody")


def test_noise_scale_out_of_range(live: LiveServer) -> None:
    refused(live, body() | {"noise_scale": 1.5}, 422, "noise_scale", "less than or equal to 1")
    refused(live, body() | {"noise_scale": -0.1}, 422, "noise_scale", "greater than or equal to 0")


def test_camera_pose_that_is_not_rigid(live: LiveServer) -> None:
    scaled = (np.eye(4) * 2.0).tolist()
    scaled[3][3] = 1.0
    refused(live, body() | {"camera_world": scaled}, 422, "camera_world", "orthonormal")


def test_errors_are_counted_by_kind(live: LiveServer) -> None:
    before = live.metric("tandem_inference_errors_total", 'kind="bad_image"')
    b = body()
    b["images"]["head"] = {"format": "jpeg", "data": base64.b64encode(b"\xff\xd8 broken").decode()}
    refused(live, b, 422, "images.head")
    assert live.metric("tandem_inference_errors_total", 'kind="bad_image"') == before + 1


def test_no_model_is_503_until_the_announced_version_loads(
    make_server: Callable[..., LiveServer], gated_announcement: Any
) -> None:
    """A (re)started node with a version announced serves nothing else: 503 until that version is loaded."""
    server = make_server(ready=False)
    wait_until_gate_is_hit = gated_announcement.requested.wait(30)
    assert wait_until_gate_is_hit
    assert server.http.get("/readyz").status_code == 503
    r = server.http.post("/act", json=body())
    assert r.status_code == 503 and r.json()["kind"] == "no_model" and r.headers["retry-after"] == "1", r.text
    gated_announcement.release.set()
    gated_announcement.wait_ready(server)
    r = server.http.post("/act", json=body())
    assert r.status_code == 200 and r.json()["model_version"] == gated_announcement.version, r.text


def test_a_real_time_chunking_prefix_is_honoured_and_its_errors_name_the_field(live: LiveServer) -> None:
    served = live.version()["model_version"]
    first = live.http.post("/act", json=body(seed=1)).json()
    rest = first["native"][4:]  # the previous chunk after 4 executed steps
    answer = live.http.post("/act", json=body(seed=2, rtc={"actions": rest, "delay": 3, "model_version": served}))
    assert answer.status_code == 200, answer.text
    assert answer.json()["native"][:3] == rest[:3]  # the steps that run meanwhile, exactly
    rtc = {"actions": rest, "delay": 3, "model_version": served + 1}
    refused(live, body(rtc=rtc), 409, "rtc.model_version", f"v{served + 1}", f"v{served} is served")
    too_long = {"actions": first["native"] * 2, "delay": 0, "model_version": served}
    refused(live, body(rtc=too_long), 422, "rtc.actions", "the served chunk has")
    narrow = {"actions": [row[:-1] for row in rest], "delay": 0, "model_version": served}
    refused(live, body(rtc=narrow), 422, "rtc", "values arm7 needs")
    refused(live, body(rtc={"actions": rest, "delay": len(rest) + 1, "model_version": served}), 422, "rtc", "exceeds")
