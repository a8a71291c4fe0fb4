"""The benchmark harness: N closed-loop trials per task and split, scores as JSON, the figure, videos.

Trial i of every task and split uses variation seed ``seed_base + i``. Demonstrations are generated
with variation seeds drawn at random from [0, 2^31) by `shared.sim.generate`, so held-out trials
and training episodes do not share scenes (a collision has probability ~N / 2^31).

Written to ``out``: ``scores.json`` (the config, every trial, per-task / per-category / per-split
scores, seen and unseen averages, timings), ``main_results.png`` and ``videos/<split>-<task>-<seed>.gif``
for the first `videos` trials of every task and split.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from shared.evaluation.figures import plot_main_results
from shared.evaluation.scoring import TrialResult, headline, report
from shared.evaluation.trials import Controller, run_trial
from shared.evaluation.video import write_gif

SEED_BASE = 10_000_000


@dataclass(frozen=True)
class HarnessConfig:
    splits: tuple[str, ...] = ("seen",)
    trials: int = 20
    tasks: tuple[str, ...] | None = None
    """Default: every task the embodiment runs."""
    embodiment: str = "arm7"
    chunk_steps: int = 8
    videos: int = 1
    seed_base: int = SEED_BASE
    image_size: int = 64
    progress: bool = True

    def task_list(self) -> tuple[str, ...]:
        from shared.sim import TASKS

        if self.tasks is not None:
            unknown = [t for t in self.tasks if t not in TASKS or self.embodiment not in TASKS[t].embodiments]
            if unknown:
                raise ValueError(f"tasks {unknown}: not {self.embodiment} tasks; known: {list(TASKS)}")
            return self.tasks
        return tuple(name for name, spec in TASKS.items() if self.embodiment in spec.embodiments)


def run_trials(controller: Controller, config: HarnessConfig, video_dir: Path | None = None) -> list[TrialResult]:
    from shared.sim import make_env

    tasks = config.task_list()
    results = []
    bar = tqdm(
        total=len(config.splits) * len(tasks) * config.trials,
        desc="trials",
        disable=not config.progress,
        dynamic_ncols=True,
    )
    for split in config.splits:
        for task in tasks:
            env = make_env(config.embodiment, task, split, image_size=config.image_size)
            try:
                for i in range(config.trials):
                    seed = config.seed_base + i
                    record = video_dir is not None and i < config.videos
                    trial = run_trial(env, controller, seed, config.chunk_steps, record=record)
                    results.append(trial.result)
                    if record and video_dir is not None:
                        write_gif(trial.frames, video_dir / f"{split}-{task}-{seed}.gif")
                    bar.update(1)
                    bar.set_postfix(task=task, split=split, score=f"{trial.result.score:.0f}")
            finally:
                env.close()
    bar.close()
    return results


def run_benchmark(controller: Controller, config: HarnessConfig, out: Path, label: str, **meta: Any) -> dict[str, Any]:
    """Run every trial, write scores.json, main_results.png and the videos under `out`; returns the report."""
    out.mkdir(parents=True, exist_ok=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    results = run_trials(controller, config, out / "videos" if config.videos else None)
    rep = report(results)
    full = {
        "label": label,
        **meta,
        "config": {**asdict(config), "tasks": list(config.task_list())},
        **rep,
        "headline": headline(rep),
        "trials": [r.as_dict() for r in results],
        "seconds": {"wall": time.perf_counter() - wall0, "cpu": time.process_time() - cpu0},
        "load_average": os.getloadavg(),
    }
    (out / "scores.json").write_text(json.dumps(full, indent=1))
    if full["headline"]:  # none when only a split outside the paper's figure (``near``) ran
        title = f"{label}: task scores ({config.trials} trials per task)"
        plot_main_results({label: full["headline"]}, out / "main_results.png", title)
    return full
