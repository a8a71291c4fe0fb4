"""Tiny real episodes (32 px, a few per source) and a tiny recipe that trains every stage in seconds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from shared.sim.generate import GenerateConfig, generate

S = 32

# Every component at its smallest sensible size for 32 px views (the shapes, not the quality, are tested).
TINY_MODEL: dict[str, Any] = {
    "frame_ae": {"image_size": S, "channels": [8, 8, 8, 8], "latent_channels": 4},
    "lam": {"image_size": S, "resolution": 16, "enc_channels": [8, 8, 8, 8], "dec_channels": [8, 8, 8], "z_dim": 4,
            "z_map_channels": 2},
    "wm": {"vision": {"image_size": S, "channels": [8, 8, 8], "grid": 2, "dim": 32},
           "text": {"dim": 32, "max_len": 16, "heads": 2}, "dim": 32, "layers": 2, "heads": 2, "horizon": 2,
           "future_patch": 1},
    "policy": {
        "vlm": {"vision": {"image_size": S, "channels": [8, 8, 8], "grid": 2, "dim": 32},
                "text": {"dim": 32, "max_len": 16, "heads": 2}, "dim": 32, "layers": 1, "heads": 2,
                "vqa": {"dim": 32, "heads": 2, "max_len": 6},
                "fast": {"dim": 32, "heads": 2, "layers": 1, "max_len": 16}},
        "expert": {"dim": 32, "layers": 1, "heads": 2, "horizon": 4, "flow_steps": 3},
        "fast": {"horizon": 4},
    },
}  # fmt: skip


def _optim(steps: int, batch: int = 4) -> dict[str, Any]:
    return {"steps": steps, "batch_size": batch, "lr": 1e-3, "warmup": 1, "checkpoint_every": 2}


def tiny_recipe(data_dir: Path, run_dir: Path, **changes: Any) -> dict[str, Any]:
    recipe: dict[str, Any] = {
        "name": "tiny",
        "run_dir": str(run_dir),
        "data": {"dirs": [str(data_dir)]},
        "model": TINY_MODEL,
        "stage1": {
            "data": {"sources": ["arm7", "biarm", "human"], "channel": "implicit"},
            "frame_ae": _optim(3),
            "lam": _optim(3),
            "wm": _optim(3),
            "holdout_fraction": 0.3,
            "diagnostics_batch": 8,
        },
        "stage2": {
            "data": {"sources": ["arm7", "biarm", "human"], "channel": "explicit", "step_stride": 4},
            "optim": _optim(3),
            "vqa_per_episode": 2,
        },
        "stage3": {
            "data": {"sources": ["arm7"], "channel": "explicit", "step_stride": 4},
            "optim": _optim(3),
            "vqa_per_episode": 2,
        },
        "evaluation": {"splits": ["seen"], "trials": 1, "videos": 1},
    }
    recipe.update(changes)
    return recipe


def write_recipe(path: Path, recipe: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(recipe))
    return path


@pytest.fixture(scope="session")
def episodes_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """arm7 x3 (two tasks), biarm x1, human x2 (reliable pose tracks) at 32 px, seen split."""
    out = tmp_path_factory.mktemp("episodes")
    jobs = [
        ("arm7", "cube_in_bin", 2),
        ("arm7", "peg_in_hole", 1),
        ("biarm", "cube_in_bin", 1),
        ("human", "cube_in_bin", 2),
    ]
    for source, task, n in jobs:
        generate(
            GenerateConfig(
                source=source, task=task, episodes=n, out=out / source, seed=5, noise=0.3, image_size=S,
                unreliable_fraction=0.0, missing_fraction=0.0, show_progress=False,
            )
        )  # fmt: skip
    return out
