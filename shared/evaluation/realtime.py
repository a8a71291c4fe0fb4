"""Trials through an inference service under a real control clock: synchronous, naive asynchronous and RTC.

The robot runs at the env's control rate (`control_dt` per step). Every request really goes over the wire
(`POST /act`), and its measured latency (the round trip plus whatever the wire adds) is turned into the
control steps that pass while it is in flight (`shared.core.realtime.steps_in_flight`). The robot's clock
is simulated, so the env steps as fast as it can and a run is reproducible, but what happens in each step
is what a robot at that rate would do:

- **sync**: execute `execute_steps` actions, stop, ask, wait the whole latency (no step runs), go on with
  the answer from its index 0.
- **async** (naive): ask once `trigger_index` actions of the chunk have run, keep executing the chunk
  while the request is in flight, switch to the answer at its index d (the steps in flight); no prefix.
- **rtc**: as async, and the request carries the chunk's unexecuted rest and the delay estimate
  (`DelayEstimate`, from the steps consumed by earlier flights), so the answer's first d steps are the
  old chunk's and the rest is inpainted onto it.

The robot waits only when a chunk runs out before its successor arrives. Targets are kept in the world
frame (`native_world`) and moved into each step's head-camera frame, so a moving camera would be handled.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shared.core.chunks import move_poses
from shared.core.geometry import pose6_to_matrix, se3_inverse
from shared.core.realtime import DelayEstimate, Execution, boundary_jumps, steps_in_flight, trigger_index
from shared.evaluation.scoring import TrialResult
from shared.evaluation.trials import trial_result
from shared.sim import TandemEnv
from shared.wire.inference_client import InferenceClient
from shared.wire.schemas.act import ActResponse


@dataclass(frozen=True)
class RealTimeConfig:
    execution: Execution
    execute_steps: int = 8
    """actions of each chunk run before the next one takes over (sync: exactly; async/rtc: about)"""
    delay_window: int = 5
    """flights the delay estimate looks back on"""


@dataclass
class RealTimeTrial:
    result: TrialResult
    wait_s: float = 0.0
    """time the robot stood still waiting for a chunk, after the first one"""
    first_wait_s: float = 0.0
    """the wait for the episode's first chunk (nothing can run before it)"""
    requests: int = 0
    horizon: int = 0
    """actions per chunk"""
    latencies_s: list[float] = field(default_factory=list)
    in_flight: list[int] = field(default_factory=list)
    """control steps each request was in flight"""
    sent_delays: list[int] = field(default_factory=list)
    """the delay each RTC request carried"""
    jumps: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    """(B, 2) commanded ee position jump (m) and velocity jump (m/s) at each chunk boundary"""


class _Robot:
    """One episode's env, driven by world-frame native targets, with the commands it was given."""

    def __init__(self, env: TandemEnv) -> None:
        self.env = env
        self.emb = env.embodiment
        self.pose = self.emb.native_slices[self.emb.pose_slots()[0]]
        self.commands: list[NDArray[np.float64]] = []
        self.done = False

    @property
    def info(self) -> dict[str, Any]:
        assert self.env.last_info is not None
        return self.env.last_info

    def camera(self) -> NDArray[np.float64]:
        return np.asarray(self.info["cam_world"]["head"], dtype=np.float64)

    def in_camera(self, rows_world: NDArray[np.float64]) -> NDArray[np.float64]:
        """World-frame native rows -> the current head-camera frame (what the env and a request take)."""
        return move_poses(self.emb, rows_world, se3_inverse(self.camera()))

    def step(self, row_world: NDArray[np.float64]) -> None:
        self.commands.append(pose6_to_matrix(row_world[self.pose])[:3, 3])
        _, _, terminated, truncated, _ = self.env.step(self.in_camera(row_world[None])[0].astype(np.float32))
        self.done = bool(terminated or truncated)


def run_realtime_trial(env: TandemEnv, client: InferenceClient, seed: int, config: RealTimeConfig) -> RealTimeTrial:
    """One episode on variation `seed`, executed as `config.execution` says; the policy's noise is seeded by
    (seed, request), so the first chunk of a seed is the same in every execution."""
    env.reset(options={"variation_seed": seed})
    robot = _Robot(env)
    trial = RealTimeTrial(result=trial_result(env, seed, 0))
    dt = env.control_dt
    estimate = DelayEstimate(config.delay_window)
    boundaries: list[int] = []

    def ask(prefix: NDArray[np.float64] | None = None, delay: int = 0, version: int = 0) -> ActResponse:
        last = env.last_obs
        assert last is not None
        rtc = None
        if prefix is not None and len(prefix):
            rtc = {
                "actions": robot.in_camera(prefix).tolist(),
                "delay": min(delay, len(prefix)),
                "model_version": version,
            }
            trial.sent_delays.append(rtc["delay"])
        t0 = time.perf_counter()
        response = client.act(
            embodiment=robot.emb.name, instruction=str(last["instruction"]), state=last["state"],
            views={v: last[v] for v in robot.emb.views}, mode="eval", camera_world=robot.camera(),
            seed=(seed * 1000 + trial.requests) % (2**31 - 1), client_id=f"realtime-{config.execution}", rtc=rtc,
        )  # fmt: skip
        trial.latencies_s.append(time.perf_counter() - t0)
        trial.requests += 1
        return response

    response = ask()
    trial.first_wait_s = trial.latencies_s[-1]
    chunk = np.asarray(response.native_world, dtype=np.float64)
    trial.horizon = len(chunk)
    index = 0
    while not robot.done:
        start = index
        until = start + (
            config.execute_steps if config.execution == "sync" else trigger_index(config.execute_steps, estimate.steps)
        )
        while index < min(until, len(chunk)) and not robot.done:
            robot.step(chunk[index])
            index += 1
        if robot.done:
            break
        if config.execution == "sync":
            response = ask()
            trial.wait_s += trial.latencies_s[-1]
            trial.in_flight.append(steps_in_flight(trial.latencies_s[-1], dt))
            chunk, index = np.asarray(response.native_world, dtype=np.float64), 0
            boundaries.append(len(robot.commands))
            continue
        prefix = chunk[index:] if config.execution == "rtc" else None
        response = ask(prefix, estimate.steps, response.model_version)
        latency = trial.latencies_s[-1]
        flight = steps_in_flight(latency, dt)
        available = len(chunk) - index
        for _ in range(min(flight, available)):  # what ran while the request was in flight
            if robot.done:
                break
            robot.step(chunk[index])
            index += 1
        if robot.done:
            break
        if flight > available:  # the chunk ran out first: the robot held still until the answer came
            trial.wait_s += latency - available * dt
        estimate.observe(flight)
        trial.in_flight.append(flight)
        chunk = np.asarray(response.native_world, dtype=np.float64)
        index = min(flight, len(chunk) - 1)
        boundaries.append(len(robot.commands))
    trial.result = trial_result(env, seed, env.steps)
    trial.jumps = boundary_jumps(np.asarray(robot.commands).reshape(-1, 3), boundaries, dt)
    return trial
