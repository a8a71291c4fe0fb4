"""Loss curves as PNG: one panel per logged term, raw values faint and a moving average on top."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

SKIP = ("step", "lr", "grad_norm")


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to `window` values (same length as x)."""
    if len(x) == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.minimum(np.arange(1, len(x) + 1), window)
    return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n


def plot_curves(histories: Mapping[str, Sequence[Mapping[str, float]]], path: Path, title: str) -> Path:
    """histories: loop name -> per-step dicts (from `TrainLoop`). Every loop's terms get one row of panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(name, [k for k in h[-1] if k not in SKIP]) for name, h in histories.items() if h]
    if not rows:
        raise ValueError(f"plot_curves: nothing to plot for {path}")
    cols = max(len(keys) for _, keys in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(3.2 * cols, 2.6 * len(rows)), squeeze=False)
    for r, (name, keys) in enumerate(rows):
        hist = histories[name]
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(keys):
                ax.axis("off")
                continue
            pts = [(h["step"], h[keys[c]]) for h in hist if keys[c] in h]
            steps, values = np.array(pts).T
            ax.plot(steps, values, color="tab:blue", alpha=0.25, lw=0.8)
            ax.plot(steps, moving_average(values, max(1, len(values) // 20)), color="tab:blue", lw=1.6)
            ax.set_title(f"{name}: {keys[c]}", fontsize=9)
            ax.set_xlabel("step", fontsize=8)
            ax.tick_params(labelsize=7)
            if (values > 0).all() and values.max() / max(values.min(), 1e-12) > 20:
                ax.set_yscale("log")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
