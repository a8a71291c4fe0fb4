"""How close does a policy's hand get to the object it must pick, against the scripted expert's?

A diagnosis for closed-loop scores that stay low while the training loss falls: it separates "the
policy does not find the object" (a large miss, the same for every noise draw) from "it finds the
object and then fails the grasp". For each seed, the episode resets as the harness resets it and the
controller plays its chunks (`--chunk-steps` of each) for `--steps` env steps; the figures are the
closest horizontal distance between the right end effector and the object's start position, and the
tool's yaw there against the expert's at its own closest approach (folded by the object's symmetry).
Seeds: the first training episodes of a generation run (`--train-seed`, indices 0..N-1, as
`services.sim_env.generate` numbers them) and the harness's held-out seeds (10,000,000 + i).

    .venv/bin/python benchmarks/reach_error.py --checkpoint runs/probe/stage3/policy --task cube_in_bin
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

OBJECT = {"cube_in_bin": "cube", "block_on_mat": "block"}
SYMMETRY = {"cube_in_bin": np.pi / 2, "block_on_mat": np.pi}
"""Yaw symmetry of the object's grasp: a cube grasps the same every 90 degrees, a block every 180."""
HELD_OUT_BASE = 10_000_000


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="a policy directory")
    p.add_argument("--task", choices=sorted(OBJECT), default="cube_in_bin")
    p.add_argument("--split", default="seen")
    p.add_argument("--seeds", type=int, default=10, help="seeds per group (training, held-out)")
    p.add_argument("--train-seed", type=int, default=1, help="base seed of the training episodes' generation run")
    p.add_argument("--steps", type=int, default=48, help="env steps played per seed")
    p.add_argument("--chunk-steps", type=int, default=8)
    return p.parse_args()


def main() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args()
    import torch

    from services.central_learner.evaluation.trials import Controller, ExpertController, PolicyController
    from services.sim_env import execute_chunk, make_env
    from services.sim_env.generate import episode_seed
    from shared.vlwa import VLWAPolicy

    torch.set_num_threads(1)
    policy = VLWAPolicy.load(a.checkpoint)
    env = make_env("arm7", a.task, a.split, image_size=policy.config.vlm.vision.image_size)

    def closest(controller: Controller, seed: int, chunk_steps: int) -> tuple[float, float]:
        """(closest xy distance, tool yaw there) of one episode."""
        obs, info = env.reset(options={"variation_seed": seed})
        controller.reset(env, seed)
        target = np.asarray(info["variation"]["placements"][OBJECT[a.task]][:2], float)
        best, yaw, played = np.inf, 0.0, 0
        while played < a.steps:
            for step in execute_chunk(env, controller.chunk(obs, info), chunk_steps):
                hand = np.asarray(step.info["ee_world"]["right"], float)
                distance = float(np.linalg.norm(hand[:2, 3] - target))
                if distance < best:
                    best, yaw = distance, float(np.arctan2(hand[1, 0], hand[0, 0]))
                obs, info, played = step.obs, step.info, played + 1
        return best, yaw

    def fold(angle: float) -> float:
        """|angle| modulo the grasp symmetry, in [0, symmetry / 2]."""
        sym = SYMMETRY[a.task]
        return abs((angle + sym / 2) % sym - sym / 2)

    groups = {
        "training": [episode_seed(a.train_seed, i) for i in range(a.seeds)],
        "held-out": [HELD_OUT_BASE + i for i in range(a.seeds)],
    }
    print(f"{a.checkpoint} on {a.task}/{a.split}: closest hand-object distance (xy) in {a.steps} steps, cm")
    for name, seeds in groups.items():
        expert = [closest(ExpertController(), s, 1) for s in seeds]
        ours = [closest(PolicyController(policy), s, a.chunk_steps) for s in seeds]
        dist = [d * 100 for d, _ in ours]
        yaw = [np.degrees(fold(y - e)) for (_, y), (_, e) in zip(ours, expert, strict=True)]
        print(
            f"  {name:>9}: expert mean {np.mean([d for d, _ in expert]) * 100:.1f}; policy mean {np.mean(dist):.1f}, "
            f"median {np.median(dist):.1f}, per seed {' '.join(f'{d:.1f}' for d in dist)}\n"
            f"  {'':>9}  yaw against the expert's, degrees: mean {np.mean(yaw):.0f}, per seed "
            f"{' '.join(f'{d:.0f}' for d in yaw)}"
        )


if __name__ == "__main__":
    main()
