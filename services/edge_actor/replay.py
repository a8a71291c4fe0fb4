"""Replay buffers of the inner loop, in the residual's low-dimensional space.

One `Row` per executed chunk. The actor's and critic's observation is (canonical state (130,), VLWA
embedding (E,), low-dim reference chunk (H, D)); the critic's action is the executed chunk minus the
reference, fitted to the residual's knots (`shared.vlwa.residual.executed_knots`, clipped to the bound), so an
operator's executed action scores in the same space as the residual's own. The executed low-dim chunk is
kept too: when a new VLWA relabels the reference, the action is recomputed from it.

Each row keeps two versions: ``model_version``, the VLWA its labels (reference chunk, embedding) come
from, which a refresh moves on, and ``collected_version``, the VLWA that chose its actions, which
stays; the refresh's staleness bound reads the second.

Two buffers (RLPD): ``online`` (every rollout transition) and ``prior`` (demonstrations and
interventions; intervention transitions go into both). A buffer is a fixed-capacity ring of numpy
arrays; `arrays` / `from_arrays` give its rows oldest first for checkpoints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shared.core.canonical import CANONICAL_DIM
from shared.vlwa.residual import ResidualConfig, executed_knots

F32 = NDArray[np.float32]

SOURCES = ("online", "intervention", "demo")


@dataclass(frozen=True)
class Row:
    """One transition as the learner stores it (low-dim arrays: D = len(config.dims))."""

    state: F32
    embedding: F32
    reference: F32
    """(H, D) the VLWA chunk at the residual's dimensions"""
    executed: F32
    """(steps, D) what was executed at those dimensions"""
    reward: float
    done: bool
    next_state: F32
    next_embedding: F32
    next_reference: F32
    gated: bool
    """the residual acts in this transition's phase (its actor learns here)"""
    next_gated: bool
    """the residual acts in the next phase (the critic's bootstrap action is the actor's, else zero)"""
    source: str
    model_version: int
    episode_id: str
    recording: str
    """path of the MCAP recording the observations come from ('' if unknown)"""
    obs_step: int
    next_obs_step: int


def _columns(cfg: ResidualConfig) -> dict[str, tuple[tuple[int, ...], type]]:
    H, D, E, S = cfg.horizon, len(cfg.dims), cfg.embedding_dim, CANONICAL_DIM
    return {
        "state": ((S,), np.float32),
        "embedding": ((E,), np.float32),
        "reference": ((H, D), np.float32),
        "executed": ((H, D), np.float32),
        "steps": ((), np.int32),
        "action": ((cfg.knots, D), np.float32),
        "reward": ((), np.float32),
        "done": ((), np.bool_),
        "next_state": ((S,), np.float32),
        "next_embedding": ((E,), np.float32),
        "next_reference": ((H, D), np.float32),
        "gated": ((), np.bool_),
        "next_gated": ((), np.bool_),
        "intervention": ((), np.bool_),
        "model_version": ((), np.int64),
        "collected_version": ((), np.int64),
        "obs_step": ((), np.int64),
        "next_obs_step": ((), np.int64),
    }


TEXT_COLUMNS = ("source", "episode_id", "recording")


def low_dim_action(cfg: ResidualConfig, executed: NDArray, reference: NDArray) -> F32:
    """(steps, D) executed and (H, D) reference -> the critic's (knots, D) action, within the bound."""
    knots = executed_knots(executed, reference, cfg.horizon, cfg.knots)
    bounds = np.asarray(cfg.dim_bounds)
    return np.clip(knots, -bounds, bounds).astype(np.float32)


class ReplayBuffer:
    """A ring of `capacity` rows; the oldest is overwritten when full."""

    def __init__(self, config: ResidualConfig, capacity: int, name: str = "replay") -> None:
        if capacity < 1:
            raise ValueError(f"{name}: capacity must be positive, got {capacity}")
        self.config = config
        self.capacity = capacity
        self.name = name
        self._cols = {k: np.zeros((capacity, *shape), dtype) for k, (shape, dtype) in _columns(config).items()}
        self._text: dict[str, list[str]] = {k: [""] * capacity for k in TEXT_COLUMNS}
        self._next = 0
        self._size = 0
        self.added = 0
        """rows ever added (also counts overwritten ones)"""

    def __len__(self) -> int:
        return self._size

    # ----- writing -------------------------------------------------------------------------------

    def add(self, row: Row) -> None:
        cfg = self.config
        steps = len(row.executed)
        if not 1 <= steps <= cfg.horizon:
            raise ValueError(f"{self.name}: executed chunk of {steps} steps (horizon {cfg.horizon})")
        i = self._next
        c = self._cols
        c["state"][i] = row.state
        c["embedding"][i] = row.embedding
        c["reference"][i] = row.reference
        c["executed"][i] = 0.0
        c["executed"][i, :steps] = row.executed
        c["steps"][i] = steps
        c["action"][i] = low_dim_action(cfg, row.executed, row.reference)
        c["reward"][i] = row.reward
        c["done"][i] = row.done
        c["next_state"][i] = row.next_state
        c["next_embedding"][i] = row.next_embedding
        c["next_reference"][i] = row.next_reference
        c["gated"][i] = row.gated
        c["next_gated"][i] = row.next_gated
        c["intervention"][i] = row.source == "intervention"
        c["model_version"][i] = row.model_version
        c["collected_version"][i] = row.model_version  # labels move on at a refresh, this stays
        c["obs_step"][i] = row.obs_step
        c["next_obs_step"][i] = row.next_obs_step
        for k in TEXT_COLUMNS:
            self._text[k][i] = getattr(row, k)
        self._next = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self.added += 1

    def relabel(
        self,
        index: NDArray[np.int64],
        *,
        reference: F32,
        embedding: F32,
        next_reference: F32,
        next_embedding: F32,
        model_version: int,
    ) -> None:
        """New VLWA labels for rows `index` (positions as in `order()`); their actions follow the new reference."""
        slots = self._slots(index)
        c = self._cols
        c["reference"][slots] = reference
        c["embedding"][slots] = embedding
        c["next_reference"][slots] = next_reference
        c["next_embedding"][slots] = next_embedding
        c["model_version"][slots] = model_version
        for s in slots:
            k = int(c["steps"][s])
            c["action"][s] = low_dim_action(self.config, c["executed"][s, :k], c["reference"][s])

    def keep(self, mask: NDArray[np.bool_]) -> int:
        """Keep only the rows (oldest first) where `mask` holds; returns how many were dropped."""
        arrays, text = self.arrays()
        if len(mask) != self._size:
            raise ValueError(f"{self.name}: mask of {len(mask)} rows for {self._size}")
        kept = {k: v[mask] for k, v in arrays.items()}
        kept_text = {k: [s for s, m in zip(v, mask, strict=True) if m] for k, v in text.items()}
        dropped = self._size - int(mask.sum())
        self._load(kept, kept_text)
        return dropped

    def clear(self) -> None:
        self._next = self._size = 0

    # ----- reading -------------------------------------------------------------------------------

    def order(self) -> NDArray[np.int64]:
        """Storage slots of the rows, oldest first."""
        if self._size < self.capacity:
            return np.arange(self._size)
        return (np.arange(self.capacity) + self._next) % self.capacity

    def _slots(self, index: NDArray[np.int64]) -> NDArray[np.int64]:
        return self.order()[np.asarray(index, dtype=np.int64)]

    def column(self, name: str) -> NDArray[Any]:
        """A column's rows, oldest first (a copy)."""
        return self._cols[name][self.order()]

    def text(self, name: str) -> list[str]:
        return [self._text[name][s] for s in self.order()]

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, NDArray[Any]]:
        """`n` rows drawn uniformly with replacement (numeric columns only)."""
        if self._size == 0:
            raise ValueError(f"{self.name}: cannot sample from an empty buffer")
        slots = rng.integers(0, self._size, n)
        if self._size == self.capacity:
            slots = (slots + self._next) % self.capacity
        return {k: v[slots] for k, v in self._cols.items()}

    # ----- checkpoints ---------------------------------------------------------------------------

    def arrays(self) -> tuple[dict[str, NDArray[Any]], dict[str, list[str]]]:
        """Every column's rows, oldest first: numeric arrays and text lists."""
        order = self.order()
        return {k: v[order] for k, v in self._cols.items()}, {k: [v[s] for s in order] for k, v in self._text.items()}

    @classmethod
    def from_arrays(
        cls,
        config: ResidualConfig,
        capacity: int,
        arrays: dict[str, NDArray[Any]],
        text: dict[str, Sequence[str]],
        name: str = "replay",
    ) -> ReplayBuffer:
        buf = cls(config, capacity, name)
        buf._load(arrays, text)
        return buf

    def _load(self, arrays: dict[str, NDArray[Any]], text: dict[str, Sequence[str]]) -> None:
        columns = _columns(self.config)
        if "collected_version" not in arrays and "model_version" in arrays:
            # A checkpoint from before the column: its rows' labels are the best record of their origin.
            arrays = {**arrays, "collected_version": arrays["model_version"]}
        missing = (set(columns) - set(arrays)) | (set(TEXT_COLUMNS) - set(text))
        if missing:
            raise ValueError(f"{self.name}: checkpoint lacks columns {sorted(missing)}")
        n = len(arrays["state"])
        for k, (shape, dtype) in columns.items():
            a = arrays[k]
            if a.shape != (n, *shape):
                raise ValueError(f"{self.name}: column {k} has shape {a.shape}, expected {(n, *shape)}")
            # Keep the newest rows if the checkpoint holds more than this buffer's capacity.
            self._cols[k][: min(n, self.capacity)] = a[-self.capacity :].astype(dtype)
        for k in TEXT_COLUMNS:
            if len(text[k]) != n:
                raise ValueError(f"{self.name}: text column {k} has {len(text[k])} rows, expected {n}")
            kept = list(text[k])[-self.capacity :]
            self._text[k] = kept + [""] * (self.capacity - len(kept))
        self._size = min(n, self.capacity)
        self._next = self._size % self.capacity
