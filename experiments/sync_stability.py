"""The outer loop at a high sync frequency, on real processes: do frequent syncs destabilise the edge?

redis-server, the Zenoh router, ``python -m services.central_learner`` (outer loop: a round every
`--sync-every` new successful episodes, publish within `--margin`), ``python -m services.inference``
(no start-up checkpoint: it serves what the central learner announces), ``python -m services.edge_actor``
and a ``python -m services.sim_env`` rollout worker with the simulated operator. The worker's episode
summaries name the VLWA version that acted, so the success rate is measured per version, i.e. between
syncs. The paper saw frequent syncs destabilise training; here a collapse is a version whose success
rate is significantly below the previous version's (Wilson 95% intervals that do not overlap).

Both the overall success rate (operator takeovers included, what the edge reports) and the autonomous
one (episodes without an intervention) are reported, per version, with each version's sync latency to
the nodes (from the central learner's timeline). Writes ``sync_stability.json`` and ``.png`` to `--out`.

    .venv/bin/python experiments/sync_stability.py --checkpoint DIR [--episodes 40] [--sync-every 3]
    .venv/bin/python experiments/sync_stability.py --episodes 12 --sync-every 2   # smoke run, random init
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
from pathlib import Path
from typing import Any

from tqdm import tqdm

from deploy.rl_stack import RLStack, generate_demos
from shared.evaluation.scoring import wilson
from shared.wire.schemas.transition import EpisodeSummary


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("outer loop at high sync frequency")
    g.add_argument("--checkpoint", type=Path, help="trained VLWA directory published as v1 (default: random init)")
    g.add_argument("--episodes", type=int, default=40, help="rollout episodes in all")
    g.add_argument("--sync-every", type=int, default=3, help="a fine-tuning round every N new successes")
    g.add_argument(
        "--sync-every-minutes", type=float, default=None, help="... or every T minutes with new episodes (e.g. an "
        "untrained policy, whose only forwarded episodes are interventions)",
    )  # fmt: skip
    g.add_argument("--margin", type=float, default=0.1, help="publish if not worse than the current by more")
    g.add_argument("--finetune-steps", type=int, default=10)
    g.add_argument("--finetune-samples", type=int, default=64)
    g.add_argument("--nproc", type=int, default=1, help="DDP ranks of each update")
    g.add_argument("--eval-seeds", type=int, default=2, help="held-out simulation seeds per evaluation")
    g.add_argument("--envs", type=int, default=2, help="environments of the rollout worker")
    g.add_argument("--task", default="cube_in_bin")
    g.add_argument("--split", default="seen")
    g.add_argument("--demos", type=int, default=6, help="post-training demonstrations for the mix")
    g.add_argument("--out", type=Path, default=Path("runs/sync_stability"))


def _starter(args: argparse.Namespace, tmp: Path) -> Path:
    if args.checkpoint is not None:
        return args.checkpoint.resolve()
    from shared.vlwa import VLWAPolicy

    path = tmp / "random-init"
    VLWAPolicy.random_init(seed=0, version="random-init").save(path)
    return path


def run(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Run the whole stack for `args.episodes` episodes; returns (and writes) the report."""
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    demos = generate_demos(tmp / "demos", args.task, args.demos, seed=11)
    with RLStack(tmp, logs=out / "logs") as stack:
        stack.start_central(
            initial_checkpoint=_starter(args, tmp), post_training_dir=demos,
            outer_loop={"every_successes": args.sync_every, "every_minutes": args.sync_every_minutes,
                        "margin": args.margin, "check_interval_s": 0.5},
            finetune={"samples": args.finetune_samples, "steps": args.finetune_steps, "batch_size": 8,
                      "nproc": args.nproc},
            evaluation={"task": args.task, "split": args.split,
                        "seeds": [100_000 + i for i in range(args.eval_seeds)]},
        )  # fmt: skip
        stack.start_inference()
        stack.start_edge()
        stack.wait_ready()
        per_env = -(-args.episodes // args.envs)
        stack.start_worker(
            ["--num-envs", str(args.envs), "--episodes", str(per_env), "--tasks", json.dumps([args.task]),
             "--split", args.split]
        )  # fmt: skip
        summaries = stack.summaries()
        total = per_env * args.envs
        bar = tqdm(total=total, desc="rollout episodes", unit="episode")

        def done() -> bool:
            bar.update(summaries.count() - bar.n)
            return summaries.count() >= total

        stack.wait(done, 3 * 3600, f"{total} episodes")
        bar.close()
        stack.wait(lambda: stack.central_state()["outer_loop"]["phase"] == "idle", 1800, "round")
        report = _report(summaries.complete(), stack.central_state(), args)
    (out / "sync_stability.json").write_text(json.dumps(report, indent=1))
    _plot(report, out / "sync_stability.png")
    _print(report)
    return report


def _report(episodes: list[EpisodeSummary], state: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    timeline = {e["version"]: e for e in reversed(state["nodes"]["timeline"])}  # first announcement per version
    rows = []
    for version in sorted({e.model_version for e in episodes}):
        eps = [e for e in episodes if e.model_version == version]
        k, auto = sum(e.success for e in eps), [e for e in eps if e.interventions == 0]
        entry = timeline.get(version)
        latencies = {} if entry is None else {n: s["latency_s"] for n, s in entry["swaps"].items() if not s["joined"]}
        rows.append({
            "version": version, "episodes": len(eps), "successes": k, "success_rate": k / len(eps),
            "ci95": wilson(k, len(eps)), "autonomous_episodes": len(auto),
            "autonomous_success_rate": sum(e.success for e in auto) / len(auto) if auto else None,
            "sync_latency_s": latencies,
        })  # fmt: skip
    collapses = [(a["version"], b["version"]) for a, b in itertools.pairwise(rows) if b["ci95"][1] < a["ci95"][0]]
    fields = ("round", "outcome", "candidate_version", "candidate_scores", "base_scores", "seconds", "reason")
    return {
        "episodes": len(episodes),
        "sync_every": args.sync_every,
        "margin": args.margin,
        "checkpoint": str(args.checkpoint) if args.checkpoint else "random-init",
        "rounds": [{k: r[k] for k in fields} for r in state["outer_loop"]["history"]],
        "versions": rows,
        "collapses": collapses,
        "order": [(e.model_version, e.success) for e in sorted(episodes, key=lambda e: e.ended_at)],
    }


def _print(report: dict[str, Any]) -> None:
    rounds = report["rounds"]
    published = sum(r["outcome"] == "published" for r in rounds)
    print(
        f"\nouter loop at high sync frequency ({report['checkpoint']}): {report['episodes']} episodes, a round every "
        f"{report['sync_every']} successes: {len(rounds)} rounds, {published} published"
    )
    print(f"{'version':>7} {'episodes':>8} {'success':>8} {'95% CI':>14} {'autonomous':>11} {'sync latency':>20}")
    for r in report["versions"]:
        lat = ", ".join(f"{n.split('/')[0]} {s:.2f}s" for n, s in sorted(r["sync_latency_s"].items()))
        auto = "-" if r["autonomous_success_rate"] is None else f"{r['autonomous_success_rate']:.2f}"
        print(
            f"{r['version']:>7} {r['episodes']:>8} {r['success_rate']:>8.2f} "
            f"{r['ci95'][0]:>6.2f}-{r['ci95'][1]:<6.2f} {auto:>11} {lat}"
        )
    for r in rounds:
        t = sum(r["seconds"].values())
        print(f"  round {r['round']}: {r['outcome']} v{r['candidate_version']} ({t:.0f} s) {r['reason'][:80]}")
    verdict = "no collapse" if not report["collapses"] else f"COLLAPSE between versions {report['collapses']}"
    print(f"success after syncs: {verdict} (a collapse = the next version's 95% CI entirely below the previous one's)")


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = report["order"]
    fig, ax = plt.subplots(figsize=(9, 3.5))
    window = 5
    xs = list(range(1, len(order) + 1))
    rolling = [sum(s for _, s in order[max(0, i - window) : i]) / min(i, window) for i in xs]
    ax.plot(xs, rolling, label=f"success (rolling {window})")
    for i in range(1, len(order)):
        if order[i][0] != order[i - 1][0]:
            ax.axvline(i + 0.5, color="grey", ls="--", lw=0.8)
            ax.text(i + 0.7, 1.02, f"v{order[i][0]}", fontsize=8)
    ax.set_xlabel("episode (by end time)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.1)
    ax.set_title("Edge success across VLWA syncs (dashed: episodes of a new version begin)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="tandem-sync-stability-") as tmp:
        run(args, Path(tmp))


if __name__ == "__main__":
    main()
