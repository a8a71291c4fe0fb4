"""The validity screen on episodes from the real generator, one of every corruption kind injected."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from services.central_learner.curation.pipeline import read_digests
from services.central_learner.curation.reference import build_reference
from services.central_learner.curation.screen import ScreenConfig, ScreenResult, screen_episode
from shared.recording import read_episode
from shared.sim.corruption import GROUND_TRUTH_KEY, KINDS, CorruptionSpec
from shared.sim.generate import GenerateConfig, generate

if TYPE_CHECKING:
    from tests.curation.conftest import Synth

KIND_TO_REASON = {
    "black_frames": "black_frames",
    "noise_frames": "corrupted_frames",
    "frozen_frames": "frozen_frames",
    "static_segment": "static_segment",
    "timestamp_gap": "timestamps",
    "action_spike": "extreme_values",
    "action_lag": "action_state_mismatch",
    "language_mismatch": "instruction_mismatch",
    "missing_channel": "schema",
}
EPISODES = 24  # 2 of every kind and 6 clean


@pytest.fixture(scope="module")
def screened(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[str | None, list[int], ScreenResult, int]]:
    root = tmp_path_factory.mktemp("screen")
    spec = CorruptionSpec(dict.fromkeys(KINDS, 2 / EPISODES))
    generate(
        GenerateConfig(
            source="arm7", task="cube_in_bin", episodes=EPISODES, out=root, seed=3, corrupt=spec, show_progress=False
        )
    )
    digests, unreadable = read_digests(root, clip_frames=4, progress=False)
    assert not unreadable and len(digests) == EPISODES
    cfg = ScreenConfig()
    ref = build_reference(digests, cfg.black_level, cfg.max_lag)
    out = []
    for d in digests:
        injected = read_episode(root / d.path, images=False).ground_truth[GROUND_TRUTH_KEY]
        kind, steps = (injected[0]["kind"], injected[0]["steps"]) if injected else (None, [])
        out.append((kind, steps, screen_episode(d, ref, cfg), d.num_steps))
    return out


def test_every_kind_is_found_and_nothing_else(screened: list) -> None:
    assert {k for k, *_ in screened} == {*KINDS, None}
    for kind, _, result, _ in screened:
        reasons = {f.reason for f in result.findings}
        assert reasons == ({KIND_TO_REASON[kind]} if kind else set()), (kind, [f.detail for f in result.findings])


def test_partial_damage_marks_the_injected_steps(screened: list) -> None:
    for kind, steps, result, num_steps in screened:
        if kind not in ("black_frames", "noise_frames", "frozen_frames", "static_segment", "action_spike"):
            continue
        invalid = np.zeros(num_steps, dtype=bool)
        for start, end in result.invalid_spans:
            invalid[start:end] = True
        assert invalid[steps].all(), (kind, steps, result.invalid_spans)
        assert invalid.sum() <= len(steps) + 2  # a stall also takes the step on each side
        assert result.passed  # a few bad steps do not cost the episode


def test_whole_episode_faults_remove_it(screened: list) -> None:
    for kind, _, result, _ in screened:
        if kind in ("action_lag", "language_mismatch", "missing_channel"):
            assert not result.passed
            assert result.removed_by and all(not f.spans for f in result.removed_by)
        elif kind is None:
            assert result.passed and not result.invalid_spans


def test_unknown_language_is_rejected(tmp_path: Path, synth: Callable[..., Synth]) -> None:
    for seed in range(6):
        s = synth(seed)
        if seed == 0:
            s.instruction = ["xqzv wobble plonk"] * s.num_steps
        if seed == 1:
            s.instruction = [""] * s.num_steps
        s.write(tmp_path / f"ep{seed}.mcap")
    digests, _ = read_digests(tmp_path, clip_frames=4, progress=False)
    cfg = ScreenConfig()
    ref = build_reference(digests, cfg.black_level, cfg.max_lag)
    reasons = {d.episode_id: {f.reason for f in screen_episode(d, ref, cfg).findings} for d in digests}
    # Garbage names no object either, so the cross-modal check agrees.
    assert reasons["ep0"] == {"language", "instruction_mismatch"}
    assert reasons["ep1"] == {"language", "instruction_mismatch"}
    assert all(not r for k, r in reasons.items() if k not in ("ep0", "ep1"))


def test_blur_and_inactivity_on_synthetic_episodes(tmp_path: Path, synth: Callable[..., Synth]) -> None:
    for seed in range(6):
        s = synth(seed, T=120)
        if seed == 0:
            head = s.images["head"].astype(np.float64)
            for t in (40, 41):  # a 5x5 box blur: the camera lost focus for two frames
                pad = np.pad(head[t], ((2, 2), (2, 2), (0, 0)), mode="edge")
                head[t] = sum(pad[i : i + 32, j : j + 32] for i in range(5) for j in range(5)) / 25
            s.images["head"] = head.astype(np.uint8)
        if seed == 1:
            s.state[20:110] = s.state[20]  # the arm idles for 4.5 s (the frames keep their sensor noise)
            s.action[19:110] = s.state[20]
        s.write(tmp_path / f"ep{seed}.mcap")
    digests, _ = read_digests(tmp_path, clip_frames=4, progress=False)
    cfg = ScreenConfig()
    ref = build_reference(digests, cfg.black_level, cfg.max_lag)
    results = {d.episode_id: screen_episode(d, ref, cfg) for d in digests}
    blurred = results["ep0"].findings
    assert [(f.reason, f.spans) for f in blurred] == [("blurred_frames", ((40, 42),))]
    idle = [f for f in results["ep1"].findings if f.reason == "inactivity"]
    assert len(idle) == 1 and idle[0].spans[0][0] <= 21 and idle[0].spans[0][1] >= 109
    assert all(not r.findings for k, r in results.items() if k not in ("ep0", "ep1"))
