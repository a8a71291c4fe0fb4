"""Pictures for docs/sim.md: each task's three views, and the head view under each split.

    python -m shared.sim.snapshots --out docs/images

Writes ``sim_<embodiment>_<task>.png`` (top row: the views at reset; bottom row: the views when the
expert has finished the first subtask) and ``sim_splits.png`` (head view of two tasks in every split).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw
from tqdm import tqdm

from shared.core.views import VIEW_ORDER
from shared.sim import SPLITS, TASKS, make_env

ROBOTS = ("arm7", "biarm")
LABEL_H = 14


def _label(img: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    canvas = Image.new("RGB", (img.shape[1], img.shape[0] + LABEL_H), (255, 255, 255))
    canvas.paste(Image.fromarray(img), (0, LABEL_H))
    ImageDraw.Draw(canvas).text((3, 1), text, fill=(0, 0, 0))
    return np.asarray(canvas)


def task_views(embodiment: str, task: str, size: int, seed: int = 0) -> NDArray[np.uint8]:
    """Two rows of the three views: at reset, and once the first subtask is done."""
    env = make_env(embodiment, task, image_size=size)
    expert = env.make_expert()
    obs, info = env.reset(options={"variation_seed": seed})
    rows = [np.concatenate([_label(obs[v], f"{v} (reset)") for v in VIEW_ORDER], axis=1)]
    while not info["subtasks_done"][0]:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        if terminated or truncated:
            break
    done = env.task.subtasks[0]
    rows.append(np.concatenate([_label(obs[v], f"{v} ({done})") for v in VIEW_ORDER], axis=1))
    caption = _label(np.full((2, rows[0].shape[1], 3), 255, np.uint8), f"{embodiment} {task}: {obs['instruction']}")
    env.close()
    return np.concatenate([caption, *rows], axis=0)


def split_views(tasks: tuple[str, ...], size: int, seed: int = 0) -> NDArray[np.uint8]:
    rows = []
    for task in tasks:
        tiles = []
        for split in SPLITS:
            env = make_env("arm7", task, split=split, image_size=size)
            obs, _ = env.reset(options={"variation_seed": seed})
            tiles.append(_label(obs["head"], f"{task} {split}"))
            env.close()
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--size", type=int, default=160, help="pixels per view (the envs default to 64)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [(e, t) for t, spec in TASKS.items() for e in spec.embodiments if e in ROBOTS]
    for emb, task in tqdm(jobs, desc="snapshots"):
        Image.fromarray(task_views(emb, task, args.size)).save(args.out / f"sim_{emb}_{task}.png", optimize=True)
    Image.fromarray(split_views(("cube_in_bin", "drawer_stow"), args.size)).save(
        args.out / "sim_splits.png", optimize=True
    )


if __name__ == "__main__":
    main()
