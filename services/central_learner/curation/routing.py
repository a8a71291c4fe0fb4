"""Dual-alignment routing (paper Sec. "Dual Alignment"): which supervision each kept episode can give.

Robot and simulation episodes carry measured actions: they feed both the explicit channel (canonical
actions) and the implicit one (latent actions, world model). A human clip's hand trajectory is an
estimate; it feeds explicit alignment only when its pose confidence passes the threshold, otherwise
the clip still teaches visual dynamics through the implicit channel alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from services.central_learner.curation.manifest import Channel, Source


@dataclass(frozen=True)
class RoutingConfig:
    explicit_confidence: float = 0.5
    """A human clip feeds explicit alignment when its mean per-frame pose confidence reaches this.
    On generated clips, reliable estimates average 0.75-0.97 and unreliable ones 0.1-0.3."""


@dataclass(frozen=True)
class Route:
    channels: tuple[Channel, ...]
    why: str
    pose_confidence: float | None


def episode_confidence(per_frame: ArrayLike) -> float:
    """Mean per-frame confidence; a missing pose counts as 0 (NaN is read as missing)."""
    c = np.asarray(per_frame, dtype=np.float64)
    if c.ndim != 1 or len(c) == 0:
        raise ValueError(f"pose confidence must be a non-empty (T,) array, got shape {c.shape}")
    return float(np.mean(np.nan_to_num(c, nan=0.0)))


def route(source: Source, pose_confidence: ArrayLike | None, config: RoutingConfig) -> Route:
    """The channels of one kept episode. ``pose_confidence`` (T,) is required for human clips."""
    if source in ("robot", "sim"):
        return Route(("explicit", "implicit"), f"{source} episode: measured actions", None)
    if pose_confidence is None:
        return Route(("implicit",), "human clip without pose confidence: implicit only", None)
    conf = episode_confidence(pose_confidence)
    if conf >= config.explicit_confidence:
        why = f"human clip, pose confidence {conf:.2f} >= {config.explicit_confidence:.2f}"
        return Route(("explicit", "implicit"), why, conf)
    why = f"human clip, pose confidence {conf:.2f} < {config.explicit_confidence:.2f}: implicit only"
    return Route(("implicit",), why, conf)
