"""Aggregate several `experiments/inner_loop.py` runs (one per seed): per-seed curves, the change's mean and
spread, pooled final successes with a Wilson interval, and a PNG of the curves.

    .venv/bin/python experiments/inner_loop_summary.py runs/il_demos0_s* --out docs/results/inner_loop_near.png
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from shared.evaluation.scoring import operator_share, wilson
from shared.wire.schemas.transition import EpisodeSummary


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="--out directories of inner_loop.py (each holds inner_loop.json)")
    p.add_argument("--out", type=Path, default=None, help="PNG of the curves (default: none)")
    a = p.parse_args()
    missing = [str(run) for run in a.runs if not (run / "inner_loop.json").is_file()]
    if missing:
        p.error(f"no inner_loop.json (an unfinished run?) in: {', '.join(missing)}")
    results = [(run, json.loads((run / "inner_loop.json").read_text())) for run in a.runs]
    deltas, finals, n_total = [], 0, 0
    for run, r in results:
        ev = r["evaluations"]
        curve = " ".join(f"{e['successes']}/{e['n']}" for e in ev)
        deltas.append(r["delta_points"])
        finals, n_total = finals + ev[-1]["successes"], n_total + ev[-1]["n"]
        share = operator_share(EpisodeSummary.model_validate(e) for e in r["training"])
        print(
            f"{run}: {curve}  change {r['delta_points']:+.1f}  updates {r['edge_status']['updates']}  "
            f"operator's share of training steps {share:.0%}"
        )
    d = np.array(deltas)
    sd = d.std(ddof=1) if len(d) > 1 else float("nan")
    lo, hi = wilson(finals, n_total)
    print(f"\n{len(d)} runs: change {d.mean():+.1f} +- {sd:.1f} points (standard error {sd / math.sqrt(len(d)):.1f}); "
          f"pooled final {finals}/{n_total} = {finals / n_total:.2f}, Wilson 95% [{lo:.2f}, {hi:.2f}]")  # fmt: skip
    if a.out is not None:
        fig, ax = plt.subplots(figsize=(6.4, 4))
        curves = []
        for _, r in results:
            x = [e["episodes"] for e in r["evaluations"]]
            y = [e["rate"] for e in r["evaluations"]]
            ax.plot(x, y, color="tab:blue", alpha=0.25)
            curves.append(y)
        if len({len(c) for c in curves}) == 1:
            ax.plot(x, np.mean(curves, axis=0), color="tab:blue", lw=2.5, marker="o", label=f"mean of {len(curves)}")
            ax.legend()
        ax.set_xlabel("training episodes")
        ax.set_ylabel("success rate (paired evaluation)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(a.out, dpi=110)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
