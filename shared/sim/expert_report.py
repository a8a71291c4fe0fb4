"""Measure the scripted experts: success rate, task score and episode length per env and split.

    python -m shared.sim.expert_report --episodes 50 --splits seen stg ocag big --noise 0 0.5

Episode i of a (task, embodiment, split) uses ``variation_seed = i``, so the table is reproducible.
Prints a markdown table and, with ``--out FILE.json``, writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shared.sim import SPLITS, TASKS, make_env


@dataclass(frozen=True)
class ExpertRow:
    embodiment: str
    task: str
    category: str
    split: str
    noise: float
    episodes: int
    success_rate: float
    mean_task_score: float
    mean_steps: float


def evaluate(embodiment: str, task: str, split: str, *, episodes: int, noise: float, image_size: int = 64) -> ExpertRow:
    env = make_env(embodiment, task, split=split, image_size=image_size)
    expert = env.make_expert(noise=noise, seed=0)
    successes, scores, lengths = [], [], []
    try:
        for i in range(episodes):
            obs, info = env.reset(options={"variation_seed": i})
            steps = 0
            while True:
                obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
                steps += 1
                if terminated or truncated:
                    break
            successes.append(info["success"])
            scores.append(info["task_score"])
            lengths.append(steps)
    finally:
        env.close()
    return ExpertRow(
        embodiment=embodiment,
        task=task,
        category=TASKS[task].category,
        split=split,
        noise=noise,
        episodes=episodes,
        success_rate=float(np.mean(successes)),
        mean_task_score=float(np.mean(scores)),
        mean_steps=float(np.mean(lengths)),
    )


def markdown(rows: list[ExpertRow]) -> str:
    lines = [
        "| embodiment | task | category | split | noise | episodes | success | task score | steps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.embodiment} | {r.task} | {r.category} | {r.split} | {r.noise:g} | {r.episodes} | "
            f"{100 * r.success_rate:.0f}% | {r.mean_task_score:.1f} | {r.mean_steps:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per (env, split, noise)")
    parser.add_argument("--splits", nargs="+", default=["seen"], choices=list(SPLITS))
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--embodiments", nargs="+", default=["arm7", "biarm"])
    parser.add_argument("--noise", nargs="+", type=float, default=[0.0], help="expert noise levels in [0, 1]")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    jobs = [
        (emb, task, split, noise)
        for task in args.tasks
        for emb in TASKS[task].embodiments
        if emb in args.embodiments
        for split in args.splits
        for noise in args.noise
    ]
    rows = []
    for emb, task, split, noise in tqdm(jobs, desc="expert report"):
        rows.append(evaluate(emb, task, split, episodes=args.episodes, noise=noise))
    print(markdown(rows))
    if args.out:
        args.out.write_text(json.dumps([asdict(r) for r in rows], indent=2))


if __name__ == "__main__":
    main()
