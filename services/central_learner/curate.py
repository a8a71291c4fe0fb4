"""Curate a directory of episodes: ``python -m services.central_learner.curate --in DIR --out MANIFEST``.

Runs the validity screen, quality and diversity curation and dual-alignment routing
(`services.central_learner.curation`), writes the dataset manifest that the training stages read,
and a Markdown report with plots (default: a ``<manifest name>_report`` folder beside it).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from services.central_learner.curation.embed import VideoEncoder
from services.central_learner.curation.pipeline import CurationConfig, curate
from services.central_learner.curation.report import write_report


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    defaults = CurationConfig()
    p = argparse.ArgumentParser(prog="python -m services.central_learner.curate", description=__doc__.split("\n")[0])
    p.add_argument("--in", dest="data", type=Path, required=True, help="directory of episode .mcap files")
    p.add_argument("--out", type=Path, required=True, help="dataset manifest to write (JSON)")
    p.add_argument("--report", type=Path, default=None, help="report folder (default: <out stem>_report beside it)")
    p.add_argument("--encoder", type=Path, default=None, help="load this video encoder instead of training one")
    p.add_argument("--save-encoder", type=Path, default=None, help="write the trained video encoder here")
    p.add_argument("--encoder-steps", type=int, default=defaults.encoder.steps, help="video encoder training steps")
    p.add_argument(
        "--epsilon", type=float, default=defaults.selection.epsilon, help="SemDeDup: duplicate above cosine 1 - eps"
    )
    p.add_argument(
        "--explicit-confidence",
        type=float,
        default=defaults.routing.explicit_confidence,
        help="human clips with mean pose confidence at or above this feed explicit alignment",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_args(argv)
    if not a.data.is_dir():
        raise SystemExit(f"--in {a.data}: not a directory")
    base = CurationConfig()
    config = replace(
        base,
        encoder=replace(base.encoder, steps=a.encoder_steps),
        selection=replace(base.selection, epsilon=a.epsilon),
        routing=replace(base.routing, explicit_confidence=a.explicit_confidence),
    )
    encoder = VideoEncoder.load(a.encoder) if a.encoder else None
    result = curate(a.data, config, encoder=encoder, progress=not a.no_progress)
    # Paths in the manifest stay relative to data_root; store the root relative to the manifest when it can be.
    root = Path(os.path.relpath(a.data.resolve(), a.out.resolve().parent))
    manifest = result.manifest.model_copy(update={"data_root": root.as_posix()})
    manifest.save(a.out)
    report = write_report(manifest, a.report or a.out.with_name(f"{a.out.stem}_report"))
    if a.save_encoder and result.encoder is not None:
        result.encoder.save(a.save_encoder)
    kept = manifest.kept()
    print(
        f"{len(manifest.episodes)} episodes, {len(kept)} kept ({len(manifest.kept('explicit'))} explicit, "
        f"{len(manifest.kept('implicit'))} implicit), {len(manifest.unreadable)} unreadable; "
        f"manifest {a.out}, report {report}"
    )


if __name__ == "__main__":
    main()
