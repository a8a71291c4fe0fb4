"""Corruptions injected into generated episodes, at known rates, for the curation benchmark.

Each kind damages an in-memory `Clip` the way a real logging or annotation fault would, and returns
the ground truth (`Injected`: kind, affected step indices, parameters). The generator records it in
the episode's ``tandem.ground_truth`` metadata record under ``injected_corruptions``; the curation
screen must never read that record, only benchmarks that score the screen.

Kinds (``steps`` lists the timesteps a per-timestep screen should flag):

- ``black_frames``: one view's frame is all zeros at a few steps (camera dropout).
- ``noise_frames``: one view's frame is uniform noise at a few steps (corrupted frames).
- ``frozen_frames``: one view repeats an earlier frame for 3-8 steps while the scene moves.
- ``static_segment``: the recording stalls: 10-30 copies of one step are inserted (images, depth,
  state identical; the action holds the state). ``steps`` are the inserted copies.
- ``timestamp_gap``: every log time from one step on jumps forward by 5-20 control periods.
  ``steps`` is the first step after the gap.
- ``action_spike``: one native action dimension jumps far outside its range at 1-3 steps.
- ``action_lag``: the logged actions are delayed by 3-6 steps relative to the state (a logger that
  records commands late); ``steps`` is every step.
- ``language_mismatch``: the instruction is replaced by one naming a different object/task.
- ``missing_channel``: one per-step channel (a camera, depth, state, action, ...) is never written.

Rates are per episode and kinds are exclusive: `assign` gives exactly ``round(rate * n)`` episodes to
each kind (largest remainder, sum of rates <= 1), so the measured rates match the requested ones.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from shared.core.embodiments import Embodiment
from shared.recording import Step
from shared.recording import schema as fmt

KINDS: Final = (
    "black_frames",
    "noise_frames",
    "frozen_frames",
    "static_segment",
    "timestamp_gap",
    "action_spike",
    "action_lag",
    "language_mismatch",
    "missing_channel",
)
GROUND_TRUTH_KEY: Final = "injected_corruptions"

# How far outside the data an action spike lands, per native field kind (units of that field).
_SPIKE = {"joints": 1.5, "gripper": 2.0, "points": 0.12}
_SPIKE_POSE = (0.3, 1.5)  # position (m), rotation (rad)


@dataclass(frozen=True)
class Clip:
    """An episode in memory before it is written: steps, their log times, channels never written."""

    steps: tuple[Step, ...]
    times_ns: tuple[int, ...]
    omit_topics: frozenset[str] = frozenset()

    @staticmethod
    def of(steps: Sequence[Step], dt: float) -> Clip:
        dt_ns = round(dt * 1e9)
        return Clip(tuple(steps), tuple(t * dt_ns for t in range(len(steps))))


@dataclass(frozen=True)
class Injected:
    kind: str
    steps: tuple[int, ...]
    params: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "steps": list(self.steps), "params": dict(self.params)}


@dataclass(frozen=True)
class CorruptionSpec:
    """Per-episode rate of each kind (exclusive kinds: the rates sum to at most 1)."""

    rates: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = set(self.rates) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown corruption kinds {sorted(unknown)}; known: {', '.join(KINDS)}")
        if any(r < 0 for r in self.rates.values()) or sum(self.rates.values()) > 1 + 1e-9:
            raise ValueError(f"corruption rates must be >= 0 and sum to <= 1, got {dict(self.rates)}")

    @staticmethod
    def parse(items: Sequence[str]) -> CorruptionSpec:
        """``["black_frames=0.05", "action_spike=0.1"]``; a bare number spreads that total rate evenly
        over every kind (``["0.45"]`` -> 0.05 each)."""
        rates: dict[str, float] = {}
        for item in items:
            name, sep, value = item.partition("=")
            try:
                if not sep:
                    rates.update(dict.fromkeys(KINDS, float(name) / len(KINDS)))
                else:
                    rates[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"--corrupt {item!r}: expected KIND=RATE or a total RATE") from None
        return CorruptionSpec(rates)


def assign(spec: CorruptionSpec, n_episodes: int, seed: int) -> list[str | None]:
    """Which kind (or None) each of ``n_episodes`` gets: exact counts, shuffled by ``seed``."""
    kinds = [k for k in KINDS if spec.rates.get(k, 0.0) > 0]
    exact = np.array([spec.rates[k] * n_episodes for k in kinds])
    counts = np.floor(exact).astype(int)
    # Largest remainder, never more corrupted episodes than round(total rate * n).
    spare = min(round(exact.sum()), n_episodes) - counts.sum()
    for i in np.argsort(-(exact - counts), kind="stable")[: max(spare, 0)]:
        counts[i] += 1
    plan: list[str | None] = [k for k, c in zip(kinds, counts, strict=True) for _ in range(c)]
    plan += [None] * (n_episodes - len(plan))
    order = np.random.default_rng([seed, 0xC0AA]).permutation(n_episodes)
    return [plan[i] for i in order]


def corruption_rng(seed: int, episode_index: int) -> np.random.Generator:
    return np.random.default_rng([seed, episode_index, 0xC0AB])


@dataclass(frozen=True)
class Context:
    """What some kinds need besides the clip."""

    embodiment: Embodiment
    views: tuple[str, ...]
    other_instructions: tuple[str, ...] = ()
    """Instructions that name a different object or task (for ``language_mismatch``)."""


def corrupt(clip: Clip, kind: str, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    """Apply one kind to ``clip``; returns the damaged clip and what was done."""
    if kind not in _KIND_FUNCS:
        raise ValueError(f"unknown corruption kind {kind!r}; known: {', '.join(KINDS)}")
    if len(clip.steps) < 8:
        raise ValueError(f"cannot inject {kind} into a clip of {len(clip.steps)} steps (need >= 8)")
    return _KIND_FUNCS[kind](clip, ctx, rng)


def _with_image(step: Step, view: str, image: NDArray[np.uint8]) -> Step:
    return replace(step, images={**step.images, view: image})


def _few_steps(rng: np.random.Generator, n_steps: int) -> list[int]:
    count = int(rng.integers(1, max(2, n_steps // 25) + 1))
    return sorted(int(i) for i in rng.choice(n_steps, size=count, replace=False))


def _black(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    view = str(rng.choice(ctx.views))
    where = _few_steps(rng, len(clip.steps))
    steps = list(clip.steps)
    for t in where:
        steps[t] = _with_image(steps[t], view, np.zeros_like(steps[t].images[view]))
    return replace(clip, steps=tuple(steps)), Injected("black_frames", tuple(where), {"view": view})


def _noise(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    view = str(rng.choice(ctx.views))
    where = _few_steps(rng, len(clip.steps))
    steps = list(clip.steps)
    for t in where:
        shape = steps[t].images[view].shape
        steps[t] = _with_image(steps[t], view, rng.integers(0, 256, shape, dtype=np.uint8))
    return replace(clip, steps=tuple(steps)), Injected("noise_frames", tuple(where), {"view": view})


def _frozen(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    view = str(rng.choice(ctx.views))
    imgs = [s.images[view] for s in clip.steps]
    length = int(rng.integers(3, 9))
    # Prefer runs in which every frame really differs from the held one, so the ground truth is exact.
    starts = [
        s
        for s in range(1, len(imgs) - length)
        if all(not np.array_equal(imgs[t], imgs[s - 1]) for t in range(s, s + length))
    ]
    start = int(rng.choice(starts)) if starts else int(rng.integers(1, len(imgs) - length))
    steps = list(clip.steps)
    where = []
    for t in range(start, start + length):
        if not np.array_equal(imgs[t], imgs[start - 1]):
            where.append(t)
        steps[t] = _with_image(steps[t], view, imgs[start - 1])
    params = {"view": view, "held_step": start - 1}
    return replace(clip, steps=tuple(steps)), Injected("frozen_frames", tuple(where), params)


def _static(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    n = len(clip.steps)
    at = int(rng.integers(n // 4, max(n // 4 + 1, 3 * n // 4)))
    length = int(rng.integers(10, 31))
    held = replace(clip.steps[at], action=clip.steps[at].state)  # a stalled robot holds where it is
    steps = (*clip.steps[: at + 1], *([held] * length), *clip.steps[at + 1 :])
    dt_ns = clip.times_ns[1] - clip.times_ns[0]
    times = tuple(t * dt_ns for t in range(len(steps)))
    where = tuple(range(at + 1, at + 1 + length))
    return replace(clip, steps=steps, times_ns=times), Injected("static_segment", where, {"length": length})


def _gap(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    n = len(clip.steps)
    at = int(rng.integers(n // 4, max(n // 4 + 1, 3 * n // 4)))
    dt_ns = clip.times_ns[1] - clip.times_ns[0]
    gap_ns = int(rng.integers(5, 21)) * dt_ns
    times = tuple(t + gap_ns if i >= at else t for i, t in enumerate(clip.times_ns))
    return replace(clip, times_ns=times), Injected("timestamp_gap", (at,), {"gap_ns": gap_ns})


def _spike(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    # Only steps with a measured action can spike (a human clip may have lost the hand at some steps).
    measured = [t for t, s in enumerate(clip.steps) if np.isfinite(np.asarray(s.action, dtype=np.float64)).any()]
    if not measured:
        raise ValueError("action_spike needs at least one step with a measured action")
    where = sorted(measured[i] for i in _few_steps(rng, len(measured)))
    steps = list(clip.steps)
    dims = []
    for t in where:
        action = np.array(steps[t].action, dtype=np.float64)
        finite = np.flatnonzero(np.isfinite(action))
        dim = int(rng.choice(finite))
        action[dim] += float(rng.choice([-1.0, 1.0])) * _spike_size(ctx.embodiment, dim) * rng.uniform(1.0, 1.5)
        steps[t] = replace(steps[t], action=action)
        dims.append(dim)
    return replace(clip, steps=tuple(steps)), Injected("action_spike", tuple(where), {"dims": dims})


def _spike_size(emb: Embodiment, dim: int) -> float:
    start = 0
    for f in emb.fields:
        if start <= dim < start + f.dim:
            if f.kind == "pose":
                return _SPIKE_POSE[0] if dim - start < 3 else _SPIKE_POSE[1]
            return _SPIKE[f.kind]
        start += f.dim
    raise ValueError(f"dim {dim} outside {emb.name}'s {emb.native_dim}-D layout")


def _lag(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    lag = int(rng.integers(3, 7))
    actions = [s.action for s in clip.steps]
    steps = tuple(replace(s, action=actions[max(t - lag, 0)]) for t, s in enumerate(clip.steps))
    return replace(clip, steps=steps), Injected("action_lag", tuple(range(len(steps))), {"lag_steps": lag})


def _language(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    original = clip.steps[0].instruction
    choices = [s for s in ctx.other_instructions if s != original]
    if not choices:
        raise ValueError("language_mismatch needs other instructions (Context.other_instructions)")
    text = str(rng.choice(choices))
    steps = tuple(replace(s, instruction=text) for s in clip.steps)
    params = {"original": original, "injected": text}
    return replace(clip, steps=steps), Injected("language_mismatch", tuple(range(len(steps))), params)


def _missing(clip: Clip, ctx: Context, rng: np.random.Generator) -> tuple[Clip, Injected]:
    first = clip.steps[0]
    candidates = [fmt.STATE_TOPIC, fmt.ACTION_TOPIC, fmt.SUBTASK_TOPIC]
    candidates += [fmt.rgb_topic(v) for v in first.images] + [fmt.depth_topic(v) for v in first.depth]
    candidates += [fmt.camera_pose_topic(v) for v in first.cam_world]
    topic = str(rng.choice(candidates))
    where = tuple(range(len(clip.steps)))
    return replace(clip, omit_topics=clip.omit_topics | {topic}), Injected("missing_channel", where, {"topic": topic})


_KIND_FUNCS: Final[Mapping[str, Callable[[Clip, Context, np.random.Generator], tuple[Clip, Injected]]]] = {
    "black_frames": _black,
    "noise_frames": _noise,
    "frozen_frames": _frozen,
    "static_segment": _static,
    "timestamp_gap": _gap,
    "action_spike": _spike,
    "action_lag": _lag,
    "language_mismatch": _language,
    "missing_channel": _missing,
}
assert tuple(_KIND_FUNCS) == KINDS
