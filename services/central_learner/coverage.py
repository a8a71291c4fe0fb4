"""Coverage report of a corpus in the policy's own representation space.

    python -m services.central_learner.coverage --data DIR [DIR ...] --checkpoint POLICY \\
        [--scores scores.json ...] [--out runs/coverage]

Every complete episode under `--data` is embedded with the policy's visual/semantic embedding (the mean
of its U_t tokens, `VLWAPolicy.embedding`) at `--frames` evenly spaced steps, averaged. Its density is
its k-nearest-neighbour density relative to the corpus's median episode; its factors (task, embodiment,
start region, colour, shape, size, lighting, table) come from its recorded variation
(`services.central_learner.curation.coverage`). Evaluations (`evaluate`'s scores.json) join in as the
success rate per factor value of their trials' scenes. Writes ``coverage.md`` (a table per factor),
``coverage.png`` (a t-SNE map coloured by density and by task, colour and region) and ``gaps.json``
(the gap list, absent values first, then sparse ones, each with its episodes and density).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from services.central_learner.curation.coverage import (
    FACTORS,
    factor_table,
    factor_values,
    find_gaps,
    knn_density,
    tsne_map,
    vocabulary,
)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.coverage", description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, nargs="+", required=True, help="episode directories (searched recursively)")
    p.add_argument("--checkpoint", type=Path, required=True, help="the policy whose representation is used")
    p.add_argument("--scores", type=Path, nargs="*", default=[], help="evaluate's scores.json files to join")
    p.add_argument("--frames", type=int, default=4, help="steps per episode the embedding averages over")
    p.add_argument("--k", type=int, default=5, help="neighbours of the density estimate")
    p.add_argument("--max-episodes", type=int, default=None, help="at most this many episodes (the first by path)")
    p.add_argument("--out", type=Path, default=Path("runs/coverage"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.frames < 1 or a.k < 1:
        p.error("--frames and --k must be >= 1")
    return a


def embed_corpus(policy: Any, paths: Sequence[Path], frames: int, progress: bool) -> tuple[NDArray, list[dict]]:
    """(N, d) embeddings and each episode's factors, for the readable complete episodes of `paths`."""
    from shared.recording import EpisodeReadError, read_episode

    vectors, factors = [], []
    for path in tqdm(paths, desc="embedding episodes", disable=not progress, dynamic_ncols=True):
        try:
            ep = read_episode(path, images=True, depth=False)
        except EpisodeReadError:
            continue  # the curation screen's business; coverage counts what can be read
        if ep.status != "complete" or ep.num_steps < 1:
            continue
        steps = np.linspace(0, ep.num_steps - 1, min(frames, ep.num_steps)).round().astype(int)
        state = np.nan_to_num(ep.state)
        vecs = [
            policy.embedding({v: ep.images[v][t] for v in ep.meta.views}, ep.language, state[t], ep.meta.embodiment)
            for t in steps
        ]
        vectors.append(np.mean(vecs, axis=0))
        factors.append({**factor_values(ep.meta.embodiment, ep.meta.task, ep.meta.variation), "path": str(path)})
    return np.asarray(vectors, np.float32), factors


def joined_success(score_files: Sequence[Path]) -> tuple[dict[tuple[str, str], float], int]:
    """(factor, value) -> success rate over the trials of `score_files` whose scene shows it; trials read."""
    from shared.sim import TASKS
    from shared.sim.robots import get_robot
    from shared.sim.tasks.base import draw_variation
    from shared.sim.variation import get_split

    hits: dict[tuple[str, str], list[bool]] = {}
    n = 0
    for path in score_files:
        report = json.loads(path.read_text())
        embodiment = report.get("config", {}).get("embodiment", "arm7")
        for trial in report["trials"]:
            spec = TASKS[trial["task"]]
            variation = draw_variation(
                spec.factory(), get_split(trial["split"]), int(trial["seed"]), get_robot(embodiment).sides
            )
            for factor, value in factor_values(embodiment, trial["task"], variation.as_dict()).items():
                hits.setdefault((factor, value), []).append(bool(trial["success"]))
            n += 1
    return {k: float(np.mean(v)) for k, v in hits.items()}, n


def plot(out: Path, xy: NDArray, density: NDArray, factors: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = ("density", "task", "colour", "region")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4))
    for ax, name in zip(axes, panels, strict=True):
        if name == "density":
            dots = ax.scatter(*xy.T, c=np.log2(density), s=6, cmap="viridis")
            fig.colorbar(dots, ax=ax, label="log2 relative density")
        else:
            values = sorted({f.get(name, "?") for f in factors})
            cmap = plt.get_cmap("tab10")
            for i, value in enumerate(values):
                mine = np.array([f.get(name, "?") == value for f in factors])
                ax.scatter(*xy[mine].T, s=6, color=cmap(i % 10), label=value)
            ax.legend(fontsize=7, markerscale=2, loc="best")
        ax.set(title=name, xticks=[], yticks=[])
    fig.suptitle("corpus in the policy's representation space (t-SNE)")
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    plt.close(fig)


def markdown(rows: list[dict], gaps: list[Any], success: dict, meta: dict[str, Any]) -> str:
    lines = [
        "# Corpus coverage",
        "",
        f"`{meta['command']}`",
        "",
        f"{meta['episodes']} episodes embedded with `{meta['checkpoint']}` in {meta['seconds']:.0f} s; "
        f"{meta['trials']} evaluation trials joined. Density: k-nearest-neighbour density relative to the "
        "median episode (1 = typical).",
        "",
        "| factor | value | episodes | share | density | success |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        rate = success.get((r["factor"], r["value"]))
        cells = [r["factor"], r["value"], str(r["episodes"]), f"{r['share']:.2f}", f"{r['density']:.2f}"]
        lines.append("| " + " | ".join([*cells, "" if rate is None else f"{rate:.2f}"]) + " |")
    lines += ["", "## Gaps (absent, then sparse, then few)", ""]
    lines += [f"- {g.factor} = {g.value}: {g.reason} ({g.episodes} episodes, density {g.density:.2f})" for g in gaps]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    import torch

    from shared.recording import episode_files
    from shared.vlwa import VLWAPolicy

    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    paths = sorted(p for d in a.data for p in episode_files(d))[: a.max_episodes]
    if not paths:
        raise SystemExit(f"--data {' '.join(map(str, a.data))}: no episodes")
    policy = VLWAPolicy.load(a.checkpoint)
    x, factors = embed_corpus(policy, paths, a.frames, not a.no_progress)
    density = knn_density(x, a.k)
    success, trials = joined_success(a.scores)
    vocab = vocabulary()
    rows = factor_table(density, factors, vocab)
    gaps = find_gaps(density, factors, vocab, success=success)
    xy = tsne_map(x)
    a.out.mkdir(parents=True, exist_ok=True)
    plot(a.out, xy, density, factors)
    command = "python -m services.central_learner.coverage " + " ".join(argv if argv is not None else sys.argv[1:])
    meta = {
        "command": command, "checkpoint": str(a.checkpoint), "episodes": len(x), "trials": trials,
        "seconds": time.perf_counter() - t0,
    }  # fmt: skip
    (a.out / "coverage.md").write_text(markdown(rows, gaps, success, meta))
    result = {**meta, "factors": list(FACTORS), "table": rows, "gaps": [g.as_dict() for g in gaps]}
    (a.out / "gaps.json").write_text(json.dumps(result, indent=1))
    print(
        f"{len(x)} episodes, {len(gaps)} gaps; wrote {a.out}/coverage.{{md,png}}, gaps.json in {meta['seconds']:.0f} s"
    )
    return result


if __name__ == "__main__":
    main()
