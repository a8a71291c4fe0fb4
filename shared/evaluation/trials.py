"""Closed-loop trials in sim_env: a controller proposes canonical chunks, `execute_chunk` plays them.

A trial resets the env with ``variation_seed = seed`` (the scene is a pure function of seed, split and
task), then repeats: ask the controller for a chunk (H, 130) relative to the current state and head
camera, play its first `chunk_steps` steps through `shared.sim.execute_chunk` (chunk-relative
inverse, head-camera frames, the robot's IK), until the episode terminates (every subtask done) or
truncates (the task's step limit).

Controllers: `PolicyController` (a `VLWAPolicy` in process; its noise is seeded by the trial's seed,
so a checkpoint scores the same on the same seeds), `RemoteController` (the policy behind a running
inference service, ``POST /act``; its noise is seeded by (seed, decision)) and `ExpertController` (the
scripted expert, one step per chunk: the harness's own reference, which must score 100).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from shared.core.chunks import canonicalize_chunk
from shared.evaluation.scoring import TrialResult
from shared.sim import TandemEnv, execute_chunk
from shared.sim.stages import current_phase
from shared.sim.variation import held_out_in
from shared.vlwa import VLWAPolicy
from shared.wire.inference_client import InferenceClient


class Controller(Protocol):
    def reset(self, env: TandemEnv, seed: int) -> None: ...

    def chunk(self, obs: dict[str, Any], info: dict[str, Any]) -> NDArray[np.floating]:
        """(H, 130) canonical chunk with ee poses relative to the current ee pose and head camera."""
        ...


def relative_chunk(env: TandemEnv, native: NDArray, state: NDArray, info: dict[str, Any]) -> NDArray[np.float32]:
    """Native targets (H, d_e) with ee poses in the current head-camera frame -> the canonical chunk that
    `execute_chunk` plays (the inverse of what it does first). Every action representation decodes to
    native targets, so one execution path serves the canonical policy and the padded ablation alike."""
    cam = np.asarray(info["cam_world"]["head"])
    canon, _ = canonicalize_chunk(env.embodiment, native, state, cam, np.repeat(cam[None], len(native), 0))
    return canon


@dataclass
class PolicyController:
    policy: VLWAPolicy
    flow_steps: int | None = None
    noise_scale: float = 1.0
    _env: TandemEnv | None = field(default=None, init=False)
    _generator: torch.Generator = field(default_factory=torch.Generator, init=False)

    def reset(self, env: TandemEnv, seed: int) -> None:
        self._env = env
        self._generator.manual_seed(seed)

    def chunk(self, obs: dict[str, Any], info: dict[str, Any]) -> NDArray[np.float32]:
        assert self._env is not None, "reset first"
        emb = self._env.embodiment
        views = {v: obs[v] for v in emb.views}
        result = self.policy.act(
            views,
            obs["instruction"],
            obs["state"],
            emb.name,
            generator=self._generator,
            steps=self.flow_steps,
            noise_scale=self.noise_scale,
        )
        return relative_chunk(self._env, result.native, obs["state"], info)


@dataclass
class RemoteController:
    """The policy served by an inference service, without an operator: ``POST /act`` in mode ``eval``.

    The residual adapter (if named) acts only in the `gate`d phases (``*``: everywhere); elsewhere the
    base chunk is executed, as the edge's design intends. The versions that answered are collected.
    """

    client: InferenceClient
    adapter: str | None = None
    gate: frozenset[str] = frozenset()
    noise_scale: float = 1.0
    model_versions: set[int] = field(default_factory=set, init=False)
    adapter_versions: set[int] = field(default_factory=set, init=False)
    _env: TandemEnv | None = field(default=None, init=False)
    _seed: int = field(default=0, init=False)
    _decision: int = field(default=0, init=False)

    def reset(self, env: TandemEnv, seed: int) -> None:
        self._env, self._seed, self._decision = env, seed, 0

    def chunk(self, obs: dict[str, Any], info: dict[str, Any]) -> NDArray[np.float64]:
        assert self._env is not None, "reset first"
        emb = self._env.embodiment
        resp = self.client.act(
            embodiment=emb.name, instruction=obs["instruction"], state=obs["state"],
            views={v: obs[v] for v in emb.views}, mode="eval", residual_adapter=self.adapter,
            seed=(self._seed * 1000 + self._decision) % (2**31 - 1), client_id="evaluator",
            noise_scale=self.noise_scale,
        )  # fmt: skip
        self._decision += 1
        self.model_versions.add(resp.model_version)
        if resp.residual_version is not None:
            self.adapter_versions.add(resp.residual_version)
        gated = "*" in self.gate or current_phase(self._env) in self.gate
        chunk = resp.canonical if gated or resp.base_canonical is None else resp.base_canonical
        return np.asarray(chunk, dtype=np.float64)


@dataclass
class ExpertController:
    noise: float = 0.0
    _env: TandemEnv | None = field(default=None, init=False)
    _expert: Any = field(default=None, init=False)

    def reset(self, env: TandemEnv, seed: int) -> None:
        self._env = env
        self._expert = env.make_expert(noise=self.noise, seed=seed)

    def chunk(self, obs: dict[str, Any], info: dict[str, Any]) -> NDArray[np.float32]:
        assert self._env is not None, "reset first"
        action = np.asarray(self._expert.act(obs, info), dtype=np.float64)
        return relative_chunk(self._env, action[None], obs["state"], info)


@dataclass
class Trial:
    result: TrialResult
    frames: list[NDArray[np.uint8]]
    """(S, V*S, 3) views side by side at every step, when recorded."""


def frame(obs: dict[str, Any], views: tuple[str, ...]) -> NDArray[np.uint8]:
    return np.concatenate([np.asarray(obs[v]) for v in views], axis=1)


def run_trial(env: TandemEnv, controller: Controller, seed: int, chunk_steps: int, record: bool = False) -> Trial:
    obs, info = env.reset(options={"variation_seed": seed})
    controller.reset(env, seed)
    views = env.embodiment.views
    frames = [frame(obs, views)] if record else []
    steps = 0
    done = False
    while not done:
        chunk = controller.chunk(obs, info)
        played = execute_chunk(env, chunk, min(chunk_steps, len(chunk)))
        for r in played:
            if record:
                frames.append(frame(r.obs, views))
        steps += len(played)
        last = played[-1]
        obs, info = last.obs, last.info
        done = last.terminated or last.truncated
    return Trial(trial_result(env, seed, steps), frames)


def trial_result(env: TandemEnv, seed: int, steps: int) -> TrialResult:
    """How the episode of `env` on variation `seed` stands after `steps` steps."""
    info = env.last_info
    assert info is not None
    spec = env.task
    return TrialResult(
        task=spec.name,
        category=spec.category,
        split=env.split.name,
        seed=seed,
        score=float(info["task_score"]),
        success=bool(info["success"]),
        steps=steps,
        subtasks_done=tuple(bool(x) for x in info["subtasks_done"]),
        held_out=held_out_in(env.variation),
    )
