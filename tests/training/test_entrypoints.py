"""Every entry point on a tiny budget: train (data, stage1-3, all, resume), evaluate, ablations, and the
outer loop's finetune/evaluate adapters."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from services.central_learner import ablations, evaluate, train
from services.central_learner.dataset import SampleRef, TrainingSet
from services.central_learner.finetune import FinetuneJob
from services.central_learner.settings import FinetuneConfig
from services.central_learner.training.recipe import RecipeError
from services.central_learner.update import weights_digest
from shared.evaluation.outer import HarnessEvaluate
from shared.recording import episode_files
from shared.vlwa import PolicyRequest, VLWAPolicy
from shared.wire.schemas.manifest import DataSummary
from tests.training.conftest import S, tiny_recipe, write_recipe


@pytest.fixture(scope="module")
def trained(episodes_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run")
    config = write_recipe(run / "tiny.yaml", tiny_recipe(episodes_dir, run / "out"))
    results = train.main(["all", "--config", str(config), "--no-progress"])
    assert set(results) == {"stage1", "stage2", "stage3"}
    return run / "out"


def test_train_all_writes_every_stage(trained: Path) -> None:
    s1 = json.loads((trained / "stage1" / "manifest.json").read_text())
    assert {"frame_ae", "lam", "wm"} <= set(s1["metrics"])
    assert "lam_reconstruction_gap" in s1["metrics"] and "probe_r2" in s1["metrics"]
    assert {"future_mse_with_latent", "future_mse_without_latent"} <= set(s1["metrics"]["wm_prediction"])
    assert len(s1["data_manifest_hash"]) == 64
    for stage in ("stage2", "stage3"):
        m = json.loads((trained / stage / "manifest.json").read_text())
        assert m["steps"] == 3 and {"fm", "loss"} <= set(m["metrics"])
        assert (trained / stage / "loss.png").stat().st_size > 1000
    s3 = json.loads((trained / "stage3" / "manifest.json").read_text())
    assert set(s3["data"]["episodes_per_group"]) == {"arm7/cube_in_bin", "arm7/peg_in_hole"}
    policy = VLWAPolicy.load(trained / "stage3" / "policy")
    assert policy.info.parent_version == "tiny/stage2" and policy.config.wm is not None
    view = np.zeros((S, S, 3), np.uint8)
    out = policy.act({"head": view, "right": view}, "put the red cube in the bin", np.zeros(14), "arm7")
    assert out.native.shape == (4, 14) and np.isfinite(out.native).all()


def test_a_finished_stage_resumes_without_training(trained: Path) -> None:
    before = (trained / "stage3" / "train_state" / "state.safetensors").read_bytes()
    config = trained.parent / "tiny.yaml"
    result = train.main(["stage3", "--config", str(config), "--no-progress"])
    assert result["stage3"]["metrics"]["fm"] > 0
    assert (trained / "stage3" / "train_state" / "state.safetensors").read_bytes() == before
    assert json.loads((trained / "stage3" / "manifest.json").read_text())["resumed_from_step"] == 3


def test_stage3_refuses_a_model_setting_stage2_was_not_trained_with(trained: Path, tmp_path: Path) -> None:
    """Stage 3 continues the stage-2 network: a model flag given to stage 3 alone must not be silently dropped."""
    for stage in ("stage1", "stage2"):
        shutil.copytree(trained / stage, tmp_path / stage)
    args = ["stage3", "--config", str(trained.parent / "tiny.yaml"), "--out", str(tmp_path), "--no-progress"]
    with pytest.raises(RecipeError, match=r"model\.policy\.expert\.wm_drop: 0\.0 there, 0\.5 here"):
        train.main([*args, "--set", "model.policy.expert.wm_drop=0.5"])
    assert not (tmp_path / "stage3" / "init").exists()
    train.main([*args, "--set", "stage3.optim.steps=1"])  # a stage (not model) setting is stage 3's own
    assert json.loads((tmp_path / "stage3" / "manifest.json").read_text())["steps"] == 1


def test_stage3_can_train_with_real_time_chunking_prefixes(trained: Path, tmp_path: Path) -> None:
    """Training-time RTC is a stage setting: the network is stage 2's, the saved policy serves prefixes by holding
    them (no guidance)."""
    for stage in ("stage1", "stage2"):
        shutil.copytree(trained / stage, tmp_path / stage)
    train.main([
        "stage3", "--config", str(trained.parent / "tiny.yaml"), "--out", str(tmp_path), "--no-progress",
        "--set", "stage3.train_prefix={max_delay: 2, prob: 1.0}",
    ])  # fmt: skip
    assert VLWAPolicy.load(tmp_path / "stage3" / "init").config.expert.train_prefix_delay == 0
    policy = VLWAPolicy.load(tmp_path / "stage3" / "policy")
    assert (policy.config.expert.train_prefix_delay, policy.config.expert.train_prefix_prob) == (2, 1.0)
    view, state = np.zeros((S, S, 3), np.uint8), np.zeros(14)
    request = PolicyRequest({"head": view, "right": view}, "put the red cube in the bin", state, "arm7")
    previous = policy.act_batch([request])[0].native
    held = policy.act_batch([dataclasses.replace(request, prefix=previous[1:], delay=2)])[0]
    assert np.array_equal(held.native[:2], previous[1:3])


def test_a_rerun_stage1_keeps_its_components_seconds(trained: Path) -> None:
    """Re-reporting a finished stage 1 (benchmarks/stage1.py does) loads its components: the manifest's
    CPU seconds must still include what training them took, not only the reload."""
    component_cpu = sum(
        json.loads((trained / "stage1" / c / "manifest.json").read_text())["seconds"]["cpu"]
        for c in ("frame_ae", "lam", "wm")
    )
    train.main(["stage1", "--config", str(trained.parent / "tiny.yaml"), "--no-progress"])
    seconds = json.loads((trained / "stage1" / "manifest.json").read_text())["seconds"]
    assert seconds["reused_cpu"] == pytest.approx(component_cpu)
    assert seconds["cpu"] > component_cpu and seconds["train_cpu"] >= component_cpu


def test_evaluate_cli(trained: Path, tmp_path: Path) -> None:
    rep = evaluate.main([
        "--checkpoint", str(trained / "stage3" / "policy"), "--split", "seen", "--split", "big", "--trials", "1",
        "--tasks", "cube_in_bin", "--out", str(tmp_path), "--no-progress",
    ])  # fmt: skip
    assert set(rep["splits"]) == {"seen", "big"} and 0 <= rep["seen_average"] <= 100
    assert (tmp_path / "scores.json").is_file() and len(list((tmp_path / "videos").glob("*.gif"))) == 2


def test_ablations_cli(episodes_dir: Path, tmp_path: Path) -> None:
    config = write_recipe(tmp_path / "tiny.yaml", tiny_recipe(episodes_dir, tmp_path / "run"))
    args = ["--config", str(config), "--out", str(tmp_path / "abl"), "--trials", "1", "--splits", "seen",
            "--tasks", "cube_in_bin", "--no-progress"]  # fmt: skip
    assert list(ablations.main([*args, "--variants", "no_wm", "full"])["scores"]) == ["full", "no_wm"]
    weights = tmp_path / "abl" / "full" / "stage3" / "policy" / "weights.safetensors"
    trained_at = weights.stat().st_mtime_ns
    # The rerun trains only the variants that have not finished and tabulates all four.
    table = ablations.main(args)
    assert list(table["scores"]) == list(ablations.VARIANTS)
    assert weights.stat().st_mtime_ns == trained_at
    assert all("seen/AVG" in row for row in table["scores"].values())
    assert VLWAPolicy.load(tmp_path / "abl" / "no_wm" / "stage3" / "policy").config.wm is None
    assert VLWAPolicy.load(tmp_path / "abl" / "no_explicit" / "stage3" / "policy").config.action_space == "padded"
    std = VLWAPolicy.load(tmp_path / "abl" / "standard_wm" / "stage3" / "policy").config.wm
    assert std is not None and not std.latent_conditioning
    assert not (tmp_path / "abl" / "standard_wm" / "stage1" / "lam").exists()
    assert "without explicit alignment" in (tmp_path / "abl" / "ablation.md").read_text()
    # Each row's training cost is its stages' manifests: no_explicit pays for the stage 1 it shares.
    shared = json.loads((tmp_path / "abl" / "full" / "stage1" / "manifest.json").read_text())["seconds"]["cpu"]
    for variant, stages in {"no_wm": ["stage2", "stage3"], "no_explicit": ["stage1", "stage2", "stage3"]}.items():
        (cost,) = table["seconds"][variant]
        assert list(cost["stage_cpu_s"]) == stages
        assert cost["train_cpu_s"] == pytest.approx(sum(cost["stage_cpu_s"].values()))
    assert table["seconds"]["no_explicit"][0]["stage_cpu_s"]["stage1"] == pytest.approx(shared)
    # A finished row is not reused for another evaluation (or recipe): the rerun stops, naming what changed.
    with pytest.raises(SystemExit, match="another evaluation"):
        ablations.main([*args[:4], "--trials", "2", *args[6:]])
    # A second training seed: its own directory, and the table gives the mean and spread over both.
    table = ablations.main([*args, "--variants", "no_wm", "--seeds", "0", "1"])
    assert VLWAPolicy.load(tmp_path / "abl" / "no_wm" / "seed1" / "stage3" / "policy").config.wm is None
    per_seed = table["seeds"]["no_wm"]
    assert set(per_seed) == {"0", "1"} and len(table["seconds"]["no_wm"]) == 2
    mean = np.mean([per_seed[s]["seen/AVG"] for s in ("0", "1")])
    assert table["scores"]["no_wm"]["seen/AVG"] == pytest.approx(mean)
    assert table["sd"]["no_wm"]["seen/AVG"] >= 0 and table["sd"]["full"]["seen/AVG"] == 0
    assert "+-" in (tmp_path / "abl" / "ablation.md").read_text()


def test_data_command_generates_only_what_is_missing(tmp_path: Path) -> None:
    recipe = tiny_recipe(tmp_path / "d", tmp_path / "run")
    # Two jobs of one source (as medium.yaml's arm7 and arm7_noisy): each is counted under its own directory.
    outs = [tmp_path / "d" / "clean", tmp_path / "d" / "noisy"]
    recipe["data"]["generate"] = [
        {"source": "arm7", "tasks": ["cube_in_bin"], "episodes": 1, "out": str(out), "image_size": S} for out in outs
    ]
    config = write_recipe(tmp_path / "r.yaml", recipe)
    keys = [f"{out}/cube_in_bin" for out in outs]
    assert train.main(["data", "--config", str(config), "--no-progress"]) == dict.fromkeys(keys, 1)
    assert train.main(["data", "--config", str(config), "--no-progress"]) == dict.fromkeys(keys, 0)


def test_outer_loop_adapters(trained: Path, episodes_dir: Path, tmp_path: Path) -> None:
    path = str(episode_files(episodes_dir / "arm7")[0])
    refs = [SampleRef(source="post_training", path=path, step=t) for t in (0, 5, 9, 20)]
    tset = TrainingSet(
        samples=refs, summary=DataSummary(episodes=1, notes="test"), ratios={"post_training": 1.0},
        available={"post_training": 4},
    )  # fmt: skip
    finetune = FinetuneJob(FinetuneConfig(samples=4, steps=2, batch_size=2, lr=1e-3))
    out = finetune(trained / "stage3" / "policy", tset, tmp_path / "candidate")
    tuned = VLWAPolicy.load(out)
    assert tuned.info.parent_version == "tiny/stage3" and tuned.info.version == "candidate"
    assert weights_digest(tuned) != weights_digest(VLWAPolicy.load(trained / "stage3" / "policy"))
    scores = HarnessEvaluate(suites=(("cube_in_bin", "near"), ("block_on_mat", "seen")), max_steps=8)(out, [1, 2])
    assert scores["trials"] == 4 and scores["trials/cube_in_bin@near"] == scores["trials/block_on_mat@seen"] == 2
    assert scores["success_rate"] == scores["successes/cube_in_bin@near"] / 2  # the target's rate alone
