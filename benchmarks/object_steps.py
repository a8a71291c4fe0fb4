"""What the object-localisation benchmarks share: the steps of recorded episodes that have an object target."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from services.central_learner.training.object_targets import target_offset
from shared.embodiments import get_embodiment
from shared.recording import Episode, episode_files, read_episode
from shared.vlwa import ActRequest, VLWAPolicy


def target_steps(
    policy: VLWAPolicy, directory: Path, stride: int
) -> Iterator[tuple[int, Episode, int, NDArray[np.float32], torch.Tensor, torch.Tensor]]:
    """(episode index, episode, step, object offset target, U_t, U_t validity) for every `stride`-th step
    of the episodes in `directory` that has a target (`object_targets.target_offset`)."""
    for e, path in enumerate(episode_files(directory)):
        ep = read_episode(path)
        views = get_embodiment(ep.meta.embodiment).views
        for t in range(0, ep.num_steps, stride):
            target = target_offset(ep, t)
            if target is None:
                continue
            request = ActRequest({v: ep.images[v][t] for v in views}, ep.language, ep.state[t], ep.meta.embodiment)
            with torch.no_grad():
                U, valid = policy.model.vlm(policy._views([request]))
            yield e, ep, t, target, U, valid
