"""Per-embodiment, per-dimension quantile normalisation of states and action chunks.

x_norm = 2 (x - q_low) / (q_high - q_low) - 1, with q_low, q_high the 1st and 99th percentiles of
the valid (mask = 1) values of that dimension for that embodiment, so the bulk of every dimension
lies in [-1, 1] whatever its unit. A dimension with no data keeps the identity (low -1, high 1); a
near-constant one gets a minimum range so that noise is not blown up. Masked entries normalise to 0.

The statistics travel with the checkpoint (JSON in the manifest) and are applied in one place, the
policy wrapper (`shared.vlwa.policy`); trainers hand it raw canonical values.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import CANONICAL_DIM

F32 = NDArray[np.float32]

MIN_RANGE = 1e-2
"""Smallest q_high - q_low (canonical units) a dimension is given (e.g. a gripper that never moved)."""


@dataclass(frozen=True)
class QuantileStats:
    """Per-dimension (130,) low/high quantiles."""

    low: F32
    high: F32

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            v = np.asarray(getattr(self, name), dtype=np.float32)
            if v.shape != (CANONICAL_DIM,) or not np.isfinite(v).all():
                raise ValueError(f"quantile stats: {name} must be ({CANONICAL_DIM},) finite, got {v.shape}")
            v.flags.writeable = False
            object.__setattr__(self, name, v)
        if (self.high - self.low < MIN_RANGE * 0.999).any():
            raise ValueError("quantile stats: high - low must be >= MIN_RANGE in every dimension")

    @classmethod
    def identity(cls) -> QuantileStats:
        return cls(np.full(CANONICAL_DIM, -1.0, np.float32), np.full(CANONICAL_DIM, 1.0, np.float32))

    @classmethod
    def fit(cls, values: ArrayLike, mask: ArrayLike, quantiles: tuple[float, float] = (0.01, 0.99)) -> QuantileStats:
        """values, mask: (..., 130); quantiles of every dimension over its valid entries."""
        x = np.asarray(values, dtype=np.float64).reshape(-1, CANONICAL_DIM)
        m = np.asarray(mask, dtype=bool).reshape(-1, CANONICAL_DIM)
        low = np.full(CANONICAL_DIM, -1.0)
        high = np.full(CANONICAL_DIM, 1.0)
        for d in np.flatnonzero(m.any(axis=0)):
            low[d], high[d] = np.quantile(x[m[:, d], d], quantiles)
        mid, half = (low + high) / 2, np.maximum(high - low, MIN_RANGE) / 2
        return cls((mid - half).astype(np.float32), (mid + half).astype(np.float32))

    def normalize(self, x: ArrayLike, mask: ArrayLike) -> F32:
        y = 2.0 * (np.asarray(x, np.float32) - self.low) / (self.high - self.low) - 1.0
        return (y * np.asarray(mask, np.float32)).astype(np.float32)

    def denormalize(self, y: ArrayLike) -> F32:
        return ((np.asarray(y, np.float32) + 1.0) / 2.0 * (self.high - self.low) + self.low).astype(np.float32)

    def to_dict(self) -> dict[str, list[float]]:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QuantileStats:
        return cls(np.asarray(data["low"], np.float32), np.asarray(data["high"], np.float32))


@dataclass(frozen=True)
class Normalizer:
    """Quantile statistics of canonical states and actions, per embodiment name."""

    state: Mapping[str, QuantileStats] = field(default_factory=dict)
    action: Mapping[str, QuantileStats] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", MappingProxyType(dict(self.state)))
        object.__setattr__(self, "action", MappingProxyType(dict(self.action)))

    @classmethod
    def identity(cls, embodiments: Iterable[str]) -> Normalizer:
        names = list(embodiments)
        return cls({n: QuantileStats.identity() for n in names}, {n: QuantileStats.identity() for n in names})

    def _get(self, table: Mapping[str, QuantileStats], kind: str, embodiment: str) -> QuantileStats:
        try:
            return table[embodiment]
        except KeyError:
            raise KeyError(
                f"normaliser has no {kind} statistics for embodiment {embodiment!r}; it has {sorted(table)}"
            ) from None

    def normalize_state(self, embodiment: str, state: ArrayLike, mask: ArrayLike) -> F32:
        return self._get(self.state, "state", embodiment).normalize(state, mask)

    def normalize_action(self, embodiment: str, chunk: ArrayLike, mask: ArrayLike) -> F32:
        return self._get(self.action, "action", embodiment).normalize(chunk, mask)

    def denormalize_action(self, embodiment: str, chunk: ArrayLike) -> F32:
        return self._get(self.action, "action", embodiment).denormalize(chunk)

    def to_dict(self) -> dict[str, Any]:
        return {
            "state": {k: v.to_dict() for k, v in self.state.items()},
            "action": {k: v.to_dict() for k, v in self.action.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Normalizer:
        return cls(
            {k: QuantileStats.from_dict(v) for k, v in data["state"].items()},
            {k: QuantileStats.from_dict(v) for k, v in data["action"].items()},
        )
