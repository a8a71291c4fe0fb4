"""Episode quality features and their group-relative score.

Features are computed on the end-effector (robot) or wrist (human) positions of the longest run of
valid, measured steps, one trajectory per side that moves; a two-handed episode takes the mean over
its sides. The group score standardises every feature within the group with robust z-scores, signs
them so that higher is better, and averages them: only the group's own spread sets the scale.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from services.central_learner.curation import metrics
from shared.core.embodiments import get_embodiment

F64 = NDArray[np.float64]

HIGHER_IS_BETTER: Mapping[str, bool] = MappingProxyType(
    {
        "task_score": True,
        "sparc": True,
        "ldlj": True,
        "hf_share": False,
        "spike_rate": False,
        "jerk_rms": False,
        "temporal_entropy": True,
    }
)
"""Every feature the score uses, and its direction."""

HF_BAND_SHARE = 0.5
"""The upper half of the resolvable band (above fs / 4) counts as high frequency: at 10 Hz control
that is 2.5 Hz and up, where tremor and jitter live, well above a reach's 0.5-1 Hz."""

_Z_CLIP = 6.0  # one absurd metric must not outvote all the others


def ee_positions(state: F64, embodiment: str) -> list[F64]:
    """(T, 3) positions of each end-effector / wrist of the embodiment (NaN where not measured)."""
    emb = get_embodiment(embodiment)
    out = []
    for slot_name in emb.pose_slots():
        sl = emb.native_slices[slot_name]
        out.append(state[:, sl.start : sl.start + 3])
    return out


def longest_valid_run(valid: NDArray[np.bool_]) -> slice:
    """The longest run of True as a slice (empty slice if there is none)."""
    m = np.concatenate([[False], np.asarray(valid, bool), [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    if len(edges) == 0:
        return slice(0, 0)
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return slice(int(starts[k]), int(ends[k]))


def quality_features(
    state: F64, embodiment: str, fs: float, valid: NDArray[np.bool_], task_score: float, *, min_steps: int = 12
) -> dict[str, float]:
    """The features of `HIGHER_IS_BETTER` for one episode (NaN where undefined: a side whose longest
    valid run is shorter than ``min_steps`` (temporal entropy needs more than its 10 bins) or that
    never moves)."""
    feats: dict[str, list[float]] = {k: [] for k in HIGHER_IS_BETTER if k != "task_score"}
    for pos in ee_positions(state, embodiment):
        seg = longest_valid_run(valid & np.all(np.isfinite(pos), axis=1))
        x = pos[seg]
        if len(x) < min_steps:
            continue
        speed = metrics.speed_profile(x, fs)
        if speed.max() <= 1e-6:
            continue  # a side that never moves says nothing about smoothness
        stats = metrics.derivative_stats(x, fs)
        feats["sparc"].append(metrics.sparc(speed, fs))
        feats["ldlj"].append(metrics.ldlj(speed, fs))
        cutoff = HF_BAND_SHARE * fs / 2
        feats["hf_share"].append(metrics.high_frequency_share(metrics.derivative(x, fs), fs, cutoff))
        feats["spike_rate"].append(len(metrics.motion_spikes(x, fs)) * fs / len(x))
        feats["jerk_rms"].append(stats.jerk_rms)
        feats["temporal_entropy"].append(metrics.temporal_entropy(x))
    out = {k: float(np.mean(v)) if v else float("nan") for k, v in feats.items()}
    out["task_score"] = float(task_score)
    return out


def group_scores(features: Sequence[Mapping[str, float]]) -> F64:
    """(N,) group-relative quality: mean over features of the signed, clipped robust z-score within
    the group. A feature that is NaN for an episode counts as the group median (z = 0) for it."""
    n = len(features)
    if n == 0:
        return np.zeros(0)
    total = np.zeros(n)
    for name, higher in HIGHER_IS_BETTER.items():
        v = np.array([f.get(name, np.nan) for f in features], dtype=np.float64)
        ok = np.isfinite(v)
        if ok.sum() < 2:
            continue
        z = np.zeros(n)
        z[ok] = metrics.robust_zscores(v[ok], atol=1e-6 * max(1.0, float(np.nanmax(np.abs(v[ok])))))
        total += np.clip(z if higher else -z, -_Z_CLIP, _Z_CLIP)
    return total / len(HIGHER_IS_BETTER)
