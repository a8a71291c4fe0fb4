"""Dual-alignment routing and the dataset manifest round trip."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from services.central_learner.curation.manifest import (
    DatasetManifest,
    EpisodeRecord,
    Finding,
    merge_spans,
    span_length,
    spans_from_mask,
)
from services.central_learner.curation.routing import RoutingConfig, route

CFG = RoutingConfig(explicit_confidence=0.7)


@pytest.mark.parametrize("source", ["robot", "sim"])
def test_robot_and_sim_feed_both_channels(source: str) -> None:
    r = route(source, None, CFG)  # type: ignore[arg-type]
    assert r.channels == ("explicit", "implicit")


def test_confident_human_clip_feeds_explicit_alignment() -> None:
    r = route("human", np.full(50, 0.9), CFG)
    assert r.channels == ("explicit", "implicit")
    assert r.pose_confidence == pytest.approx(0.9)


def test_unreliable_human_clip_feeds_implicit_only() -> None:
    conf = np.full(50, 0.95)
    conf[:25] = np.nan  # hands out of view for half the clip: missing counts as 0
    r = route("human", conf, CFG)
    assert r.channels == ("implicit",)
    assert r.pose_confidence == pytest.approx(0.475)
    assert "implicit only" in r.why
    assert route("human", None, CFG).channels == ("implicit",)


def test_threshold_is_inclusive() -> None:
    assert route("human", np.full(10, 0.7), CFG).channels == ("explicit", "implicit")
    assert route("human", np.full(10, 0.6999), CFG).channels == ("implicit",)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.booleans(), min_size=0, max_size=60))
def test_spans_from_mask_round_trip(bits: list[bool]) -> None:
    mask = np.array(bits, dtype=bool)
    spans = spans_from_mask(mask)
    rebuilt = np.zeros(len(mask), dtype=bool)
    for s, e in spans:
        rebuilt[s:e] = True
    assert np.array_equal(rebuilt, mask)
    assert merge_spans(list(spans)) == spans
    assert span_length(spans) == int(mask.sum())


def _record(**kw: object) -> EpisodeRecord:
    base: dict[str, object] = {
        "episode_id": "ep0",
        "path": "arm7/ep0.mcap",
        "source": "sim",
        "embodiment": "arm7",
        "task": "pick",
        "control_interface": "scripted",
        "group": "pick/arm7/scripted",
        "num_steps": 10,
        "kept": True,
        "channels": ("explicit", "implicit"),
    }
    return EpisodeRecord(**(base | kw))  # type: ignore[arg-type]


def test_manifest_round_trip_and_valid_mask(tmp_path: Path) -> None:
    finding = Finding(reason="black_frames", detail="2 black head frames", spans=((3, 5),))
    rec = _record(invalid_spans=((3, 5),), findings=(finding,))
    gone = _record(
        episode_id="ep1",
        kept=False,
        channels=(),
        removed_by=(Finding(reason="near_duplicate", detail="cos 0.999 to ep0"),),
        duplicate_of="ep0",
    )
    manifest = DatasetManifest(
        created_at=datetime.now(UTC), data_root="..", config={"epsilon": 0.02}, episodes=(rec, gone)
    )
    path = tmp_path / "out" / "manifest.json"
    manifest.save(path)
    loaded = DatasetManifest.load(path)
    assert loaded == manifest
    assert [e.episode_id for e in loaded.kept("explicit")] == ["ep0"]
    assert loaded.kept("implicit")[0].valid_mask().tolist() == [True] * 3 + [False] * 2 + [True] * 5
    assert loaded.episode_path(rec, path).resolve() == tmp_path / "arm7" / "ep0.mcap"


def test_manifest_rejects_unknown_reasons_and_bad_spans(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="reason"):
        Finding(reason="gremlins", detail="")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="span"):
        Finding(reason="schema", detail="", spans=((5, 5),))
    with pytest.raises(FileNotFoundError, match="manifest"):
        DatasetManifest.load(tmp_path / "nope.json")
