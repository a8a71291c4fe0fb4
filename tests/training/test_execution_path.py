"""The policy's action path, with the model taken out: a demonstration's own training targets, decoded
and executed exactly as the harness plays a predicted chunk, reproduce the demonstration's success.

If this fails, a policy cannot succeed however well it learns (a frame, sign or unit error between the
training targets and execution); if it passes, a policy that fails is a learning problem.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.central_learner.training.samples import chunk_target
from shared.core.embodiments import get_embodiment
from shared.evaluation.trials import relative_chunk
from shared.recording import read_episode
from shared.sim import execute_chunk, make_env
from shared.vlwa.action_space import ActionSpace


@pytest.mark.parametrize("task", ["cube_in_bin", "peg_in_hole"])
def test_training_targets_played_through_the_execution_path_succeed(episodes_dir: Path, task: str) -> None:
    space, emb = ActionSpace("canonical"), get_embodiment("arm7")
    for path in sorted((episodes_dir / "arm7").glob(f"arm7-{task}-*.mcap")):
        ep = read_episode(path, images=False)
        assert ep.status == "complete" and ep.outcome is not None and ep.outcome.success
        env = make_env("arm7", task, ep.meta.split, image_size=32)
        try:
            obs, info = env.reset(seed=ep.meta.seed)  # the generator's reset: the same scene
            t, done = 0, False
            while not done:
                target, mask = chunk_target(space, ep, min(t, ep.num_steps - 1), 16)
                native = space.native(emb, target * mask, obs["state"])  # what the policy's act() returns
                played = execute_chunk(env, relative_chunk(env, native, obs["state"], info), 8)
                obs, info = played[-1].obs, played[-1].info
                t += len(played)
                done = played[-1].terminated or played[-1].truncated
        finally:
            env.close()
        assert info["success"], f"{path.name}: replaying its targets scored {info['task_score']}"
        assert abs(t - ep.num_steps) <= 8  # and in about the recorded number of steps
