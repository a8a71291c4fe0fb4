"""Executing one decision: the policy's chunk prefix, the simulated operator's expert, or a correction.

Every env step is recorded with an ``rl`` extras group (per step: decision index, step within the
chunk, the VLWA reference action row, the executed canonical row, the decision's low-dim residual,
intervention flag and operator, model and residual versions (-1: none), phase, step reward). The
slot's `interrupted` is asked before each step, so a stop, pause or takeover never waits for the end
of a chunk.

A policy decision of an env that asks ahead (execution async or rtc) follows a `ChunkPlan`: the answer's
world-frame targets from its delay on; the next request leaves `request_lead` steps before the K-th, and
after K steps the env switches as soon as that answer is there (it keeps executing the chunk until then).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from services.sim_env.rollout.control import ControlState
from services.sim_env.rollout.episode import EpisodeRun
from services.sim_env.rollout.operator import SimOperator
from services.sim_env.rollout.pacing import Pace
from services.sim_env.rollout.reward import decision_reward
from services.sim_env.rollout.transitions import (
    DEFAULT_RESIDUAL_DIMS,
    DecisionStart,
    canonical_of_native,
    knot_residual,
)
from services.sim_env.settings import SimSettings
from shared.core.canonical import CANONICAL_DIM
from shared.core.chunks import move_poses
from shared.core.geometry import se3_inverse
from shared.sim.chunk import StepResult, iter_chunk
from shared.sim.env import TandemEnv
from shared.sim.generate import make_step, observe
from shared.wire.schemas.act import ActResponse
from shared.wire.schemas.transition import ObsRef, Transition

Mode = Literal["policy", "expert", "correction"]
End = Literal["terminated", "truncated"]
F32 = NDArray[np.float32]
# A step source yields the env step's result and, when known without computing it, its canonical row.
Steps = Iterator[tuple[StepResult, F32 | None]]


class DecisionHost(Protocol):
    """What a decision reads from the env slot that runs it (`slot.EnvSlot` is one)."""

    env: TandemEnv
    cfg: SimSettings
    pace: Pace
    env_id: str
    task: str
    views: tuple[str, ...]
    control: ControlState | None
    operator: SimOperator | None

    def interrupted(self, mode: Mode) -> bool: ...


@dataclass(frozen=True)
class ChunkPlan:
    """How a policy decision of an env that asks ahead runs (see the module docstring)."""

    rows_world: NDArray[np.float64]
    """native targets to execute, ee poses in the world frame"""
    ask: Callable[[NDArray[np.float64]], None]
    """send the next request, given the rows not yet executed"""
    arrived: Callable[[], bool]

    def ask_at(self, cfg: SimSettings) -> int:
        """The row before which the next request leaves: `request_lead` before the K-th, and before the last
        at the latest (a late answer leaves fewer rows; without a request the env would stop)."""
        return min(cfg.chunk_steps - cfg.request_lead, len(self.rows_world) - 1)


@dataclass(frozen=True)
class Decision:
    transition: Transition
    end: End | None
    """How the episode ended with this decision, if it did."""


def _chunk_steps(env: TandemEnv, chunk: F32, n: int) -> Steps:
    for i, result in enumerate(iter_chunk(env, chunk, steps=n)):
        yield result, chunk[i]


def _native_steps(env: TandemEnv, actions: Iterator[NDArray[np.floating]]) -> Steps:
    for action in actions:
        yield StepResult(*env.step(np.asarray(action, dtype=np.float32))), None


def _world_steps(env: TandemEnv, rows_world: NDArray[np.float64], start: DecisionStart, cam_t: NDArray) -> Steps:
    """Each world-frame target in the head-camera frame of the step that executes it; the canonical row is the
    command, relative to the decision's start (as a chunk's own row is, before the env clips anything)."""
    for row in rows_world:
        info = env.last_info
        assert info is not None
        cam = np.asarray(info["cam_world"]["head"])
        action = move_poses(env.embodiment, row[None], se3_inverse(cam))
        command = canonical_of_native(env.embodiment, action, start.state, cam_t, cam[None])[0]
        yield StepResult(*env.step(action[0].astype(np.float32))), command


def execute(
    slot: DecisionHost,
    run: EpisodeRun,
    mode: Mode,
    response: ActResponse,
    start: DecisionStart,
    *,
    plan: ChunkPlan | None = None,
) -> Decision | None:
    """Run one decision of `mode` (a policy decision by `plan` if given); its transition (None if no step
    could run, e.g. a stop came first)."""
    env, cfg = slot.env, slot.cfg
    info0 = env.last_info
    assert info0 is not None
    cam_t = info0["cam_world"]["head"]
    subtask = int(info0["subtask"])
    canonical = np.asarray(response.canonical, dtype=np.float32)
    residual = np.zeros((cfg.residual_knots, len(DEFAULT_RESIDUAL_DIMS)), np.float32)
    operator = ""
    if mode == "policy":
        if response.base_canonical is not None:
            base = np.asarray(response.base_canonical, dtype=np.float32)
            residual = knot_residual(canonical, base, DEFAULT_RESIDUAL_DIMS, cfg.residual_knots)
        if plan is None:
            steps, limit = _chunk_steps(env, canonical, min(cfg.chunk_steps, len(canonical))), cfg.chunk_steps
        else:
            steps, limit = _world_steps(env, plan.rows_world, start, cam_t), len(plan.rows_world)
    elif mode == "expert":
        op = slot.operator
        assert op is not None
        operator = op.name
        steps, limit = _native_steps(env, (op.action() for _ in range(cfg.chunk_steps))), cfg.chunk_steps
    else:
        assert slot.control is not None
        correction = slot.control.pop_correction()
        if correction is None:
            return None
        operator = correction.operator
        actions = np.asarray(correction.actions, dtype=np.float32)
        limit = len(actions)
        if correction.space == "canonical":
            steps = _chunk_steps(env, actions, limit)
        else:
            steps = _native_steps(env, iter(actions))

    rows: list[F32] = []
    rewards: list[float] = []
    last: StepResult | None = None
    first_t = run.recorder.num_steps
    for i in range(limit):
        if slot.interrupted(mode):
            break
        if plan is not None:
            if i >= cfg.chunk_steps and plan.arrived():  # K steps run and the next chunk is here: switch
                break
            if i == plan.ask_at(cfg):
                plan.ask(plan.rows_world[i:])
        slot.pace.tick()
        before = observe(env, env.last_obs, env.last_info)
        item = next(steps, None)
        if item is None:
            break
        result, row = item
        cam = result.info["cam_world"]["head"]
        if row is None:
            row = canonical_of_native(env.embodiment, result.info["action"][None], start.state, cam_t, cam[None])[0]
        ref_row = start.reference_action[i] if i < len(start.reference_action) else np.full(CANONICAL_DIM, np.nan)
        step = make_step(before, result.info["action"], cam, slot.views, env.task.subtasks)
        extras = {
            "decision": run.decisions, "chunk_step": i, "reference": ref_row, "executed": row, "residual": residual,
            "intervention": mode != "policy", "operator": operator, "model_version": response.model_version,
            "residual_version": -1 if response.residual_version is None else response.residual_version,
            "phase": start.phase, "reward": result.reward,
        }  # fmt: skip
        run.recorder.write(dataclasses.replace(step, extras={"rl": extras}))
        rows.append(np.asarray(row, dtype=np.float32))
        rewards.append(result.reward)
        last = result
        if result.terminated or result.truncated:
            break
        if mode == "expert" and slot.operator is not None and slot.operator.after_step():
            break
    if last is None:
        return None

    end: End | None = "terminated" if last.terminated else ("truncated" if last.truncated else None)
    transition = Transition(
        edge_id=cfg.edge_id, env_id=slot.env_id, episode_id=run.episode_id, step=run.decisions, task=slot.task,
        embodiment=cfg.embodiment, obs_ref=ObsRef(recording=run.recording, step=first_t),
        state=start.state, embedding=start.embedding, reference_action=start.reference_action,
        executed_action=np.stack(rows), residual=residual, intervention=mode != "policy",
        reward=decision_reward(cfg.reward, rewards, bool(last.info["success"])), done=end is not None,
        truncated=end == "truncated", progress=float(last.info["progress"]), subtask=subtask, phase=start.phase,
        model_version=response.model_version, residual_version=response.residual_version,
    )  # fmt: skip
    return Decision(transition, end)
