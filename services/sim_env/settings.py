"""Settings of the sim_env rollout workers (``TANDEM_SIM_*``, the simulated operator ``TANDEM_SIM_OPERATOR_*``)."""

from __future__ import annotations

import re
import socket
import zlib
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, CliSuppress, SettingsConfigDict

from shared.core.realtime import Execution
from shared.wire.settings import SecretSettings, ZenohSettings, load_secrets

RewardMode = Literal["progress", "sparse"]
"""how a decision is rewarded (`rollout.reward.decision_reward`)"""

ROBOTS = ("arm7", "biarm")


class OperatorSettings(BaseSettings):
    """The simulated operator: the scripted expert takes over through the edge's operator API."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_SIM_OPERATOR_", extra="ignore")

    enabled: bool = Field(False, description="run the simulated operator on every env of this worker")
    api_url: str = Field("http://127.0.0.1:8100", description="base URL of the edge actor's operator API")
    name: str = Field("sim-operator", description="operator name in commands and the edge's audit log")
    # Defaults: the inner loop's measured best (take over after 3 stalled decisions, drive up to 300 steps).
    stall_decisions: int = Field(3, ge=0, description="take over after this many decisions without progress (0: off)")
    stray_decisions: int = Field(
        2, ge=0, description="take over after this many decisions with a tool outside the workspace box (0: off)"
    )
    stray_margin_m: float = Field(0.10, ge=0, description="how far (m) beyond the table workspace a tool may go")
    stray_max_z_m: float = Field(0.40, gt=0, description="highest tool position (m) before it counts as straying")
    budget_steps: int = Field(300, ge=1, description="most env steps one takeover may drive")
    hold: Literal["subtask", "episode"] = Field(
        "subtask",
        description="how long a takeover drives: until the current subtask is done (then the policy tries the "
        "rest), or until the task succeeds (every takeover then ends in a success the replay buffer can learn "
        "from, within budget_steps)",
    )
    cooldown_decisions: int = Field(
        3, ge=0, description="decisions to leave the policy alone after a release or a failed takeover"
    )
    max_per_episode: int = Field(3, ge=0, description="most takeovers in one episode")
    confirm_timeout_s: float = Field(
        3.0, gt=0, description="how long to wait for the edge's command to come back on the control key"
    )
    http_timeout_s: float = Field(2.0, gt=0, description="timeout of one operator API call")


def default_node_id() -> str:
    """``sim-<hostname>``: distinct per container, so compose replicas of one service never share an id."""
    host = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname())[:100]
    return f"sim-{host or '0'}"


class SimSettings(BaseSettings):
    """MuJoCo rollout workers: call POST /act, execute chunks, stream transitions to their edge actor."""

    model_config = SettingsConfigDict(env_prefix="TANDEM_SIM_", extra="ignore")

    node_id: str = Field(
        default_factory=default_node_id, description="this worker process's id (its envs are <node_id>.<i>); "
        "default sim-<hostname>",
    )  # fmt: skip
    edge_id: str = Field("edge-0", description="the edge actor this worker feeds (also its residual adapter's name)")
    inference_url: str = Field("http://127.0.0.1:8000", description="base URL of the inference service")
    data_dir: Path = Field(Path("var/sim"), description="episode recordings (MCAP), under <data_dir>/<node_id>/")
    log_level: str = Field("INFO", description="logging level")
    embodiment: str = Field("arm7", description="robot: arm7 or biarm")
    tasks: list[str] = Field(["cube_in_bin"], description="tasks; env i runs tasks[i % n]")
    split: str = Field("seen", description="variation split: seen, stg (positions beyond training), ocag, big")
    num_envs: int = Field(1, ge=1, le=64, description="environments in this process (one thread each)")
    seed: int | None = Field(
        None, ge=0, description="base seed of the episodes' variations (default: derived from node_id, so two "
        "workers never replay the same scenes)",
    )  # fmt: skip
    image_size: int = Field(64, ge=8, description="camera image side (must match the served policy)")
    # K = 4, the inner loop's measured best: the residual and the operator react twice as often as at 8.
    chunk_steps: int = Field(4, ge=1, description="K: steps of each policy chunk that are executed")
    execution: Execution = Field(
        "sync", description="sync: ask for the next chunk after K steps and wait for it; async: ask request_lead "
        "steps before the K-th and keep executing the chunk meanwhile; rtc: async, the request carrying the "
        "chunk's unexecuted rest for real-time chunking",
    )  # fmt: skip
    request_lead: int = Field(
        2, ge=1, description="async/rtc: steps before a chunk's K-th at which the next request leaves (<= K)"
    )
    control_hz: float = Field(
        0.0, ge=0.0, description="pace env steps to this control rate, as the robot would run (0: as fast as the "
        "simulator goes)",
    )  # fmt: skip
    max_steps: int | None = Field(None, ge=1, description="env steps per episode (default: the task's limit)")
    episodes: int = Field(0, ge=0, description="episodes per env before the worker exits (0: run until stopped)")
    reward: RewardMode = Field("progress", description="progress (subtask increments) or sparse (1 on success)")
    takeover_penalty: float = Field(
        0.0, ge=0.0, description="subtracted from the reward of the policy's decision after which an operator took "
        "over (the intervention as feedback on the policy's last action, as RLIF does)",
    )  # fmt: skip
    use_residual: bool = Field(True, description="name the edge's residual adapter in POST /act")
    noise_scale: float = Field(
        1.0, ge=0.0, le=1.0, description="scale of the VLWA's flow noise in POST /act (1: sample the policy)"
    )
    residual_knots: int = Field(4, ge=1, description="knots of the edge's residual (to report its low-dim action)")
    act_timeout_s: float = Field(10.0, gt=0, description="timeout of one POST /act")
    act_retry_s: float = Field(5.0, gt=0, description="retry window of one POST /act before logging and retrying")
    adapter_retry_s: float = Field(10.0, gt=0, description="after the adapter was missing, ask without it this long")
    heartbeat_interval_s: float = Field(2.0, gt=0, description="seconds between heartbeats")
    max_backlog: int = Field(10_000, ge=1, description="messages kept while the Zenoh router is unreachable")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    operator: OperatorSettings = Field(default_factory=OperatorSettings)
    # Never on the command line (it would show in `ps`): environment or TANDEM_SECRETS_FILE only.
    secrets: CliSuppress[SecretSettings] = Field(default_factory=load_secrets)

    @model_validator(mode="after")
    def _known_names(self) -> SimSettings:
        from shared.sim import SPLITS, TASKS
        from shared.sim.stages import TASK_STAGES

        if self.embodiment not in ROBOTS:
            raise ValueError(f"embodiment: rollouts run robots {ROBOTS}, got {self.embodiment!r}")
        if self.split not in SPLITS:
            raise ValueError(f"split: unknown split {self.split!r}; known: {', '.join(SPLITS)}")
        for task in self.tasks:
            if task not in TASKS:
                raise ValueError(f"tasks: unknown task {task!r}; known: {', '.join(TASKS)}")
            if self.embodiment not in TASKS[task].embodiments:
                raise ValueError(f"tasks: {task!r} has no {self.embodiment!r} version ({TASKS[task].embodiments})")
            if task not in TASK_STAGES:
                raise ValueError(f"tasks: {task!r} has no rollout stages (shared/sim/stages.py)")
        if not self.tasks:
            raise ValueError("tasks: give at least one task")
        if self.execution != "sync" and self.request_lead > self.chunk_steps:
            raise ValueError(f"request_lead: {self.request_lead} exceeds chunk_steps {self.chunk_steps}")
        return self

    @property
    def base_seed(self) -> int:
        """`seed`, or one derived from `node_id` when unset."""
        return self.seed if self.seed is not None else zlib.crc32(self.node_id.encode()) & 0x7FFFFFFF
