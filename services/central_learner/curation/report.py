"""The curation report: Markdown with PNG plots, written next to the manifest.

Counts per removal reason and per finding, quality-metric distributions per group, and the routing
split per source. Everything is read from the `DatasetManifest`, so a report can be redrawn from any
manifest file.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the learner machines
import matplotlib.pyplot as plt
import numpy as np

from services.central_learner.curation.manifest import DatasetManifest, EpisodeRecord, span_length
from services.central_learner.curation.quality import HIGHER_IS_BETTER

_MAX_LISTED = 60


_ROUTES = ("explicit + implicit", "implicit only", "removed")


def _routing_counts(m: DatasetManifest) -> dict[str, dict[str, int]]:
    """source -> route label -> episodes."""
    out: dict[str, dict[str, int]] = {}
    for e in m.episodes:
        out.setdefault(e.source, dict.fromkeys(_ROUTES, 0))[_route_label(e)] += 1
    return dict(sorted(out.items()))


def _route_label(e: EpisodeRecord) -> str:
    if not e.kept:
        return "removed"
    return "explicit + implicit" if "explicit" in e.channels else "implicit only"


def _plot_reasons(m: DatasetManifest, path: Path) -> None:
    removed = Counter(f.reason for e in m.episodes for f in e.removed_by)
    found = Counter(f.reason for e in m.episodes for f in e.findings)
    reasons = sorted(set(removed) | set(found))
    fig, ax = plt.subplots(figsize=(8, 0.4 * max(len(reasons), 3) + 1.2))
    y = np.arange(len(reasons))
    ax.barh(y - 0.2, [found[r] for r in reasons], height=0.4, label="episodes with the finding")
    ax.barh(y + 0.2, [removed[r] for r in reasons], height=0.4, label="episodes removed for it")
    ax.set_yticks(y, reasons)
    ax.invert_yaxis()
    ax.set_xlabel("episodes")
    ax.legend(loc="lower right")
    ax.set_title("Validity screen and curation: counts per reason")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_metrics(m: DatasetManifest, path: Path) -> None:
    groups = sorted({e.group for e in m.episodes if e.quality})
    names = list(HIGHER_IS_BETTER)
    fig, axes = plt.subplots(len(names), 1, figsize=(max(6, 1.6 * len(groups) + 2), 2.2 * len(names)))
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        data = [[e.quality[name] for e in m.episodes if e.group == g and name in e.quality] for g in groups]
        shown = [(g, d) for g, d in zip(groups, data, strict=True) if d]
        if shown:
            ax.boxplot([d for _, d in shown], tick_labels=[g.replace("/", "\n") for g, _ in shown], showfliers=True)
        arrow = "higher is better" if HIGHER_IS_BETTER[name] else "lower is better"
        ax.set_title(f"{name} ({arrow})", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.suptitle("Quality metrics per group (episodes that passed the screen)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_routing(m: DatasetManifest, path: Path) -> None:
    counts = _routing_counts(m)
    sources = list(counts)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    bottom = np.zeros(len(sources))
    for lab in _ROUTES:
        heights = np.array([counts[s][lab] for s in sources], dtype=float)
        ax.bar(sources, heights, bottom=bottom, label=lab)
        bottom += heights
    ax.set_ylabel("episodes")
    ax.set_title("Dual-alignment routing per source")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table(header: list[str], rows: list[list[object]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return out


def _reason_table(m: DatasetManifest) -> list[str]:
    removed = Counter(f.reason for e in m.episodes for f in e.removed_by)
    found = Counter(f.reason for e in m.episodes for f in e.findings)
    rows: list[list[object]] = [[r, found[r], removed[r]] for r in sorted(set(removed) | set(found))]
    return _table(["reason", "episodes with the finding", "episodes removed for it"], rows)


def _group_table(m: DatasetManifest) -> list[str]:
    rows: list[list[object]] = []
    for g in sorted({e.group for e in m.episodes}):
        members = [e for e in m.episodes if e.group == g]
        why = Counter(f.reason for e in members for f in e.removed_by)
        clusters = len({e.cluster for e in members if e.cluster is not None})
        kept = sum(e.kept for e in members)
        rows.append([g, len(members), kept, why["near_duplicate"], why["low_quality"], clusters])
    header = ["group (task, embodiment, control)", "episodes", "kept", "near-duplicates", "low quality", "clusters"]
    return _table(header, rows)


def write_report(manifest: DatasetManifest, out_dir: Path) -> Path:
    """Write ``report.md`` and its plots into ``out_dir``; returns the Markdown path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    m = manifest
    _plot_reasons(m, out_dir / "reasons.png")
    _plot_metrics(m, out_dir / "metrics.png")
    _plot_routing(m, out_dir / "routing.png")

    eps = m.episodes
    kept = [e for e in eps if e.kept]
    steps = sum(e.num_steps for e in eps)
    invalid_kept = sum(span_length(e.invalid_spans) for e in kept)
    lines = [
        "# Curation report",
        "",
        f"Data root `{m.data_root}`, manifest created {m.created_at:%Y-%m-%d %H:%M} UTC.",
        "",
        *_table(
            ["episodes", "kept", "removed", "unreadable files", "steps", "unusable steps in kept episodes"],
            [[len(eps), len(kept), len(eps) - len(kept), len(m.unreadable), steps, invalid_kept]],
        ),
        "",
        "## Counts per reason",
        "",
        "![reasons](reasons.png)",
        "",
    ]
    lines += _reason_table(m)
    lines += ["", "## Groups", "", *_group_table(m), "", "![metrics](metrics.png)", ""]
    lines += ["## Routing", "", "![routing](routing.png)", ""]
    lines += _table(["source", *_ROUTES], [[s, *c.values()] for s, c in _routing_counts(m).items()])
    lines += ["", "## Removed episodes", ""]
    gone = [e for e in eps if not e.kept]
    rows: list[list[object]] = [
        [e.episode_id, ", ".join(sorted({f.reason for f in e.removed_by})), e.removed_by[0].detail]
        for e in gone[:_MAX_LISTED]
    ]
    lines += _table(["episode", "reasons", "first reason in detail"], rows)
    if len(gone) > _MAX_LISTED:
        lines.append(f"\n... and {len(gone) - _MAX_LISTED} more (see the manifest).")
    if m.unreadable:
        lines += ["", "## Unreadable files", ""]
        lines += _table(["file", "why"], [[u.path, u.reason] for u in m.unreadable])
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
