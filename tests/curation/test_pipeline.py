"""Video encoder, the whole curation pipeline and the curate CLI on small real corpora."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from services.central_learner import curate as cli
from services.central_learner.curation.dedup import normalize_rows
from services.central_learner.curation.embed import EncoderConfig, VideoEncoder, embed_episodes, fit_encoder
from services.central_learner.curation.manifest import DatasetManifest
from services.central_learner.curation.pipeline import CurationConfig, curate
from shared.recording import load_dataset

if TYPE_CHECKING:
    from tests.curation.conftest import Synth

TINY = EncoderConfig(steps=60, batch_size=32, train_frames_per_episode=8, frames_per_clip=8)


def _write_corpus(root: Path, synth: Callable[..., Synth], human: Callable[..., Synth]) -> None:
    """Eight arm scenes, a near-duplicate of scene 0 (same scene, pixel noise), and two human clips."""
    for seed in range(8):
        synth(seed).write(root / f"arm-{seed}.mcap")
    dup = synth(0)
    rng = np.random.default_rng(99)
    for view, frames in dup.images.items():
        noisy = frames.astype(np.int16) + rng.integers(-2, 3, frames.shape)
        dup.images[view] = np.clip(noisy, 0, 255).astype(np.uint8)
    dup.write(root / "arm-0-again.mcap")
    human(20, confidence=0.9).write(root / "human" / "reliable.mcap")
    human(21, confidence=0.2).write(root / "human" / "unreliable.mcap")


def test_embeddings_tell_a_repeat_from_a_new_scene(tmp_path: Path, synth: Callable[..., Synth]) -> None:
    for seed in range(6):
        synth(seed).write(tmp_path / f"s{seed}.mcap")
    again = synth(2)
    again.images = {v: np.concatenate([f[1:], f[-1:]]) for v, f in again.images.items()}  # a step later
    again.write(tmp_path / "s2-again.mcap")
    episodes, _ = load_dataset(tmp_path)
    names = [e.path.stem for e in episodes]
    emb = normalize_rows(embed_episodes(episodes, config=TINY, progress=False))
    assert emb.shape == (7, 3 * TINY.latent_channels * (32 // 2 // 8) * (96 // 2 // 8))
    sims = emb @ emb.T
    i, j = names.index("s2"), names.index("s2-again")
    others = [sims[i, k] for k in range(len(names)) if k not in (i, j)]
    assert sims[i, j] > max(others)


def test_encoder_round_trip(tmp_path: Path, synth: Callable[..., Synth]) -> None:
    synth(0).write(tmp_path / "a.mcap")
    episodes, _ = load_dataset(tmp_path)
    clips = [np.concatenate([episodes[0].images[v] for v in ("head", "left", "right")], axis=2)]
    enc = fit_encoder(clips, TINY, progress=False)
    enc.save(tmp_path / "enc.safetensors")
    back = VideoEncoder.load(tmp_path / "enc.safetensors")
    assert np.allclose(back.embed_clips(clips), enc.embed_clips(clips), atol=1e-6)
    with pytest.raises(ValueError, match="frames must be"):
        enc.frame_latents(np.zeros((1, 16, 48, 3), np.uint8))


def test_pipeline_dedups_screens_and_routes(
    tmp_path: Path, synth: Callable[..., Synth], human: Callable[..., Synth]
) -> None:
    _write_corpus(tmp_path, synth, human)
    (tmp_path / "broken.mcap").write_bytes(b"not an mcap file")
    result = curate(tmp_path, CurationConfig(encoder=TINY), progress=False)
    m = result.manifest
    by_id = {e.episode_id: e for e in m.episodes}
    assert [u.path for u in m.unreadable] == ["broken.mcap"]
    pair = [by_id["arm-0"], by_id["arm-0-again"]]
    gone = [e for e in pair if not e.kept]
    assert len(gone) == 1 and gone[0].removed_by[0].reason == "near_duplicate"
    assert gone[0].duplicate_of in {"arm-0", "arm-0-again"} - {gone[0].episode_id}
    assert all(by_id[f"arm-{s}"].kept for s in range(1, 8))
    assert by_id["human/reliable"].channels == ("explicit", "implicit")
    assert by_id["human/unreliable"].channels == ("implicit",)
    assert by_id["human/unreliable"].pose_confidence == pytest.approx(0.2)
    # An unreliable pose estimate is not a trajectory to judge: only the outcome counts for it.
    assert set(by_id["human/unreliable"].quality) == {"task_score"}
    assert "sparc" in by_id["human/reliable"].quality
    assert by_id["arm-3"].group == "red_cube_in_bin/arm7/scripted"
    assert by_id["arm-3"].quality.keys() >= {"sparc", "ldlj", "hf_share", "spike_rate", "temporal_entropy"}


def test_cli_writes_manifest_and_report(
    tmp_path: Path, synth: Callable[..., Synth], human: Callable[..., Synth], capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    _write_corpus(data, synth, human)
    out = tmp_path / "out" / "manifest.json"
    cli.main(["--in", str(data), "--out", str(out), "--encoder-steps", "30", "--no-progress",
              "--save-encoder", str(tmp_path / "enc.safetensors")])  # fmt: skip
    manifest = DatasetManifest.load(out)
    assert len(manifest.episodes) == 11
    assert manifest.data_root == "../data"
    first = manifest.episodes[0]
    assert manifest.episode_path(first, out).resolve() == (data / first.path).resolve()
    report = out.with_name("manifest_report")
    text = (report / "report.md").read_text()
    for png in ("reasons.png", "metrics.png", "routing.png"):
        assert (report / png).stat().st_size > 1000
        assert f"({png})" in text
    assert "near_duplicate" in text
    assert "11 episodes, 10 kept" in capsys.readouterr().out
    # The saved encoder curates the same corpus again without training.
    cli.main(["--in", str(data), "--out", str(tmp_path / "again.json"), "--no-progress",
              "--encoder", str(tmp_path / "enc.safetensors")])  # fmt: skip
    assert len(DatasetManifest.load(tmp_path / "again.json").kept()) == 10


def test_cli_rejects_a_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="not a directory"):
        cli.main(["--in", str(tmp_path / "nope"), "--out", str(tmp_path / "m.json")])
