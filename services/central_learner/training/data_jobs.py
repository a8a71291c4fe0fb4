"""The episodes a recipe expects, generated when missing (`python -m services.central_learner.train data`).

A job (source, task) is done when its output directory holds every file the generator names for it
(`episode_path`); an unfinished one is generated again as a whole, which rewrites the existing files
with the same bytes (the generator is deterministic).
"""

from __future__ import annotations

from pathlib import Path

from services.central_learner.training.recipe import GenerateJob


def missing(job: GenerateJob, task: str) -> int:
    """How many of the job's episodes for `task` are not on disk yet (episode files are numbered)."""
    from shared.sim.generate import GenerateConfig, episode_path

    config = GenerateConfig(
        source=job.source, task=task, episodes=job.episodes, out=job.out, split=job.split, seed=job.seed
    )
    return sum(not episode_path(config, i).is_file() for i in range(job.episodes))


def run_jobs(jobs: tuple[GenerateJob, ...], progress: bool = True) -> dict[str, int]:
    """Generate every missing episode; returns "out/task" -> episodes written (two jobs may share a source)."""
    from shared.sim.generate import GenerateConfig, generate

    written = {}
    for job in jobs:
        for task in job.tasks:
            if missing(job, task) == 0:
                written[f"{job.out}/{task}"] = 0
                continue
            config = GenerateConfig(
                source=job.source, task=task, episodes=job.episodes, out=Path(job.out), split=job.split,
                seed=job.seed, noise=job.noise, image_size=job.image_size, show_progress=progress,
            )  # fmt: skip
            written[f"{job.out}/{task}"] = len(generate(config))
    return written
