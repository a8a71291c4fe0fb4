"""Generate expert episodes as MCAP files: ``python -m shared.sim.generate --source arm7 ...``.

One file per episode (`shared.recording`), written by the scripted expert of the task in one of the
environments of `shared.sim`. Episode i of a run uses the seed ``episode_seed(seed, i)``, so
the same arguments give the same files, byte for byte.

What is recorded at step t: the observation and info before the action, the native action, and the
head camera of step t + 1 as the frame of the action's end-effector poses. For the ``human`` source
the recorded action is not the command that drove the simulated hand but the *estimated* hand pose at
t + 1 (the next state), as a pose-recovery pipeline would label a video, so training reads actions the
same way for every source.

``--corrupt KIND=RATE`` (repeatable, or one total rate) injects faults for the curation benchmark
(`shared.sim.corruption`); what was injected goes to the ``tandem.ground_truth`` record.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from shared.core.embodiments import get_embodiment
from shared.core.views import VIEW_ORDER
from shared.recording import EpisodeMeta, EpisodeWriter, Outcome, Step
from shared.sim import TASKS, make_env
from shared.sim.corruption import GROUND_TRUTH_KEY, Clip, Context, CorruptionSpec, assign, corrupt
from shared.sim.corruption import corruption_rng as make_corruption_rng
from shared.sim.env import TandemEnv
from shared.sim.human import BoundHuman, EstimatorConfig
from shared.sim.human import configure as configure_human
from shared.sim.registration import env_id

PRODUCER = "shared.sim.generate"


@dataclass(frozen=True)
class GenerateConfig:
    source: str
    """Embodiment / data source: arm7, biarm or human."""
    task: str
    episodes: int
    out: Path
    split: str = "seen"
    seed: int = 0
    noise: float = 0.0
    """Expert noise in [0, 1]."""
    image_size: int = 64
    corrupt: CorruptionSpec = field(default_factory=CorruptionSpec)
    unreliable_fraction: float = 0.2
    """Human source: fraction of clips whose pose estimate is unreliable (large noise, low confidence)."""
    missing_fraction: float = 0.1
    """Human source: fraction of clips without any pose estimate (NaN, confidence 0)."""
    show_progress: bool = True
    variation_seeds: tuple[int, ...] | None = None
    """The scene of each episode (`TandemEnv.reset`'s variation_seed), e.g. chosen for a coverage gap;
    None: drawn from the episode's seed."""
    provenance: Mapping[str, Any] = field(default_factory=dict)
    """Why these episodes were made (e.g. the coverage gap they fill), kept as meta.info["provenance"]."""

    def __post_init__(self) -> None:
        if self.variation_seeds is not None and len(self.variation_seeds) != self.episodes:
            raise ValueError(f"variation_seeds: {len(self.variation_seeds)} seeds for {self.episodes} episodes")


def episode_seed(seed: int, index: int) -> int:
    """Seed of episode ``index`` of a run with base ``seed`` (distinct across runs and indices)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] & 0x7FFFFFFF)


def episode_path(config: GenerateConfig, index: int) -> Path:
    return config.out / f"{config.source}-{config.task}-{config.split}-s{config.seed}-{index:05d}.mcap"


def present_views(info: Mapping[str, Any]) -> tuple[str, ...]:
    """Views that have a camera in this env (absent views have no camera pose)."""
    return tuple(v for v in VIEW_ORDER if info["cam_world"].get(v) is not None)


@dataclass(frozen=True)
class Observed:
    """What the recording keeps of one env observation."""

    obs: Mapping[str, Any]
    info: Mapping[str, Any]
    state: np.ndarray
    """Native state: proprioception for a robot, the pose estimate (NaN = missing) for a human clip."""
    confidence: float | None


def observe(env: TandemEnv, obs: Mapping[str, Any], info: Mapping[str, Any]) -> Observed:
    bound = env.bound_robot
    if isinstance(bound, BoundHuman):
        return Observed(obs, info, bound.pose_estimate(), bound.pose_confidence())
    return Observed(obs, info, np.asarray(obs["state"]), None)


def make_step(
    now: Observed, action: np.ndarray, action_cam_world: np.ndarray, views: tuple[str, ...], labels: tuple[str, ...]
) -> Step:
    """The recording of one control step."""
    obs, info = now.obs, now.info
    subtask = int(info["subtask"])
    return Step(
        state=now.state,
        action=np.asarray(action),
        images={v: np.asarray(obs[v]) for v in views},
        instruction=str(obs["instruction"]),
        depth={v: d for v in views if (d := info["depth"].get(v)) is not None},
        cam_world={v: info["cam_world"][v] for v in views},
        ee_world=dict(info["ee_world"]),
        action_cam_world=action_cam_world,
        subtask=subtask,
        subtask_label=labels[min(subtask, len(labels) - 1)],
        progress=float(info["progress"]),
        subtasks_done=tuple(bool(x) for x in info["subtasks_done"]),
        confidence=now.confidence,
    )


@dataclass(frozen=True)
class Rollout:
    clip: Clip
    meta: EpisodeMeta
    outcome: Outcome
    known: dict[str, Any]
    """Generator ground truth that is not a corruption (e.g. the human clip's true pose quality)."""


def rollout(env: TandemEnv, config: GenerateConfig, index: int) -> Rollout:
    """Play the scripted expert for one episode and keep every step in memory."""
    seed = episode_seed(config.seed, index)
    scene = None if config.variation_seeds is None else {"variation_seed": config.variation_seeds[index]}
    obs, info = env.reset(seed=seed, options=scene)
    expert = env.make_expert(noise=config.noise, seed=seed)
    spec = env.task
    views = present_views(info)
    now = observe(env, obs, info)
    steps: list[Step] = []
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        nxt = observe(env, obs, info)
        if now.confidence is not None:
            # A human clip is labelled with the estimated next pose, seen from the next camera.
            action, action_cam = nxt.state, info["cam_world"]["head"]
        else:
            # The executed action (IK joint targets filled in), in the frame it was commanded in.
            action, action_cam = info["action"], now.info["cam_world"]["head"]
        steps.append(make_step(now, action, action_cam, views, spec.subtasks))
        now = nxt
        if terminated or truncated:
            break
    meta = EpisodeMeta(
        source=config.source,
        embodiment=env.embodiment.name,
        task=config.task,
        split=config.split,
        seed=seed,
        views=views,
        image_size=config.image_size,
        dt=float(env.control_dt),
        env_id=env_id(config.source, config.task),
        subtask_labels=spec.subtasks,
        variation=info["variation"],
        object_attributes=info["object_attributes"],
        producer=PRODUCER,
        info={
            "base_seed": config.seed,
            "episode_index": index,
            "expert_noise": config.noise,
            "category": spec.category,
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            **({"provenance": dict(config.provenance)} if config.provenance else {}),
            **(
                {"unreliable_fraction": config.unreliable_fraction, "missing_fraction": config.missing_fraction}
                if isinstance(env.bound_robot, BoundHuman)
                else {}
            ),
        },
    )
    outcome = Outcome(
        task_score=float(info["task_score"]),
        success=bool(info["success"]),
        moved_object=info["moved_object"],
        subtasks_done=tuple(bool(x) for x in info["subtasks_done"]),
    )
    bound = env.bound_robot
    known = {"pose_quality": bound.quality} if isinstance(bound, BoundHuman) else {}
    return Rollout(Clip.of(steps, meta.dt), meta, outcome, known)


class OtherInstructions:
    """Instructions of the source's other tasks (same seed) for ``language_mismatch``; one env per task,
    kept for the run."""

    def __init__(self, config: GenerateConfig):
        self.config = config
        self._envs: dict[str, TandemEnv] = {}

    def __call__(self, seed: int, moved_object: str | None) -> tuple[str, ...]:
        c = self.config
        texts = []
        for name, spec in TASKS.items():
            if name == c.task or c.source not in spec.embodiments:
                continue
            if name not in self._envs:
                self._envs[name] = make_env(c.source, name, split=c.split, image_size=c.image_size)
            texts.append(str(self._envs[name].reset(seed=seed)[0]["instruction"]))
        # Prefer instructions that do not name the object that actually moved.
        clear = tuple(t for t in texts if not moved_object or moved_object not in t)
        return clear or tuple(texts)

    def close(self) -> None:
        for env in self._envs.values():
            env.close()


def write(path: Path, run: Rollout, clip: Clip, injected: list[dict[str, Any]]) -> Path:
    with EpisodeWriter(path, run.meta, omit_topics=clip.omit_topics) as writer:
        for step, time_ns in zip(clip.steps, clip.times_ns, strict=True):
            writer.write_step(step, time_ns=time_ns)
        return writer.close(run.outcome, ground_truth={GROUND_TRUTH_KEY: injected, **run.known})


def generate(config: GenerateConfig) -> list[Path]:
    """Write ``config.episodes`` episodes to ``config.out``; returns their paths."""
    if config.episodes < 0:
        raise ValueError(f"--episodes must be >= 0, got {config.episodes}")
    config.out.mkdir(parents=True, exist_ok=True)
    plan = assign(config.corrupt, config.episodes, config.seed)
    previous = configure_human(
        EstimatorConfig(unreliable_fraction=config.unreliable_fraction, missing_fraction=config.missing_fraction)
    )
    env = make_env(config.source, config.task, split=config.split, seed=config.seed, image_size=config.image_size)
    instructions = OtherInstructions(config)
    paths: list[Path] = []
    successes = 0
    bar = tqdm(range(config.episodes), desc=f"{config.source}/{config.task}", disable=not config.show_progress)
    try:
        for i in bar:
            run = rollout(env, config, i)
            clip, injected = run.clip, []
            if (kind := plan[i]) is not None:
                ctx = Context(
                    embodiment=get_embodiment(config.source),
                    views=run.meta.views,
                    other_instructions=instructions(run.meta.seed or 0, run.outcome.moved_object)
                    if kind == "language_mismatch"
                    else (),
                )
                clip, what = corrupt(clip, kind, ctx, make_corruption_rng(config.seed, i))
                injected.append(what.as_dict())
            paths.append(write(episode_path(config, i), run, clip, injected))
            successes += run.outcome.success
            bar.set_postfix(success=f"{successes / (i + 1):.0%}", steps=len(run.clip.steps))
    finally:
        env.close()
        instructions.close()
        configure_human(previous)
    return paths


def parse_args(argv: Sequence[str] | None = None) -> GenerateConfig:
    p = argparse.ArgumentParser(prog="python -m shared.sim.generate", description=__doc__.split("\n")[0])
    p.add_argument("--source", required=True, help="arm7 | biarm | human")
    p.add_argument("--task", required=True, help="task name (shared.sim.TASKS)")
    p.add_argument("--split", default="seen", help="seen | stg | ocag | big")
    p.add_argument("--episodes", type=int, required=True, help="number of episodes")
    p.add_argument("--out", type=Path, required=True, help="output directory (one .mcap per episode)")
    p.add_argument("--seed", type=int, default=0, help="base seed; episode i uses episode_seed(seed, i)")
    p.add_argument("--noise", type=float, default=0.0, help="expert noise in [0, 1]")
    p.add_argument("--image-size", type=int, default=64, help="pixels per view side")
    p.add_argument(
        "--corrupt",
        action="append",
        default=[],
        metavar="KIND=RATE",
        help="inject a corruption kind into this fraction of episodes (repeatable); a bare RATE spreads "
        "that total over every kind",
    )
    p.add_argument("--unreliable-fraction", type=float, default=0.2, help="human: clips with unreliable poses")
    p.add_argument("--missing-fraction", type=float, default=0.1, help="human: clips without poses")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    a = p.parse_args(argv)
    try:
        spec = CorruptionSpec.parse(a.corrupt)
    except ValueError as e:
        p.error(str(e))
    return GenerateConfig(
        source=a.source,
        task=a.task,
        episodes=a.episodes,
        out=a.out,
        split=a.split,
        seed=a.seed,
        noise=a.noise,
        image_size=a.image_size,
        corrupt=spec,
        unreliable_fraction=a.unreliable_fraction,
        missing_fraction=a.missing_fraction,
        show_progress=not a.no_progress,
    )


def main(argv: Sequence[str] | None = None) -> None:
    config = parse_args(argv)
    paths = generate(config)
    print(f"wrote {len(paths)} episodes to {config.out}")


if __name__ == "__main__":
    main()
