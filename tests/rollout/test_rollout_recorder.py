"""Episodes a killed worker left behind come back as incomplete recordings, never as successes."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from services.sim_env.rollout.recorder import EpisodeRecorder, recover_leftovers, sidecar_path
from shared.recording import EpisodeMeta, Outcome, Step, load_dataset, partial_path, read_episode
from shared.wire.schemas.transition import EpisodeSummary

META = EpisodeMeta(
    source="edge-0", embodiment="arm7", task="cube_in_bin", views=("head", "right"), image_size=64, dt=0.1,
    subtask_labels=("pick up the cube", "put the cube in the bin"),
)  # fmt: skip


def summary(name: str) -> EpisodeSummary:
    now = datetime.now(UTC)
    return EpisodeSummary(
        edge_id="edge-0", env_id="sim-0.0", episode_id=name, task="cube_in_bin", embodiment="arm7", split="seen",
        seed=1, steps=0, task_score=0.0, success=False, complete=False, interventions=0, intervention_steps=0,
        recording=f"{name}.mcap", model_version=0, started_at=now, ended_at=now,
    )  # fmt: skip


def step(rng: np.random.Generator, t: int) -> Step:
    # Noise images do not compress, so a few dozen steps fill an MCAP chunk and reach the disk.
    return Step(
        state=np.zeros(14), action=np.zeros(14), instruction="put the red cube in the blue bin",
        images={v: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for v in META.views},
        subtask=0, progress=0.5 if t >= 10 else 0.0, subtasks_done=(t >= 10, False), extras={"rl": {"decision": t}},
    )  # fmt: skip


def killed_mid_episode(directory: Path, name: str, steps: int) -> None:
    """A child process records `steps` steps and is SIGKILLed before closing (as a crashed worker)."""
    code = textwrap.dedent(
        f"""
        import os, signal
        from pathlib import Path
        import numpy as np
        from tests.rollout.test_rollout_recorder import META, summary, step
        from services.sim_env.rollout.recorder import EpisodeRecorder
        rec = EpisodeRecorder(Path({str(directory)!r}) / "{name}.mcap", META, summary("{name}"))
        rng = np.random.default_rng(0)
        for t in range({steps}):
            rec.write(step(rng, t))
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], check=False, cwd=Path(__file__).parents[2], timeout=120)
    assert proc.returncode == -9


@pytest.mark.parametrize(("steps", "survive"), [(3, False), (80, True)])
def test_a_killed_episode_is_recovered_as_incomplete(tmp_path: Path, steps: int, survive: bool) -> None:
    killed_mid_episode(tmp_path, "ep-1", steps)
    target = tmp_path / "ep-1.mcap"
    assert partial_path(target).exists() and sidecar_path(target).exists() and not target.exists()

    (recovered,) = recover_leftovers(tmp_path)
    assert recovered.path == target and not partial_path(target).exists() and not sidecar_path(target).exists()
    s = recovered.summary
    assert not s.complete and not s.success and s.episode_id == "ep-1" and s.steps == recovered.steps
    ep = read_episode(target)
    assert ep.status == "incomplete" and not ep.complete and ep.num_steps == recovered.steps
    if survive:  # every full MCAP chunk that reached the disk is kept, with its images and extras
        assert 0 < recovered.steps < steps
        assert s.task_score == 50.0
        assert ep.images["head"].any() and ep.extras["rl"]["decision"][0] == 0
    else:  # the whole episode was still in the writer's buffer
        assert recovered.steps == 0
    episodes, skipped = load_dataset(tmp_path, images=False)
    assert [e.path for e in episodes] == [target] and not skipped
    assert recover_leftovers(tmp_path) == []


def test_an_episode_closed_just_before_the_kill_keeps_its_outcome(tmp_path: Path) -> None:
    target = tmp_path / "ep-2.mcap"
    rec = EpisodeRecorder(target, META, summary("ep-2"))
    rng = np.random.default_rng(1)
    for t in range(12):
        rec.write(step(rng, t))
    saved = sidecar_path(target).read_text()
    done = summary("ep-2").model_copy(update={"steps": 12, "task_score": 100.0, "success": True, "complete": True})
    rec.close(done, Outcome(task_score=100.0, success=True))
    assert not sidecar_path(target).exists()
    sidecar_path(target).write_text(saved)  # as if killed between closing the file and dropping the sidecar

    (recovered,) = recover_leftovers(tmp_path)
    assert recovered.summary.complete and recovered.summary.success and recovered.summary.steps == 12
    assert read_episode(target).complete
