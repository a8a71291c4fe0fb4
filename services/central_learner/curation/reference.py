"""`CorpusReference`: what "normal" looks like in this corpus, for the checks that need a yardstick.

Robust medians over all episodes (a minority of damaged ones cannot move them): the typical
sharpness of each camera view, the typical action-to-state lag and tracking error of each embodiment
and control interface, and the vocabulary the instructions share.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from services.central_learner.curation.digest import EpisodeDigest
from services.central_learner.curation.kinematics import LagFit, lag_fit, tracking_dims

_WORD = re.compile(r"[a-z]+")


def words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


@dataclass(frozen=True)
class CorpusReference:
    sharpness: Mapping[tuple[str, str], float]
    """(embodiment, view) -> median over episodes of the median frame sharpness."""
    roughness: Mapping[tuple[str, str], float]
    """(embodiment, view) -> median over episodes of the median frame roughness."""
    lag: Mapping[tuple[str, str], int]
    """(embodiment, control interface) -> median best action-to-state lag (steps)."""
    tracking_error: Mapping[tuple[str, str], float]
    """(embodiment, control interface) -> median tracking error at that lag."""
    word_episodes: Mapping[str, int]
    """word -> number of episodes whose instructions use it."""
    episodes: int


def episode_lag_fit(d: EpisodeDigest, max_lag: int) -> LagFit | None:
    """The action-to-state lag fit of one episode (None if it cannot be fitted)."""
    if not d.state.size or d.action.shape != d.state.shape:
        return None
    return lag_fit(d.state, d.action, tracking_dims(d.meta.embodiment), max_lag=max_lag)


def build_reference(digests: Sequence[EpisodeDigest], black_level: float, max_lag: int) -> CorpusReference:
    sharp: dict[tuple[str, str], list[float]] = {}
    rough: dict[tuple[str, str], list[float]] = {}
    fits: dict[tuple[str, str], list[LagFit]] = {}
    vocab: Counter[str] = Counter()
    for d in digests:
        for view, st in d.frames.items():
            lit = st.brightness >= black_level
            if lit.any():
                sharp.setdefault((d.meta.embodiment, view), []).append(float(np.median(st.sharpness[lit])))
                rough.setdefault((d.meta.embodiment, view), []).append(float(np.median(st.roughness[lit])))
        fit = episode_lag_fit(d, max_lag)
        if fit is not None:
            fits.setdefault((d.meta.embodiment, d.control_interface), []).append(fit)
        vocab.update({w for _, text in d.language_changes for w in words(text)})
    lag = {k: int(np.round(np.median([f.best for f in v]))) for k, v in fits.items()}
    tracking = {k: float(np.median([f.at(lag[k]) for f in v])) for k, v in fits.items()}
    return CorpusReference(
        sharpness={k: float(np.median(v)) for k, v in sharp.items()},
        roughness={k: float(np.median(v)) for k, v in rough.items()},
        lag=lag,
        tracking_error=tracking,
        word_episodes=dict(vocab),
        episodes=len(digests),
    )
