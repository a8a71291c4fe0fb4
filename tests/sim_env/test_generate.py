"""The episode generator: bit-for-bit determinism, what it records per source, injected corruption rates, CLI."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from shared.core.canonical import slot
from shared.core.embodiments import get_embodiment
from shared.recording import load_dataset, read_episode
from shared.recording import schema as fmt
from shared.sim.corruption import GROUND_TRUTH_KEY, CorruptionSpec
from shared.sim.generate import GenerateConfig, generate, main
from shared.sim.human import active_config


def _config(out: Path, source: str = "arm7", **kw: object) -> GenerateConfig:
    base: dict[str, object] = {
        "source": source,
        "task": "cube_in_bin",
        "episodes": 2,
        "out": out,
        "seed": 11,
        "noise": 0.2,
        "image_size": 16,
        "show_progress": False,
    }
    base.update(kw)
    return GenerateConfig(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize("source", ["arm7", "human"])
def test_same_seed_gives_identical_bytes(tmp_path: Path, source: str) -> None:
    a = generate(_config(tmp_path / "a", source))
    b = generate(_config(tmp_path / "b", source))
    c = generate(_config(tmp_path / "c", source, seed=12))
    assert [p.name for p in a] == [p.name for p in b] and len(a) == 2
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes()
    assert a[0].read_bytes() != a[1].read_bytes()
    assert c[0].read_bytes() != a[0].read_bytes()


def test_arm7_recording_holds_executed_actions_and_outcome(tmp_path: Path) -> None:
    (path,) = generate(_config(tmp_path, episodes=1))
    ep = read_episode(path)
    emb = get_embodiment("arm7")
    assert ep.complete and ep.issues == () and ep.missing_channels == ()
    assert ep.meta.views == ("head", "right") and ep.meta.env_id == "tandem/arm7-cube_in_bin-v0"
    assert ep.images["head"].shape == (ep.num_steps, 16, 16, 3) and not ep.images["left"].any()
    assert ep.images["right"].any() and set(ep.depth) == {"head", "right"}
    assert ep.success and ep.task_score == 100.0 and ep.outcome is not None and ep.outcome.moved_object == "cube"
    assert ep.confidence is None and "put the" in ep.language
    assert ep.subtasks_done[-1].tolist() == [True, False] and ep.progress[0] == 0
    # Executed joint targets lead the measured joints: the next state is close to this step's action.
    joints = emb.native_slices["right.arm_joints"]
    assert np.abs(ep.action[:-1, joints] - ep.state[1:, joints]).max() < 0.1
    canon, mask = emb.to_canonical(ep.action)
    np.testing.assert_array_equal(ep.canonical_action, canon)
    np.testing.assert_array_equal(ep.canonical_mask, mask)
    np.testing.assert_array_equal(ep.action_cam_world, ep.cam_world["head"])  # fixed head camera


def test_human_recording_labels_each_step_with_the_next_estimated_pose(tmp_path: Path) -> None:
    paths = generate(_config(tmp_path, "human", episodes=3, seed=3))
    for ep in (read_episode(p) for p in paths):
        assert ep.meta.embodiment == "human" and ep.meta.views == ("head",)
        assert ep.confidence is not None and ep.confidence.shape == (ep.num_steps,)
        assert ((ep.confidence >= 0) & (ep.confidence <= 1)).all()
        np.testing.assert_array_equal(ep.action[:-1], ep.state[1:])
        np.testing.assert_array_equal(ep.action_cam_world[:-1], ep.cam_world["head"][1:])
        assert np.isnan(ep.state[:, :21]).all()
        assert (ep.canonical_mask[:, : slot("right.arm_joints").start] == 0).all()  # no left hand
        quality = ep.ground_truth["pose_quality"]
        if quality == "missing":
            assert np.isnan(ep.state).all() and (ep.confidence == 0).all()
        elif quality == "good":
            assert np.nanmean(ep.confidence) > 0.7 and ep.canonical_mask[:, slot("right.fingertips")].sum() > 0
        assert np.abs(np.diff(ep.cam_world["head"][:, :3, 3], axis=0)).max() > 0  # the head moves


def test_injected_corruptions_match_the_requested_rates(tmp_path: Path) -> None:
    spec = CorruptionSpec({"black_frames": 0.2, "language_mismatch": 0.2, "missing_channel": 0.2})
    paths = generate(_config(tmp_path, episodes=10, corrupt=spec))
    episodes, skipped = load_dataset(tmp_path, images=False)
    assert skipped == [] and len(episodes) == len(paths) == 10
    kinds = Counter(c["kind"] for ep in episodes for c in ep.ground_truth[GROUND_TRUTH_KEY])
    assert kinds == {"black_frames": 2, "language_mismatch": 2, "missing_channel": 2}
    assert sum(not ep.ground_truth[GROUND_TRUTH_KEY] for ep in episodes) == 4
    for ep in episodes:
        for c in ep.ground_truth[GROUND_TRUTH_KEY]:
            if c["kind"] == "language_mismatch":
                assert ep.language == c["params"]["injected"] != c["params"]["original"]
                assert ep.outcome is not None and ep.outcome.moved_object not in ep.language
            if c["kind"] == "missing_channel":
                assert ep.missing_channels == (c["params"]["topic"],)
            if c["kind"] == "black_frames":
                full = read_episode(ep.path)
                view = c["params"]["view"]
                assert not full.images[view][c["steps"]].any()
                assert fmt.rgb_topic(view) in full.timestamps


def test_cli_writes_episodes_and_rejects_bad_corruption(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--source", "arm7", "--task", "block_on_mat", "--episodes", "1", "--out", str(tmp_path)]
    main([*args, "--image-size", "16", "--no-progress"])
    assert "wrote 1 episodes" in capsys.readouterr().out
    (path,) = tmp_path.glob("*.mcap")
    assert read_episode(path, images=False).meta.task == "block_on_mat"
    with pytest.raises(SystemExit):
        main([*args, "--corrupt", "smudge=0.5"])
    assert "unknown corruption kinds" in capsys.readouterr().err


def test_human_pose_quality_fractions_are_configurable(tmp_path: Path) -> None:
    before = active_config()
    missing = generate(_config(tmp_path / "m", "human", episodes=3, missing_fraction=1.0, unreliable_fraction=0.0))
    clean = generate(_config(tmp_path / "g", "human", episodes=3, missing_fraction=0.0, unreliable_fraction=0.0))
    noisy = generate(_config(tmp_path / "u", "human", episodes=3, missing_fraction=0.0, unreliable_fraction=1.0))
    assert active_config() == before  # a run leaves the process-wide setting as it found it
    for paths, quality in ((missing, "missing"), (clean, "good"), (noisy, "unreliable")):
        for ep in (read_episode(p, images=False) for p in paths):
            assert ep.ground_truth["pose_quality"] == quality
            assert ep.confidence is not None
            mean = float(np.mean(ep.confidence))
            assert {"missing": mean == 0.0, "good": mean > 0.7, "unreliable": 0.0 < mean < 0.45}[quality]
