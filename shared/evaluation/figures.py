"""The main-results figure: task scores under seen performance and unseen generalization, one bar per model.

Left panel: PnP-Easy, PnP-Hard, Long-horizon and the seen average; right panel: STG, OCAG, BIG and the
unseen average (the layout of the paper's main-results figure). Each bar is labelled with its score.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from shared.evaluation.scoring import CATEGORY_NAMES, CATEGORY_ORDER, SPLIT_NAMES, UNSEEN_SPLITS

SEEN_COLUMNS = (*(f"seen/{CATEGORY_NAMES[c]}" for c in CATEGORY_ORDER), "seen/AVG")
UNSEEN_COLUMNS = (*(f"unseen/{SPLIT_NAMES[s]}" for s in UNSEEN_SPLITS), "unseen/AVG")


def plot_main_results(
    figures: Mapping[str, Mapping[str, float]],
    path: Path,
    title: str,
    errors: Mapping[str, Mapping[str, float]] | None = None,
) -> Path:
    """figures: model name -> `scoring.headline` dict. Columns a model lacks are left empty. errors: model
    name -> column -> half-length of an error bar (for example the standard deviation over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    panels = [
        (name, cols)
        for name, cols in (("Seen performance", SEEN_COLUMNS), ("Unseen generalization", UNSEEN_COLUMNS))
        if any(c in f for f in figures.values() for c in cols)
    ]
    if not panels:
        raise ValueError("plot_main_results: no scores to plot")
    models = list(figures)
    width = 0.8 / len(models)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.6), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, (panel, cols) in zip(axes[0], panels, strict=True):
        x = np.arange(len(cols))
        for m, model in enumerate(models):
            values = [figures[model].get(c, np.nan) for c in cols]
            err = [errors[model].get(c, 0.0) for c in cols] if errors and model in errors else None
            bars = ax.bar(
                x + (m - (len(models) - 1) / 2) * width, values, width, yerr=err, capsize=2, label=model,
                color=colours(m),
            )  # fmt: skip
            for bar, v in zip(bars, values, strict=True):
                if np.isfinite(v):
                    ax.text(bar.get_x() + bar.get_width() / 2, v + 1, f"{v:.1f}", ha="center", fontsize=7)
        ax.set_xticks(x, [c.split("/", 1)[1] for c in cols])
        ax.set_ylim(0, 110)
        ax.set_ylabel("task score")
        ax.set_title(panel, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
