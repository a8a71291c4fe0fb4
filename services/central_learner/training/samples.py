"""Training samples of stages 2-3 (and the outer loop's fine-tuning) from recorded episodes.

- `chunk_sample(space, ep, t, H)`: the views, instruction and state at step t, and the target chunk of
  the next H recorded actions in the policy's action representation (`ActionSpace.chunk`: canonical
  slots with camera-frame chunk-relative ee poses, or the padded ablation). Actions past the episode's
  end repeat the last one and are masked, so they never teach anything.
  Chunk samples also carry the current subtask object's offset from the hand where it is defined
  (`object_targets.target_offset`), the target of the policy's optional object-offset head.
- `vqa_sample(ep, t, qa)`: the same views with a generated question as the text and its answer.

FAST targets are not built here: `VLWAPolicy.prepare` tokenises every whole, fully valid chunk with
the policy's FAST tokenizer after normalisation (its one place for that).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from services.central_learner.training.object_targets import target_offset
from services.central_learner.training.vqa import QA, questions
from shared.core.embodiments import get_embodiment
from shared.recording import Episode
from shared.vlwa import TrainSample
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.observation import observation_arrays


def observation(ep: Episode, t: int, image_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite (S, 3S, 3) and presence (3,) of step t (the embodiment's own views only)."""
    emb = get_embodiment(ep.meta.embodiment)
    images = ep.images
    if not images:
        raise ValueError(f"{ep.path}: read without images")
    views = {v: images[v][t] for v in emb.views}
    if ep.meta.image_size != image_size:
        raise ValueError(f"{ep.path}: {ep.meta.image_size}px views, the policy expects {image_size}px")
    return observation_arrays(views, image_size)


def chunk_target(
    space: ActionSpace, ep: Episode, t: int, horizon: int, usable: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(H, 130) target and mask of the actions t..t+H-1, in the frames they were recorded in.

    Steps past the end, and steps that `usable` (num_steps,) marks False, are masked.
    """
    if not 0 <= t < ep.num_steps:
        raise ValueError(f"{ep.path}: step {t} outside [0, {ep.num_steps})")
    emb = get_embodiment(ep.meta.embodiment)
    steps = np.arange(t, t + horizon)
    idx = np.minimum(steps, ep.num_steps - 1)
    target, mask = space.chunk(emb, ep.action[idx], ep.state[t], ep.cam_world["head"][t], ep.action_cam_world[idx])
    mask = mask.copy()
    mask[steps >= ep.num_steps] = 0.0
    if usable is not None:
        mask[~usable[idx]] = 0.0
    return target, mask


def chunk_sample(
    space: ActionSpace, ep: Episode, t: int, horizon: int, image_size: int, *, usable: np.ndarray | None = None
) -> TrainSample:
    image, present = observation(ep, t, image_size)
    target, mask = chunk_target(space, ep, t, horizon, usable)
    offset = target_offset(ep, t) if usable is None or usable[t] else None
    return TrainSample(image, present, ep.language, ep.meta.embodiment, ep.state[t], target, mask, object_offset=offset)


def vqa_sample(ep: Episode, t: int, qa: QA, image_size: int) -> TrainSample:
    image, present = observation(ep, t, image_size)
    return TrainSample(image, present, qa.question, ep.meta.embodiment, ep.state[t], answer=qa.answer)


def chunk_steps(usable: np.ndarray, stride: int) -> np.ndarray:
    """Current steps of the chunk samples: every `stride`-th usable step."""
    return np.flatnonzero(usable)[::stride]


def episode_samples(
    space: ActionSpace,
    ep: Episode,
    usable: np.ndarray,
    *,
    horizon: int,
    image_size: int,
    stride: int,
    vqa_per_episode: int,
    rng: np.random.Generator,
) -> tuple[list[TrainSample], list[TrainSample]]:
    """(chunk samples, VQA samples) of one episode. Chunk targets mask the unusable steps too."""
    chunks = [chunk_sample(space, ep, int(t), horizon, image_size, usable=usable) for t in chunk_steps(usable, stride)]
    return chunks, list(vqa_samples(ep, usable, vqa_per_episode, image_size, rng))


def vqa_samples(
    ep: Episode, usable: np.ndarray, n: int, image_size: int, rng: np.random.Generator
) -> Iterable[TrainSample]:
    """`n` (step, question) pairs drawn uniformly: a random usable step, then a random question of it."""
    steps = np.flatnonzero(usable)
    if n == 0 or len(steps) == 0:
        return
    for t in rng.choice(steps, size=n):
        qs = questions(ep, int(t))
        if qs:
            yield vqa_sample(ep, int(t), qs[int(rng.integers(len(qs)))], image_size)
