"""State-action correctness (paper: "prolonged inactivity, extreme values, and temporal mismatches
between commanded actions and resulting state transitions"), pure numpy on native sequences.

A native vector splits into physical blocks (`blocks`): joints, gripper, fingertip points, and each
pose as a position block and a rotation block. Distances are per block in the block's own unit
(rad, m, opening fraction); rotation distances are geodesic, so an axis-angle vector wrapping at pi
is not a jump.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.core.embodiments import get_embodiment
from shared.core.geometry import axis_angle_to_matrix

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True)
class Block:
    name: str
    kind: str
    """joints | gripper | points | position | rotation"""
    dims: slice


def blocks(embodiment: str) -> tuple[Block, ...]:
    """The physical blocks of an embodiment's native vector."""
    emb = get_embodiment(embodiment)
    out: list[Block] = []
    start = 0
    for f in emb.fields:
        if f.kind == "pose":
            out.append(Block(f"{f.slot}.position", "position", slice(start, start + 3)))
            out.append(Block(f"{f.slot}.rotation", "rotation", slice(start + 3, start + 6)))
        else:
            out.append(Block(f.slot, f.kind, slice(start, start + f.dim)))
        start += f.dim
    return tuple(out)


def pairwise_distance(a: F64, b: F64, kind: str) -> F64:
    """(T, k) vs (T, k) -> (T,) distance per row: geodesic angle for rotations, else the max-abs
    difference over the block's dims (one joint flying off is as bad as all of them)."""
    if kind == "rotation":
        rel = np.swapaxes(axis_angle_to_matrix(a), -1, -2) @ axis_angle_to_matrix(b)
        cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
        return np.arccos(np.clip(cos, -1.0, 1.0))
    return np.max(np.abs(a - b), axis=-1)


def spike_steps(x: F64, block: Block, threshold: float, end_factor: float = 1.5) -> B:
    """(T,) steps where the block's value leaves and returns: far (> threshold) from both neighbours
    while the neighbours are close (< threshold / 2) to each other. At the two ends only one
    neighbour exists and a last command legitimately differs (release, retreat), so the threshold
    there is ``end_factor`` times higher and the neighbour must agree with the next one. NaN rows are
    never spikes."""
    v = x[:, block.dims]
    n = len(v)
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    with np.errstate(invalid="ignore"):
        step = pairwise_distance(v[1:], v[:-1], block.kind)  # step[t] = d(v[t+1], v[t])
        skip = pairwise_distance(v[2:], v[:-2], block.kind)  # skip[t] = d(v[t+2], v[t])
        out[1:-1] = (step[:-1] > threshold) & (step[1:] > threshold) & (skip < threshold / 2)
        out[0] = (step[0] > end_factor * threshold) & (step[1] < threshold / 2)
        out[-1] = (step[-1] > end_factor * threshold) & (step[-2] < threshold / 2)
    return out


def out_of_range(x: F64, block: Block, low: float, high: float) -> B:
    """(T,) steps where any finite value of the block is outside [low, high]."""
    v = x[:, block.dims]
    with np.errstate(invalid="ignore"):
        bad = (v < low) | (v > high)
    return np.any(bad, axis=1)


def non_finite(x: F64, allow_missing_blocks: bool, embodiment: str) -> B:
    """(T,) steps with inf, or NaN where it cannot mean "not measured": a NaN is allowed only when
    ``allow_missing_blocks`` and it covers its whole field (a hand out of view), never partially."""
    bad = np.isinf(x).any(axis=1)
    nan = np.isnan(x)
    if not allow_missing_blocks:
        return bad | nan.any(axis=1)
    emb = get_embodiment(embodiment)
    for f in emb.fields:
        sl = emb.native_slices[f.slot]
        part = nan[:, sl]
        bad |= part.any(axis=1) & ~part.all(axis=1)
    return bad


def identical_steps(x: F64, atol: float = 0.0) -> B:
    """(T,) True at t >= 1 when row t repeats row t - 1 (NaN equal to NaN); row 0 is never a repeat."""
    n = len(x)
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    same = (np.abs(x[1:] - x[:-1]) <= atol) | (np.isnan(x[1:]) & np.isnan(x[:-1]))
    out[1:] = same.all(axis=1)
    return out


def still_steps(x: F64, block_list: tuple[Block, ...], speed: Mapping[str, float], fs: float) -> B:
    """(T,) steps where every measured block moves slower than ``speed[kind]`` (units per second) on
    both sides. A step where no block is measured is not still: nothing is known about it."""
    n = len(x)
    out = np.ones(n, dtype=bool)
    if n < 2:
        return out & np.isfinite(x).any(axis=1)
    measured = np.zeros(n, dtype=bool)
    for b in block_list:
        measured |= np.isfinite(x[:, b.dims]).all(axis=1)
        d = pairwise_distance(x[1:, b.dims], x[:-1, b.dims], b.kind) * fs
        moving = np.nan_to_num(d, nan=0.0) > speed[b.kind]
        out[1:] &= ~moving
        out[:-1] &= ~moving
    return out & measured


def action_spikes(
    state: F64,
    action: F64,
    block: Block,
    threshold: float,
    lag: int,
    *,
    without_state: bool = True,
    end_factor: float = 1.5,
) -> B:
    """(T,) steps where the commanded action of the block spikes and the state does not follow.

    A spike is an action that leaves both neighbours and returns (`spike_steps`), or one whose
    distance to the state it should produce, ``state[t + lag]``, exceeds ``threshold`` while the
    steps around it agree (< threshold / 2). Either way the state must not have followed it: an
    excursion that the state shows too (a human pose estimate whose next pose is the action) is a
    glitch of the estimate, which pose confidence and routing handle, not an action fault. Where the
    state is unknown (NaN) the neighbours alone decide if ``without_state``; pass False when the
    actions are as jittery as the estimates they come from."""
    n = len(action)
    a = action[:, block.dims]
    residual = np.full(n, np.nan)
    if 0 <= lag < n:
        with np.errstate(invalid="ignore"):
            residual[: n - lag] = pairwise_distance(state[lag:, block.dims], a[: n - lag], block.kind)
    by_neighbours = spike_steps(action, block, threshold, end_factor)
    big = np.nan_to_num(residual, nan=0.0) > threshold
    calm = np.nan_to_num(residual, nan=0.0) < threshold / 2
    around = np.ones(n, dtype=bool)
    around[1:] &= calm[:-1]
    around[:-1] &= calm[1:]
    by_state = big & around
    state_followed = np.nan_to_num(residual, nan=np.inf if without_state else 0.0) < threshold / 2
    return (by_neighbours | by_state) & ~state_followed


@dataclass(frozen=True)
class LagFit:
    """How well the state follows the action at each lag: ``error[i]`` at ``lags[i]`` is the median
    over steps of the mean normalised |state[t + lag] - action[t]|."""

    lags: NDArray[np.int64]
    error: F64

    @property
    def best(self) -> int:
        return int(self.lags[int(np.argmin(self.error))])

    def at(self, lag: int) -> float:
        idx = np.flatnonzero(self.lags == lag)
        return float(self.error[idx[0]]) if len(idx) else float("nan")


def tracking_dims(embodiment: str) -> NDArray[np.int64]:
    """Native dims where action[t] is a target the state should reach: joints, positions, points
    (rotations wrap and grippers saturate against objects, so they are left out)."""
    return np.concatenate(
        [np.arange(b.dims.start, b.dims.stop) for b in blocks(embodiment) if b.kind in ("joints", "position", "points")]
    )


def lag_fit(state: F64, action: F64, dims: NDArray[np.int64], max_lag: int = 10) -> LagFit | None:
    """Fit the action-to-state lag over ``dims`` (each normalised by the state's own spread over the
    episode). None when the state barely moves or the action is not recorded (no lag to fit)."""
    s, a = state[:, dims], action[:, dims]
    measured = (np.isfinite(s).sum(axis=0) >= 2) & (np.isfinite(a).sum(axis=0) >= 2)
    spread = np.zeros(len(dims))
    spread[measured] = np.nanstd(s[:, measured], axis=0)
    moving = measured & (spread > 1e-4)
    if moving.sum() == 0 or len(s) < 2 * max_lag + 5:
        return None
    s, a, spread = s[:, moving], a[:, moving], spread[moving]
    lags = np.arange(-max_lag, max_lag + 1)
    errors = []
    n = len(s)
    for lag in lags:
        diff = s[lag:] - a[: n - lag] if lag >= 0 else s[: n + lag] - a[-lag:]
        rows = np.isfinite(diff).all(axis=1)
        per_step = np.mean(np.abs(diff[rows]) / spread, axis=1)
        errors.append(float(np.median(per_step)) if rows.sum() >= max_lag else np.inf)
    if not np.isfinite(errors).any():
        return None
    return LagFit(lags=lags.astype(np.int64), error=np.asarray(errors))
