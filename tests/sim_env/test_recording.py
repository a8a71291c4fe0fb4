"""Episode MCAP format: round trips, the official reader, atomic close, damaged files, the loader."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import make_reader
from mcap.writer import Writer

from shared.core.embodiments import get_embodiment
from shared.recording import (
    EpisodeMeta,
    EpisodeReadError,
    EpisodeWriter,
    Outcome,
    Step,
    load_dataset,
    partial_path,
    read_episode,
)
from shared.recording import schema as fmt

S = 16
T = 6
DT = 0.05


def _meta(**kw: object) -> EpisodeMeta:
    base: dict[str, object] = {
        "source": "arm7",
        "embodiment": "arm7",
        "task": "cube_in_bin",
        "seed": 3,
        "views": ("head", "right"),
        "image_size": S,
        "dt": DT,
        "subtask_labels": ("reach", "grasp", "place"),
        "variation": {"table_rgb": np.array([0.1, 0.2, 0.3])},
    }
    base.update(kw)
    return EpisodeMeta.model_validate(base)


def _steps(rng: np.random.Generator, n: int = T, d: int = 14) -> list[Step]:
    out = []
    for t in range(n):
        pose = np.eye(4)
        pose[:3, 3] = rng.normal(size=3)
        state = rng.normal(size=d).astype(np.float32)
        action = rng.normal(size=d)
        action[3] = np.nan  # an unmeasured dim survives the round trip as NaN and is masked
        out.append(
            Step(
                state=state,
                action=action,
                images={v: rng.integers(0, 256, (S, S, 3), dtype=np.uint8) for v in ("head", "right")},
                instruction="put the red cube in the bin" if t < 4 else "now let go",
                depth={"head": rng.uniform(0.3, 2.0, (S, S)).astype(np.float32)},
                cam_world={"head": np.eye(4), "right": pose},
                ee_world={"right": pose},
                action_cam_world=np.eye(4),
                subtask=min(t // 2, 2),
                subtask_label=("reach", "grasp", "place")[min(t // 2, 2)],
                progress=t / n,
                subtasks_done=(t > 1, t > 3, False),
                extras={"rl": {"residual": rng.normal(size=3).tolist(), "intervention": t == 2}},
            )
        )
    return out


def _write(path: Path, steps: list[Step], **kw: object) -> Path:
    with EpisodeWriter(path, _meta(), **kw) as w:  # type: ignore[arg-type]
        for s in steps:
            w.write_step(s)
        return w.close(Outcome(task_score=66.7, success=False, moved_object="cube", subtasks_done=(1, 1, 0)))


def test_round_trip_gives_back_every_channel(tmp_path: Path) -> None:
    steps = _steps(np.random.default_rng(0))
    path = _write(tmp_path / "ep.mcap", steps)
    ep = read_episode(path)

    assert ep.complete and ep.num_steps == T and ep.issues == () and ep.missing_channels == ()
    assert ep.meta.task == "cube_in_bin" and ep.meta.variation == {"table_rgb": [0.1, 0.2, 0.3]}
    np.testing.assert_array_equal(ep.images["head"], np.stack([s.images["head"] for s in steps]))
    np.testing.assert_array_equal(ep.images["right"], np.stack([s.images["right"] for s in steps]))
    assert ep.images["left"].shape == (T, S, S, 3) and not ep.images["left"].any()
    assert set(ep.depth) == {"head"}
    np.testing.assert_allclose(ep.depth["head"], np.stack([s.depth["head"] for s in steps]), atol=5e-4)
    np.testing.assert_array_equal(ep.state, np.stack([s.state for s in steps]).astype(np.float64))
    np.testing.assert_array_equal(ep.action, np.stack([s.action for s in steps]))
    canon, mask = get_embodiment("arm7").to_canonical(np.stack([s.action for s in steps]))
    np.testing.assert_array_equal(ep.canonical_action, canon)
    np.testing.assert_array_equal(ep.canonical_mask, mask)
    assert ep.canonical_mask[:, get_embodiment("arm7").canonical_index[3]].sum() == 0
    np.testing.assert_array_equal(ep.cam_world["right"], np.stack([s.cam_world["right"] for s in steps]))
    np.testing.assert_array_equal(ep.ee_world["right"], np.stack([s.ee_world["right"] for s in steps]))
    np.testing.assert_array_equal(ep.action_cam_world, np.broadcast_to(np.eye(4), (T, 4, 4)))
    assert ep.subtask.tolist() == [0, 0, 1, 1, 2, 2]
    assert ep.subtask_label[2] == "grasp"
    np.testing.assert_allclose(ep.progress, [t / T for t in range(T)], rtol=1e-6)
    assert ep.subtasks_done[5].tolist() == [True, True, False]
    assert ep.language == "put the red cube in the bin"
    assert ep.language_changes == ((0, "put the red cube in the bin"), (4, "now let go"))
    assert ep.confidence is None
    assert ep.task_score == pytest.approx(66.7) and ep.success is False
    assert ep.outcome is not None and ep.outcome.moved_object == "cube"
    expected_times = np.arange(T) * round(DT * 1e9)
    for topic in (fmt.STATE_TOPIC, fmt.rgb_topic("head"), fmt.rgb_topic("right"), fmt.depth_topic("head")):
        np.testing.assert_array_equal(ep.timestamps[topic], expected_times)
    residuals = np.stack([s.extras["rl"]["residual"] for s in steps])
    np.testing.assert_allclose(ep.extras["rl"]["residual"], residuals)
    assert ep.extras["rl"]["intervention"].tolist() == [0, 0, 1, 0, 0, 0]


def test_images_false_keeps_timestamps_but_skips_pixels(tmp_path: Path) -> None:
    path = _write(tmp_path / "ep.mcap", _steps(np.random.default_rng(1)))
    ep = read_episode(path, images=False)
    assert ep.images == {} and ep.depth == {}
    assert (ep.timestamps[fmt.rgb_topic("head")] >= 0).all()
    assert read_episode(path, images=False, depth=True).depth["head"].shape == (T, S, S)


def test_official_mcap_reader_opens_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path / "ep.mcap", _steps(np.random.default_rng(2)))
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        assert {fmt.STATE_TOPIC, fmt.CANONICAL_TOPIC, fmt.rgb_topic("head"), fmt.OUTCOME_TOPIC} <= topics
        assert {c.message_encoding for c in summary.channels.values()} == {"msgpack"}
        for sch in summary.schemas.values():
            assert sch.encoding == "jsonschema"
            assert json.loads(sch.data)["title"] == sch.name
        first = {}
        for schema, channel, message in reader.iter_messages():
            first.setdefault(channel.topic, (schema, msgpack.unpackb(message.data)))
        schema, state = first[fmt.STATE_TOPIC]
        assert schema is not None and schema.name == "tandem.Vector"
        assert set(state) == set(json.loads(schema.data)["required"])
        assert summary.statistics is not None and summary.statistics.message_count > T * 8
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta[fmt.META_RECORD]["status"] == "complete"


def test_final_name_appears_only_on_close(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    writer = EpisodeWriter(path, _meta())
    for s in _steps(np.random.default_rng(3)):
        writer.write_step(s)
    assert not path.exists() and partial_path(path).exists()
    writer.close()
    assert path.exists() and not partial_path(path).exists()

    aborted = EpisodeWriter(tmp_path / "gone.mcap", _meta())
    aborted.write_step(_steps(np.random.default_rng(4), 1)[0])
    aborted.abort()
    assert list(tmp_path.iterdir()) == [path]


def test_exception_mid_episode_closes_as_incomplete(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    steps = _steps(np.random.default_rng(5))
    with pytest.raises(RuntimeError, match="robot fell over"), EpisodeWriter(path, _meta()) as w:
        w.write_step(steps[0])
        w.write_step(steps[1])
        raise RuntimeError("robot fell over")
    ep = read_episode(path)
    assert not ep.complete and ep.status == "incomplete" and ep.num_steps == 2 and ep.outcome is None


def test_unfinished_and_damaged_files_are_skipped_and_reported(tmp_path: Path) -> None:
    good = _write(tmp_path / "a_good.mcap", _steps(np.random.default_rng(6)))
    data = good.read_bytes()
    (tmp_path / "b_truncated.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "c_garbage.mcap").write_bytes(b"this is not an mcap file at all")
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF  # inside a zstd chunk: the chunk CRC or decompression must fail
    (tmp_path / "d_flipped.mcap").write_bytes(bytes(flipped))
    crashed = EpisodeWriter(tmp_path / "e_crashed.mcap", _meta())  # never closed: a killed process
    crashed.write_step(_steps(np.random.default_rng(7), 1)[0])

    for name in ("b_truncated", "c_garbage", "d_flipped"):
        with pytest.raises(EpisodeReadError, match=name) as err:
            read_episode(tmp_path / f"{name}.mcap")
        assert err.value.path == tmp_path / f"{name}.mcap"

    episodes, skipped = load_dataset(tmp_path, images=False)
    assert [e.path for e in episodes] == [good]
    assert {s.path.name for s in skipped} == {
        "b_truncated.mcap",
        "c_garbage.mcap",
        "d_flipped.mcap",
        ".e_crashed.mcap.partial",
    }
    crashed.abort()


def test_missing_channel_is_reported_not_fatal(tmp_path: Path) -> None:
    steps = _steps(np.random.default_rng(8))
    path = _write(tmp_path / "ep.mcap", steps, omit_topics=[fmt.rgb_topic("right")])
    ep = read_episode(path)
    assert ep.missing_channels == (fmt.rgb_topic("right"),)
    assert not ep.images["right"].any() and ep.images["head"].any()
    with pytest.raises(EpisodeReadError, match="missing channels"):
        read_episode(path, strict=True)


def test_malformed_message_is_an_issue_at_its_step(tmp_path: Path) -> None:
    """A hand-made file (official writer) whose state message at step 1 is not msgpack."""
    path = tmp_path / "bad.mcap"
    meta = _meta(views=())
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("tandem.Vector", "jsonschema", fmt.schema_bytes("tandem.Vector"))
        cid = w.register_channel(fmt.STATE_TOPIC, "msgpack", sid)
        w.add_message(cid, 0, fmt.pack({"t": 0, "values": [0.0] * 14}), 0)
        w.add_message(cid, 1, b"\xc1 not msgpack", 1)
        w.add_metadata(
            fmt.META_RECORD,
            {"format_version": "1", "status": "complete", "num_steps": "2", "meta": meta.model_dump_json()},
        )
        w.finish()
    ep = read_episode(path, images=False)
    assert any("malformed message" in i and fmt.STATE_TOPIC in i for i in ep.issues)
    assert any("no message for steps [1]" in i for i in ep.issues)
    assert np.isnan(ep.state[1]).all() and (ep.state[0] == 0).all()
    assert fmt.ACTION_TOPIC in ep.missing_channels


def test_frame_of_the_wrong_size_is_refused_before_decoding(tmp_path: Path) -> None:
    """A damaged frame claiming a huge size is an issue at its step; the other frames still decode."""
    path = tmp_path / "big.mcap"
    meta = _meta(views=("head",))
    huge = np.zeros((S * 64, S * 64, 3), np.uint8)
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("tandem.Image", "jsonschema", fmt.schema_bytes("tandem.Image"))
        cid = w.register_channel(fmt.rgb_topic("head"), "msgpack", sid)
        good = np.full((S, S, 3), 7, np.uint8)
        for t, img in enumerate((good, huge)):
            msg = {"t": t, "width": img.shape[1], "height": img.shape[0], "data": fmt.encode_png(img)}
            w.add_message(cid, t, fmt.pack(msg), t)
        w.add_metadata(
            fmt.META_RECORD,
            {"format_version": "1", "status": "complete", "num_steps": "2", "meta": meta.model_dump_json()},
        )
        w.finish()
    ep = read_episode(path)
    assert any(f"is {S * 64}x{S * 64}" in i for i in ep.issues)
    assert (ep.images["head"][0] == 7).all() and not ep.images["head"][1].any()
    writer = EpisodeWriter(tmp_path / "w.mcap", meta)
    with pytest.raises(ValueError, match=f"head image is .*meta says {S}x{S}"):
        writer.write_step(Step(np.zeros(14), np.zeros(14), {"head": huge}, "x"))
    writer.abort()


def test_old_files_without_extras_read_with_empty_extras(tmp_path: Path) -> None:
    steps = [Step(**{**s.__dict__, "extras": {}}) for s in _steps(np.random.default_rng(9))]
    ep = read_episode(_write(tmp_path / "ep.mcap", steps))
    assert ep.extras == {}


def test_writer_rejects_bad_shapes_naming_the_file(tmp_path: Path) -> None:
    w = EpisodeWriter(tmp_path / "ep.mcap", _meta())
    bad = Step(state=np.zeros(13), action=np.zeros(14), images={}, instruction="x")
    with pytest.raises(ValueError, match=r"ep\.mcap step 0.*\(14,\)"):
        w.write_step(bad)
    with pytest.raises(ValueError, match=r"not in meta\.views"):
        w.write_step(Step(np.zeros(14), np.zeros(14), {"left": np.zeros((S, S, 3), np.uint8)}, "x"))
    w.abort()
    with pytest.raises(ValueError, match=r"must end in \.mcap"):
        EpisodeWriter(tmp_path / "ep.bin", _meta())


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float32, (5, 7), elements=st.floats(0.0078125, 60.0, width=32)))
def test_depth_codec_is_exact_to_half_a_millimetre(depth: np.ndarray) -> None:
    back = fmt.decode_depth(fmt.encode_depth(depth))
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, depth, atol=5e-4 + 1e-6)


def test_depth_codec_marks_non_finite_as_missing() -> None:
    back = fmt.decode_depth(fmt.encode_depth(np.array([[np.nan, np.inf, 1.0]])))
    assert np.isnan(back[0, :2]).all() and back[0, 2] == pytest.approx(1.0)


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.uint8, (4, 5, 3)))
def test_png_codec_is_lossless(img: np.ndarray) -> None:
    np.testing.assert_array_equal(fmt.decode_png(fmt.encode_png(img)), img)


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float32, 9, elements=st.floats(allow_nan=True, allow_infinity=False, width=32)))
def test_vectors_round_trip_bit_exact(v: np.ndarray) -> None:
    decoded = fmt.unpack(fmt.pack({"values": fmt.vector(v)}))["values"]
    back = np.asarray(decoded, np.float64).astype(np.float32)
    np.testing.assert_array_equal(back.view(np.uint32)[~np.isnan(v)], v.view(np.uint32)[~np.isnan(v)])
    assert np.isnan(back[np.isnan(v)]).all()


def test_every_topic_maps_to_a_registered_schema() -> None:
    topics = [
        fmt.rgb_topic("head"),
        fmt.depth_topic("left"),
        fmt.camera_pose_topic("right"),
        fmt.ee_pose_topic("left"),
        fmt.extra_topic("rl"),
        fmt.STATE_TOPIC,
        fmt.ACTION_TOPIC,
        fmt.ACTION_CAMERA_TOPIC,
        fmt.CANONICAL_TOPIC,
        fmt.LANGUAGE_TOPIC,
        fmt.SUBTASK_TOPIC,
        fmt.CONFIDENCE_TOPIC,
        fmt.OUTCOME_TOPIC,
    ]
    assert {fmt.schema_for_topic(t) for t in topics} == set(fmt.SCHEMAS)
    with pytest.raises(ValueError, match="/nonsense"):
        fmt.schema_for_topic("/nonsense")
