"""Curation benchmark: validity screen precision/recall per corruption kind, near-duplicate removal.

Generates a corpus with the sim_env generator (`shared.sim.generate`): several (source, task)
groups, every corruption kind injected at a known per-episode rate, and near-duplicates of some clean
episodes (the same scene, seed and task re-demonstrated by the expert with a little noise: end poses
within a few millimetres, speed within a few per cent). Then runs the whole curation pipeline
(`services.central_learner.curation.pipeline.curate`) and scores it against the generator's ground
truth, which the pipeline never reads.

An episode counts as detected for a kind when the screen reports the matching finding (removal or
invalid steps); precision counts every episode that got the finding. A frozen-view injection that
hid no visible change (`invisible_freezes`), and an action corruption of a clip that records no
action at all (`no_op_injections`), are left out of their kind's score and reported apart.
Targets: precision and recall >= 0.95 per kind; near-duplicates removed >= 90% while >= 95% of the
unique clean episodes are kept.

    .venv/bin/python benchmarks/curation_screen.py [--episodes 60] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.central_learner.curation.manifest import DatasetManifest, EpisodeRecord, Reason
from services.central_learner.curation.pipeline import curate
from shared.recording import read_episode
from shared.sim import make_env
from shared.sim.corruption import GROUND_TRUTH_KEY, KINDS, CorruptionSpec, assign
from shared.sim.generate import GenerateConfig, episode_path, generate, rollout, write

GROUPS = (("arm7", "cube_in_bin"), ("arm7", "peg_in_hole"), ("biarm", "block_on_mat"), ("human", "cube_in_bin"))
KIND_TO_REASON: dict[str, Reason] = {
    "black_frames": "black_frames",
    "noise_frames": "corrupted_frames",
    "frozen_frames": "frozen_frames",
    "static_segment": "static_segment",
    "timestamp_gap": "timestamps",
    "action_spike": "extreme_values",
    "action_lag": "action_state_mismatch",
    "language_mismatch": "instruction_mismatch",
    "missing_channel": "schema",
}
# The injector cannot spike a human clip's action at a step whose whole pose is missing (it picks
# from the finite dims and finds none), so human clips get every kind but that one.
HUMAN_SKIPS = ("action_spike",)
DUPLICATE_NOISE = 0.15
DUPLICATE_KEY = "near_duplicate_of"
VISIBLE_CHANGE = 0.5
"""Mean absolute intensity change (0..255) below which a frozen view hid nothing a camera could show."""


def _spec(source: str, rate: float) -> CorruptionSpec:
    return CorruptionSpec({k: rate for k in KINDS if not (source == "human" and k in HUMAN_SKIPS)})


def _config(root: Path, g: int, episodes: int, rate: float, seed: int) -> GenerateConfig:
    source, task = GROUPS[g]
    # A seed per group, so that each group gets its own corruption plan and scenes.
    return GenerateConfig(
        source=source,
        task=task,
        episodes=episodes,
        out=root / f"{source}-{task}",
        seed=seed + 1000 * g,
        corrupt=_spec(source, rate),
        show_progress=False,
    )


def build_corpus(root: Path, episodes: int, rate: float, dup_share: float, seed: int) -> None:
    for g, (source, task) in enumerate(GROUPS):
        cfg = _config(root, g, episodes, rate, seed)
        generate(cfg)
        clean = [i for i, k in enumerate(assign(cfg.corrupt, episodes, cfg.seed)) if k is None]
        picks = np.random.default_rng([cfg.seed, 7]).choice(clean, size=round(dup_share * len(clean)), replace=False)
        env = make_env(source, task, split=cfg.split, seed=cfg.seed, image_size=cfg.image_size)
        noisy = replace(cfg, noise=DUPLICATE_NOISE)
        try:
            for i in sorted(int(p) for p in picks):
                original = episode_path(cfg, i)
                run = rollout(env, noisy, i)  # same episode seed: same scene, a new demonstration
                run = replace(run, known={**run.known, DUPLICATE_KEY: original.name})
                write(original.with_name(f"{original.stem}-dup.mcap"), run, run.clip, [])
        finally:
            env.close()


def invisible_freezes(root: Path, episodes: int, rate: float, seed: int) -> set[str]:
    """Frozen-view injections that hid no visible change: replay the clean episode (the generator is
    deterministic) and compare the frames the freeze replaced with the held one. The wrist camera of
    an idle arm can change by a hundredth of an intensity level; no screen can see that freeze."""
    out: set[str] = set()
    for g, (source, task) in enumerate(GROUPS):
        cfg = _config(root, g, episodes, rate, seed)
        plan = assign(cfg.corrupt, episodes, cfg.seed)
        env = make_env(source, task, split=cfg.split, seed=cfg.seed, image_size=cfg.image_size)
        try:
            for i in (i for i, k in enumerate(plan) if k == "frozen_frames"):
                path = episode_path(cfg, i)
                injected = read_episode(path, images=False).ground_truth[GROUND_TRUTH_KEY][0]
                view, held = injected["params"]["view"], injected["params"]["held_step"]
                frames = [s.images[view].astype(np.int16) for s in rollout(env, cfg, i).clip.steps]
                hidden = max((np.abs(frames[t] - frames[held]).mean() for t in injected["steps"]), default=0.0)
                if hidden < VISIBLE_CHANGE:
                    out.add(f"{path.parent.name}/{path.stem}")
        finally:
            env.close()
    return out


def no_op_injections(root: Path, manifest: DatasetManifest) -> set[str]:
    """Action corruptions of clips that record no action at all (a human clip whose pose was never
    found): shifting or spiking NaN changes nothing."""
    out = set()
    for e in manifest.episodes:
        ep = read_episode(root / e.path, images=False)
        injected = ep.ground_truth.get(GROUND_TRUTH_KEY, [])
        if injected and injected[0]["kind"] in ("action_lag", "action_spike") and not np.isfinite(ep.action).any():
            out.add(e.episode_id)
    return out


def ground_truth(root: Path, record: EpisodeRecord) -> dict:
    return read_episode(root / record.path, images=False).ground_truth


def _rate(num: int, den: int) -> str:
    return f"{num / den:.3f}" if den else "  n/a"


def _counts(injected: dict[str, str | None], found: dict[str, set[str]], kind: str, ids: set[str]) -> tuple[int, ...]:
    reason = KIND_TO_REASON[kind]
    tp = sum(1 for eid in ids if injected[eid] == kind and reason in found[eid])
    fn = sum(1 for eid in ids if injected[eid] == kind and reason not in found[eid])
    fp = sum(1 for eid in ids if injected[eid] != kind and reason in found[eid])
    return tp, fp, fn


def score(root: Path, manifest: DatasetManifest, invisible: set[str], no_op: set[str]) -> bool:
    truth = {e.episode_id: ground_truth(root, e) for e in manifest.episodes}
    injected = {
        eid: (gt[GROUND_TRUTH_KEY][0]["kind"] if gt.get(GROUND_TRUTH_KEY) else None) for eid, gt in truth.items()
    }
    found = {e.episode_id: {f.reason for f in e.findings} for e in manifest.episodes}
    ok = True
    print(f"\n{'corruption kind':<18} {'finding':<22} {'injected':>8} {'TP':>4} {'FP':>4} {'FN':>4} "
          f"{'precision':>9} {'recall':>7}")  # fmt: skip
    for kind, reason in KIND_TO_REASON.items():
        ids = set(injected) - (invisible if kind == "frozen_frames" else set()) - no_op
        tp, fp, fn = _counts(injected, found, kind, ids)
        precision, recall = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
        ok &= precision >= 0.95 and recall >= 0.95
        print(f"{kind:<18} {reason:<22} {tp + fn:>8} {tp:>4} {fp:>4} {fn:>4} {precision:>9.3f} {recall:>7.3f}")
    if no_op:
        kinds = Counter(injected[eid] for eid in no_op)
        print(f"  left out: {dict(kinds)} injected into clips that record no action (all NaN)")
    if invisible:
        tp, fp, fn = _counts(injected, found, "frozen_frames", set(injected))
        print(
            f"  frozen_frames counting the {len(invisible)} freezes that hid < {VISIBLE_CHANGE} intensity levels "
            f"of change too: TP {tp} FP {fp} FN {fn}, precision {tp / max(tp + fp, 1):.3f}, "
            f"recall {tp / max(tp + fn, 1):.3f}"
        )
    clean = [eid for eid, k in injected.items() if k is None]
    flagged = Counter(r for eid in clean for r in found[eid])
    print(f"clean episodes with any finding: {sum(1 for eid in clean if found[eid])}/{len(clean)} {dict(flagged)}")

    by_id = {e.episode_id: e for e in manifest.episodes}
    dups = {eid: gt[DUPLICATE_KEY] for eid, gt in truth.items() if DUPLICATE_KEY in gt}
    partner = {eid: eid.rsplit("/", 1)[0] + "/" + Path(name).stem for eid, name in dups.items()}
    removed_pairs = 0
    for dup, orig in partner.items():
        a, b = by_id[dup], by_id[orig]
        removed_pairs += (a.duplicate_of == orig and not a.kept) or (b.duplicate_of == dup and not b.kept)
    in_pair = set(partner) | set(partner.values())
    unique = [eid for eid in clean if eid not in in_pair]
    kept_unique = sum(by_id[eid].kept for eid in unique)
    removal, keep = removed_pairs / max(len(partner), 1), kept_unique / max(len(unique), 1)
    ok &= removal >= 0.90 and keep >= 0.95
    print(f"near-duplicate pairs removed: {removed_pairs}/{len(partner)} = {_rate(removed_pairs, len(partner))}")
    print(f"unique clean episodes kept:   {kept_unique}/{len(unique)} = {_rate(kept_unique, len(unique))}")
    gone = Counter(f.reason for eid in unique for f in by_id[eid].removed_by)
    if gone:
        print(f"  unique episodes removed for: {dict(gone)}")

    humans = [e for e in manifest.episodes if e.source == "human" and e.kept]
    quality = {e.episode_id: truth[e.episode_id].get("pose_quality") for e in humans}
    split = Counter(
        (quality[e.episode_id], "explicit" if "explicit" in e.channels else "implicit only") for e in humans
    )
    print(f"human routing (true pose quality, channel): {dict(sorted(split.items()))}")
    return ok


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=60, help="episodes per (source, task) group")
    p.add_argument("--rate", type=float, default=0.07, help="per-episode rate of every corruption kind")
    p.add_argument("--dup-share", type=float, default=0.25, help="share of clean episodes given a near-duplicate")
    p.add_argument("--seed", type=int, default=202, help="base seed (thresholds were tuned on seeds 1, 7 and 101)")
    p.add_argument("--keep", type=Path, default=None, help="write the corpus and manifest here and keep them")
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="curation-bench-") as tmp:
        root = a.keep or Path(tmp)
        t0 = time.perf_counter()
        build_corpus(root, a.episodes, a.rate, a.dup_share, a.seed)
        t1 = time.perf_counter()
        result = curate(root)
        t2 = time.perf_counter()
        invisible = invisible_freezes(root, a.episodes, a.rate, a.seed)
        if a.keep:
            result.manifest.save(root / "manifest.json")
        n = len(result.manifest.episodes)
        print(
            f"\ncorpus: {n} episodes in {len(GROUPS)} groups, generated in {t1 - t0:.0f} s; curated in {t2 - t1:.0f} s"
        )
        ok = score(root, result.manifest, invisible, no_op_injections(root, result.manifest))
    print(f"\ntargets met: {ok}")


if __name__ == "__main__":
    main()
