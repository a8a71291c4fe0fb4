"""The reward of one decision (one executed chunk prefix).

``progress`` (default): the task progress gained over the executed steps, i.e. the sum of the env's
step rewards. Subtasks are latched in order (`TandemEnv`), so progress never goes down and a whole
episode earns exactly 1 if, and only if, it succeeds: the shaping cannot be farmed, and the reward
still arrives at the grasp (half-way on a PnP task), the stage the gated residual works on.

``sparse``: 1 on the decision that completes the task, else 0 (the paper's binary success signal).
"""

from __future__ import annotations

from collections.abc import Sequence

from services.sim_env.settings import RewardMode


def decision_reward(mode: RewardMode, step_rewards: Sequence[float], success: bool) -> float:
    """Reward of a decision from its env step rewards and whether the task is complete after it."""
    if mode == "progress":
        return float(sum(step_rewards))
    if mode == "sparse":
        return 1.0 if success else 0.0
    raise ValueError(f"reward mode must be 'progress' or 'sparse', got {mode!r}")
