"""Post-training demonstrations as prior transitions: recorded episodes cut into executed chunks.

A demonstration (an MCAP recording of the scripted expert, `shared.sim.generate`) has states,
native actions, camera poses and subtask progress but no VLWA labels. It becomes one `Row` per
`stride` steps: the executed chunk is the recorded actions of those steps, canonicalised against the
state at the chunk start (`shared.core.chunks.canonicalize_chunk`, chunk-relative ee poses, like the
policy's own chunks); the reference chunk and embedding come from the inference service (`Labeler`);
the reward is the subtask progress made over the chunk; the last chunk is terminal.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.edge_actor.gating import PhaseGate
from services.edge_actor.labels import Labeler, ReferenceLabel
from services.edge_actor.replay import Row
from shared.core.chunks import canonicalize_chunk, canonicalize_state
from shared.core.embodiments import get_embodiment
from shared.recording import Episode, EpisodeReadError, episode_files, read_episode
from shared.vlwa.residual import ResidualConfig

log = logging.getLogger(__name__)

PhaseOf = Callable[[Episode, int], str]


def recorded_phase(ep: Episode, t: int) -> str:
    """The task phase of step t: the one the rollout worker recorded (``/extra/rl`` field ``phase``), else
    `estimated_phase`, else the subtask label."""
    phases = ep.extras.get("rl", {}).get("phase")
    if isinstance(phases, list) and t < len(phases) and isinstance(phases[t], str) and phases[t]:
        return phases[t]
    return estimated_phase(ep, t) or (ep.subtask_label[t] if t < len(ep.subtask_label) else "")


def estimated_phase(ep: Episode, t: int) -> str | None:
    """The rollout workers' phase (`shared.sim.stages`) from what a scripted-expert recording
    holds: the subtask, the tool's world position and the objects' start placements. A pick is ``grasp``
    once the tool is within `NEAR_M` of the object's start in the table plane (the object has not moved
    yet), a carry ``place`` once the tool (holding the object) is that near the target. None for tasks
    or subtasks this cannot tell (articulated handles, no placements)."""
    from shared.sim.stages import NEAR_M, TASK_STAGES, phase_of

    todo = TASK_STAGES.get(ep.meta.task)
    placements = ep.meta.variation.get("placements", {})
    side = next(iter(ep.ee_world), None)
    if todo is None or side is None or not 0 <= t < ep.num_steps:
        return None
    if ep.subtasks_done[t].all():
        return "done"
    stage = todo[min(int(ep.subtask[t]), len(todo) - 1)]
    target = placements.get(stage.focus)
    if stage.kind == "articulate" or target is None:
        return None
    tool = ep.ee_world[side][t][:2, 3]
    return phase_of(stage.kind, float(np.hypot(*(tool - np.asarray(target[:2])))) < NEAR_M)


def decision_steps(num_steps: int, stride: int) -> list[int]:
    """The steps where a chunk starts: 0, stride, 2 stride, ... (< num_steps)."""
    if stride < 1:
        raise ValueError(f"stride must be positive, got {stride}")
    return list(range(0, num_steps, stride))


def final_progress(ep: Episode) -> float:
    """Progress after the last step (the outcome's subtasks done; else the last recorded progress)."""
    if ep.outcome is not None and ep.outcome.subtasks_done:
        return float(np.mean(ep.outcome.subtasks_done))
    return float(ep.progress[-1]) if ep.num_steps else 0.0


def demo_rows(
    ep: Episode,
    labels: dict[int, ReferenceLabel],
    cfg: ResidualConfig,
    gate: PhaseGate,
    *,
    stride: int,
    phase_of: PhaseOf = recorded_phase,
) -> list[Row]:
    """Rows of one demonstration; `labels` must hold every decision step (`decision_steps`)."""
    emb = get_embodiment(ep.meta.embodiment)
    dims = list(cfg.dims)
    T = ep.num_steps
    starts = decision_steps(T, stride)
    missing = [t for t in starts if t not in labels]
    if missing:
        raise ValueError(f"{ep.path}: no VLWA labels for decision steps {missing[:5]}")
    head = ep.cam_world["head"]
    rows = []
    for t in starts:
        end = min(t + stride, T)
        done = end >= T
        next_t = t if done else end  # a terminal row's next observation is never used
        executed, _ = canonicalize_chunk(emb, ep.action[t:end], ep.state[t], head[t], ep.action_cam_world[t:end])
        p_next = final_progress(ep) if done else float(ep.progress[end])
        here, nxt = labels[t], labels[next_t]
        rows.append(
            Row(
                state=canonicalize_state(emb, ep.state[t])[0],
                embedding=here.embedding,
                reference=here.reference[:, dims],
                executed=np.nan_to_num(executed[:, dims]),
                reward=p_next - float(ep.progress[t]),
                done=done,
                next_state=canonicalize_state(emb, ep.state[next_t])[0],
                next_embedding=nxt.embedding,
                next_reference=nxt.reference[:, dims],
                gated=gate.active(phase_of(ep, t)),
                next_gated=not done and gate.active(phase_of(ep, end)),
                source="demo",
                model_version=here.model_version,
                episode_id=ep.path.stem,
                recording=str(ep.path),
                obs_step=t,
                next_obs_step=next_t,
            )
        )
    return rows


def load_demonstrations(
    directory: Path,
    labeler: Labeler,
    cfg: ResidualConfig,
    gate: PhaseGate,
    stride: int,
    *,
    max_episodes: int | None = None,
    version: int | None = None,
    phase_of: PhaseOf = recorded_phase,
) -> tuple[list[Row], list[str]]:
    """Rows of the complete demonstrations under `directory` and the files skipped (with why)."""
    rows: list[Row] = []
    skipped: list[str] = []
    files = episode_files(directory)[:max_episodes]
    for i, path in enumerate(files):
        try:
            ep = read_episode(path, images=True)
        except EpisodeReadError as exc:
            skipped.append(str(exc))
            continue
        if not ep.complete or ep.num_steps < 2:
            skipped.append(f"{path}: {ep.status} episode of {ep.num_steps} steps")
            continue
        if cfg.horizon < stride:
            raise ValueError(f"demo_stride {stride} exceeds the residual horizon {cfg.horizon}")
        labels = labeler.label(ep, decision_steps(ep.num_steps, stride), version=version)
        rows += demo_rows(ep, labels, cfg, gate, stride=stride, phase_of=phase_of)
        log.info("demonstration %d/%d %s: %d steps", i + 1, len(files), path.name, ep.num_steps)
    for reason in skipped:
        log.warning("skipped demonstration %s", reason)
    return rows, skipped
