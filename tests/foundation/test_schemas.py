import base64
import io
from datetime import UTC, datetime

import jsonschema_rs
import numpy as np
import pytest
from PIL import Image
from pydantic import TypeAdapter, ValidationError

from shared.core.embodiments import EMBODIMENTS
from shared.wire import codec
from shared.wire.schemas import (
    ACT_REQUEST,
    EpisodeSummary,
    Heartbeat,
    ImageData,
    ObsRef,
    OperatorCommand,
    Takeover,
    Transition,
    WeightAnnouncement,
    WeightManifest,
)
from shared.wire.schemas.act import request_errors
from shared.wire.signing import SignatureError, sha256_bytes, sign, verify


def _png(h: int = 64, w: int = 64) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((h, w, 3), np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _act_json(**overrides: object) -> dict:
    body = {
        "embodiment": "arm7",
        "instruction": "put the red cube in the bin",
        "state": [0.0] * 14,
        "images": {
            "head": {"format": "png", "data": base64.b64encode(_png()).decode()},
            "right": {"format": "png", "data": base64.b64encode(_png()).decode()},
        },
    }
    body.update(overrides)
    return body


def test_act_request_json_and_msgpack_agree() -> None:
    req = ACT_REQUEST.validate_python(_act_json())
    assert req.images["head"].data[:4] == b"\x89PNG"
    again = ACT_REQUEST.validate_python(codec.unpackb(codec.packb(req.model_dump(mode="python"))))
    assert again == req
    assert ACT_REQUEST.validate_json(req.model_dump_json()) == req


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ({"embodiment": "quadruped"}, "embodiment"),
        ({"state": [0.0] * 13}, "state"),
        ({"state": [float("nan")] * 14}, "state"),
        ({"images": {"head": {"format": "png", "data": base64.b64encode(_png()).decode()}}}, "images"),
        ({"images": {"back": {"format": "png", "data": "AA=="}}}, "images"),
        ({"instruction": ""}, "instruction"),
        ({"mode": "train"}, "mode"),
        ({"client_id": "a/b"}, "client_id"),
    ],
)
def test_act_request_errors_name_the_field(override: dict, field: str) -> None:
    with pytest.raises(ValidationError) as err:
        ACT_REQUEST.validate_python(_act_json(**override))
    assert field in {str(e["loc"][0]) for e in request_errors(err.value)}


def test_raw_image_needs_matching_shape() -> None:
    ImageData(format="raw", data=bytes(12), shape=(2, 2, 3))
    with pytest.raises(ValidationError, match="needs 12 bytes"):
        ImageData(format="raw", data=bytes(11), shape=(2, 2, 3))
    with pytest.raises(ValidationError, match="need a shape"):
        ImageData(format="raw", data=bytes(12))


def _transition() -> Transition:
    return Transition(
        edge_id="edge-0",
        env_id="env-1",
        episode_id="ep-7",
        step=3,
        task="cube_in_bin",
        embodiment="arm7",
        obs_ref=ObsRef(recording="ep-7.mcap", step=12),
        state=np.arange(14, dtype=np.float32),
        embedding=np.ones(128, np.float32),
        reference_action=np.zeros((8, 130), np.float32),
        executed_action=np.zeros((4, 130), np.float32),
        residual=np.zeros(8, np.float32),
        intervention=False,
        reward=0.0,
        done=False,
        progress=0.5,
        subtask=1,
        phase="grasp",
        model_version=1,
    )


def test_transition_codec_round_trip_keeps_arrays() -> None:
    t = _transition()
    back = codec.decode(codec.encode(t), Transition)
    assert back.reference_action.shape == (8, 130) and back.reference_action.dtype == np.float32
    np.testing.assert_array_equal(back.state, t.state)
    assert back.next_state is None


def test_codec_refuses_garbage_wrong_schema_and_object_dtypes() -> None:
    with pytest.raises(codec.DecodeError):
        codec.decode(b"\xc1\xc1\xc1", Transition)
    with pytest.raises(codec.DecodeError, match="does not match Transition"):
        codec.decode(codec.packb({"edge_id": "x"}), Transition)
    forged = codec.packb({"a": 1})[:-1]
    with pytest.raises(codec.DecodeError):
        codec.unpackb(forged)
    with pytest.raises(codec.DecodeError, match="exceeds"):
        codec.unpackb(b"\x00" * 100, max_bytes=10)
    with pytest.raises(ValueError, match="not allowed"):
        codec.unpackb(codec.packb(np.array(["a"], dtype=object)))


def test_manifest_signature() -> None:
    blob = b"weights"
    m = WeightManifest(version=2, parent=1, sha256=sha256_bytes(blob), size=len(blob), created_at=datetime.now(UTC))
    with pytest.raises(SignatureError, match="unsigned"):
        verify(m, b"k")
    signed = sign(m, b"k")
    verify(signed, b"k")
    with pytest.raises(SignatureError, match="bad signature"):
        verify(signed, b"other-key")
    with pytest.raises(SignatureError, match="bad signature"):
        verify(signed.model_copy(update={"version": 3}), b"k")
    ann = WeightAnnouncement(manifest=signed, sequence=5, chunk_size=1024, chunks=1)
    assert codec.decode(codec.encode(ann), WeightAnnouncement) == ann


def test_operator_commands_are_a_tagged_union() -> None:
    adapter = TypeAdapter(OperatorCommand)
    cmd = adapter.validate_python({"kind": "takeover", "env_id": "env-1", "operator": "ana"})
    assert isinstance(cmd, Takeover)
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "fly", "env_id": "env-1"})
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "correction", "env_id": "env-1", "actions": []})


def test_heartbeat_and_episode_summary_round_trip() -> None:
    now = datetime.now(UTC)
    hb = Heartbeat(role="inference", node_id="inf-0", sent_at=now, vlwa_version=3, residual_versions={"edge-0": 2})
    assert codec.decode(codec.encode(hb), Heartbeat) == hb
    ep = EpisodeSummary(
        edge_id="edge-0", env_id="env-0", episode_id="ep-1", task="cube_in_bin", embodiment="arm7", split="stg",
        seed=1, steps=40, task_score=50.0, success=False, complete=True, interventions=1, intervention_steps=8,
        recording="ep-1.mcap", model_version=1, started_at=now, ended_at=now,
    )  # fmt: skip
    assert codec.decode(codec.encode(ep), EpisodeSummary) == ep


@pytest.fixture(scope="module")
def act_document() -> jsonschema_rs.Validator:
    return jsonschema_rs.validator_for(ACT_REQUEST.json_schema())


@pytest.mark.parametrize("name", sorted(EMBODIMENTS))
def test_the_document_states_each_embodiments_lengths_and_views(
    act_document: jsonschema_rs.Validator, name: str
) -> None:
    emb = EMBODIMENTS[name]
    image = {"format": "png", "data": base64.b64encode(_png()).decode()}
    good = {"embodiment": name, "instruction": "go", "state": [0.0] * emb.native_dim}
    good["images"] = {view: image for view in emb.views}
    rtc = {"actions": [[0.0] * emb.native_dim] * 3, "delay": 1, "model_version": 0}
    assert act_document.is_valid(good | {"rtc": rtc})
    ACT_REQUEST.validate_python(good | {"rtc": rtc})  # the validator agrees
    short_row = {**rtc, "actions": [[0.0] * (emb.native_dim - 1)] * 3}
    one_view_short = {view: image for view in emb.views[1:]}
    for bad in ({"state": [0.0] * (emb.native_dim + 1)}, {"images": one_view_short}, {"rtc": short_row}):
        assert not act_document.is_valid(good | bad), bad
        with pytest.raises(ValidationError):
            ACT_REQUEST.validate_python(good | bad)


def test_the_document_refuses_what_the_service_refuses(act_document: jsonschema_rs.Validator) -> None:
    # schemathesis once found this body valid by the document and refused by the service (ST202)
    assert not act_document.is_valid({"embodiment": "arm7", "images": {}, "state": [], "instruction": "go"})
    assert not act_document.is_valid(_act_json(embodiment="octopus"))
    assert not act_document.is_valid(_act_json(images={**_act_json()["images"], "tail": _act_json()["images"]["head"]}))
    assert act_document.is_valid(_act_json())


def test_errors_are_located_as_in_the_body() -> None:
    with pytest.raises(ValidationError) as err:
        ACT_REQUEST.validate_python(_act_json(state=[0.0] * 3))
    assert [e["loc"] for e in err.value.errors()] == [("arm7", "state")]  # pydantic's: the member's tag first
    assert [e["loc"] for e in request_errors(err.value)] == [("state",)]
    for body in (_act_json(embodiment="octopus"), {"instruction": "go"}):
        with pytest.raises(ValidationError) as err:
            ACT_REQUEST.validate_python(body)
        (error,) = request_errors(err.value)
        assert error["loc"] == ("embodiment",) and "arm7" in error["msg"]
